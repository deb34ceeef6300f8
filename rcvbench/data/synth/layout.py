"""Scene layout: targets and distractors resting on a table plane without overlapping
footprints, and camera viewpoints that keep every target in view (occluding ones for LM-O)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from matplotlib.path import Path as _Path
from scipy.spatial import ConvexHull

from rcvbench.config import SynthConfig
from rcvbench.data.synth.camera import CX, CY, FX, FY, HEIGHT, WIDTH
from rcvbench.data.synth.levels import SplitStyle
from rcvbench.data.synth.objects import SynthObject, _build, _random_parts, _rot
from rcvbench.errors import ConfigError

OBJ_DISTANCE = (0.4, 1.5)  # every target's centre lies this far from the camera


@dataclass
class Placed:
    """A mesh resting on the table. obj_id 0 is a distractor, -1 the table.

    vertices_world: (P, 3) float32 metres.  R (3, 3), t (3,): model to world (metres).
    """

    obj_id: int
    vertices_world: np.ndarray
    faces: np.ndarray
    R: np.ndarray
    t: np.ndarray


_SIDE_POSES = [(90, 0, 0), (-90, 0, 0), (0, 90, 0), (0, -90, 0), (180, 0, 0)]


def _rest_pose(verts_m: np.ndarray, style: SplitStyle, rng) -> tuple[np.ndarray, float]:
    """A model-to-world rotation resting the object on z = 0, and the lift that does it."""
    base = np.eye(3)
    if rng.random() >= style.upright:
        base = _rot(*_SIDE_POSES[rng.integers(len(_SIDE_POSES))])
    R = _rot(0, 0, rng.uniform(0, 360)) @ base
    return R, float(-(verts_m @ R.T)[:, 2].min())


CELL = 0.004  # table occupancy grid, metres
TABLE_HALF = 1.5  # the table is a 3 m square at z = 0
MAX_SPREAD = 0.6  # objects stay within this radius of the table centre


def footprint_cells(xy: np.ndarray, margin: float) -> np.ndarray:
    """(C, 2) int grid offsets covered by the convex hull of ``xy`` (N, 2) grown by margin."""
    hull = xy[ConvexHull(xy).vertices]
    centre = hull.mean(0)
    out = hull - centre
    out = hull + out / np.linalg.norm(out, axis=1, keepdims=True) * (margin + CELL)
    lo, hi = np.floor(out.min(0) / CELL), np.ceil(out.max(0) / CELL)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
    cells = np.stack([gx.ravel(), gy.ravel()], 1)
    inside = _Path(out).contains_points(cells * CELL)
    return cells[inside].astype(np.int64)


def layout_scene(
    objects: list[SynthObject], cfg: SynthConfig, style: SplitStyle, rng: np.random.Generator
) -> list[Placed]:
    """Targets (obj 1 plus a random subset) and distractors resting on the table, + table.

    Footprints (convex hulls of the resting objects, grown by half the style's gap) must
    not overlap on an occupancy grid. Positions are drawn from a disc of radius
    ``style.spread`` that widens when crowded, so a small spread packs objects tightly.
    """
    others = [o for o in objects if o.obj_id != 1]
    pick = rng.permutation(len(others))[: cfg.objects_per_scene - 1]
    targets = [o for o in objects if o.obj_id == 1][: cfg.objects_per_scene]
    targets += [others[i] for i in sorted(pick)]
    items: list[tuple[int, np.ndarray, np.ndarray]] = [
        (o.obj_id, o.vertices * np.float32(1e-3), o.faces) for o in targets
    ]
    for _ in range(cfg.distractors_per_scene):
        mesh = _build(_random_parts(rng, int(rng.integers(1, 3)), (30.0, 120.0)))
        v = np.asarray(mesh.vertices)
        v = (v - (v.min(0) + v.max(0)) / 2).astype(np.float32) * np.float32(1e-3)
        items.append((0, v, np.asarray(mesh.triangles, np.int32)))
    n_cells = int(2 * TABLE_HALF / CELL)
    occupied = np.zeros((n_cells, n_cells), bool)
    placed = []
    for idx in rng.permutation(len(items)):
        obj_id, v, f = items[idx]
        R, lift = _rest_pose(v.astype(np.float64), style, rng)
        rested = v.astype(np.float64) @ R.T
        cells = footprint_cells(rested[:, :2], style.gap / 2)
        spread, at = style.spread, None
        for _ in range(60):  # 32 candidate positions a round; widen the disc when all collide
            xy = _in_disc(rng, spread, 32)
            cand = cells[None] + np.round((xy[:, None] + TABLE_HALF) / CELL).astype(np.int64)
            free = ~occupied[cand[..., 0], cand[..., 1]].any(1)
            if free.any():
                xy, at = xy[free.argmax()], cand[free.argmax()]
                break
            spread = min(spread * 1.15, MAX_SPREAD)
        if at is None:
            raise ConfigError(
                f"synth: {len(items)} objects do not fit on the table within "
                f"{MAX_SPREAD} m; lower synth.objects_per_scene or synth.distractors_per_scene"
            )
        occupied[at[:, 0], at[:, 1]] = True
        t = np.array([xy[0], xy[1], lift])
        placed.append(Placed(obj_id, (rested + t).astype(np.float32), f, R, t))
    placed.sort(key=lambda p: (p.obj_id <= 0, p.obj_id))  # targets first, by obj_id
    h = TABLE_HALF  # the table, also intersected analytically by SceneRenderer.render
    table_v = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], np.float32)
    table_f = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    placed.append(Placed(-1, table_v, table_f, np.eye(3), np.zeros(3)))
    return placed


def _in_disc(rng: np.random.Generator, radius: float, n: int) -> np.ndarray:
    """(n, 2) points uniform in the disc of ``radius`` around the origin."""
    r, a = radius * np.sqrt(rng.random(n)), rng.uniform(0, 2 * math.pi, n)
    return np.stack([r * np.cos(a), r * np.sin(a)], 1)


def _chance(rng: np.random.Generator, p: float) -> bool:
    """True with probability ``p``; 0 and 1 draw nothing, so those styles keep the stream."""
    return p >= 1.0 or (p > 0.0 and bool(rng.random() < p))


def look_at(eye: np.ndarray, target: np.ndarray, roll_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera (R (3,3), t (3,)) of an OpenCV camera at ``eye`` looking at ``target``.

    Camera axes: z forward, x right, y down; world z is up.
    """
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = math.cos(math.radians(roll_deg)), math.sin(math.radians(roll_deg))
    x, y = c * x + s * y, -s * x + c * y
    R_w2c = np.stack([x, y, z])
    return R_w2c, -R_w2c @ eye


def sample_camera(
    targets: list[Placed], others: list[Placed], style: SplitStyle, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A viewpoint keeping every target's centre in the image, 0.4-1.5 m away.

    An occluding view (with probability ``style.occlude``) puts the camera on the line from
    a random target over its nearest neighbour at least 0.6 times as tall (object or
    distractor), give or take 12 deg, so the target hides behind it as LM-O objects do;
    otherwise the azimuth is uniform.
    """
    centre = np.mean([p.t for p in targets], 0)
    for _ in range(200):
        aim = centre + np.array([*rng.normal(0, 0.03, 2), rng.uniform(0.0, 0.08)])
        el, az = math.radians(rng.uniform(*style.elevation)), rng.uniform(0, 2 * math.pi)
        dist = rng.uniform(*style.distance)
        origin = aim
        if _chance(rng, style.occlude):  # on the line from the hidden target over its neighbour
            hidden = targets[rng.integers(len(targets))]
            top = float(hidden.vertices_world[:, 2].max())
            pool = [p for p in targets + others if p is not hidden]
            tall = [p for p in pool if p.vertices_world[:, 2].max() >= 0.6 * top] or pool
            front = min(tall, key=lambda p: float(np.linalg.norm((p.t - hidden.t)[:2])))
            dx, dy = (front.t - hidden.t)[:2]
            az = math.atan2(dy, dx) + math.radians(rng.normal(0, 12))
            origin = hidden.t
        eye = origin + dist * np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        )
        R, t = look_at(eye, aim, rng.uniform(*style.roll))
        cam = np.array([R @ p.t + t for p in targets])
        u = FX * cam[:, 0] / cam[:, 2] + CX
        v = FY * cam[:, 1] / cam[:, 2] + CY
        d = np.linalg.norm(cam, axis=1)
        in_range = (d >= OBJ_DISTANCE[0]) & (d <= OBJ_DISTANCE[1])
        if (in_range & (u >= 0) & (u < WIDTH) & (v >= 0) & (v < HEIGHT)).all():
            return R, t
    raise ConfigError(
        "synth: no camera viewpoint keeps every target in view 0.4-1.5 m away; lower "
        "synth.objects_per_scene or synth.distractors_per_scene"
    )
