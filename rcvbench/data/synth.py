"""Generate a synthetic BOP dataset that exercises what LM-O exercises, with no download.

``generate(out, cfg, seed)`` writes, in BOP's scenewise layout (see ``data.bop``)::

    camera.json  models/models_info.json  models/obj_XXXXXX.ply  test_targets_bop19.json
    train/<scene>/... test/<scene>/...   scene_camera.json scene_gt.json scene_gt_info.json
                                         depth/<im>.png mask/<im>_<gt>.png mask_visib/...
    synth_info.json                      seed and config that made it (rcvbench's own)

What is in it:

- Objects: textureless compound meshes built from open3d primitives (boxes, cylinders,
  spheres, ellipsoids, cones, tori), shaped and sized like LINEMOD objects (diameters
  100-260 mm). obj 1 ("driller") is asymmetric; obj 2 ("can") is a body of revolution
  (continuous symmetry about z); obj 3 ("glue") has one discrete symmetry (180 deg about
  z). Objects beyond the eight recipes are random compounds (seeded by their obj_id).
  The objects do not depend on the seed; the scenes do.
- Scenes: ``objects_per_scene`` target objects (obj 1 always among them, as every LM-O
  object is in every LM-O image) and ``distractors_per_scene`` random primitives resting
  on a 3 m table plane, footprints not overlapping. Each frame is a new viewpoint of the
  same static scene, looking down at the objects, every target's centre in the image and
  0.4-1.5 m away. ``train`` spreads the objects out and looks from 10-80 deg elevation
  (light occlusion, every viewpoint the test split uses, as LM's training sequences
  circle each object); ``test`` packs them together, looks from 10-35 deg and puts the
  camera behind a target's tall neighbour, so objects hide each other as in LM-O
  (visible fractions down to ~0.3 and below).
- Rendering: the LINEMOD camera (640x480, fx 572.4114, fy 573.57043, cx 325.2611,
  cy 242.04899). Depth is the z of the first hit of a ray per pixel through its centre
  (open3d ``RaycastingScene``); the hit's geometry id gives ``mask_visib``. Rays outside
  every object's projected bounding box can only meet the table and are intersected with
  its plane analytically (the tests compare with casting every pixel). ``mask`` and
  ``px_count_all`` come from the object alone, over its projected bounding box on a
  canvas three times the image (as bop_toolkit's calc_gt_info, so truncation by the
  image border lowers ``visib_fract = px_count_visib / px_count_all``); only the pixels
  the full render cannot decide are cast against a scene holding that object alone.
  ``mask_visib`` is exact (first-hit id), where bop_toolkit estimates it by comparing
  depths with a 15 mm tolerance; ``px_count_valid`` counts ``mask`` pixels with depth.
- Sensor model (``cfg.noise``): Kinect-like axial noise sigma(z) = 1.2 mm + 1.9 mm/m^2 *
  (z - 0.4 m)^2 (Nguyen et al. 2012), 1 mm quantisation, and dropouts (depth 0) at depth
  discontinuities (each pixel within one pixel of a jump > 15 mm is dropped with
  probability 0.5) and at grazing incidence (|cos| < 0.15). Without noise the exact depth
  is stored. Depth PNGs use depth_scale 0.1 (0.1 mm per unit, as YCB-V; 6.5 m range), so
  exact depth keeps 0.1 mm resolution and noisy depth sits on the 1 mm grid.

Deterministic in the seed: every random choice draws from a numpy Generator seeded by
(seed, split, scene[, image]); JSON keys are sorted; PNGs are written by
:func:`png_bytes` (pixels only, no timestamps). The dataset is written to ``<out>.tmp``
and renamed to ``<out>`` when complete, so an interrupted run never leaves a dataset that
looks complete; an existing ``<out>`` is replaced only if it is an earlier rcvbench
synthetic dataset (it holds ``synth_info.json``). :func:`is_current` tells whether
``<out>`` already holds the dataset a (config, seed) would write.
"""

from __future__ import annotations

import functools
import json
import math
import os
import shutil
import struct
import time
import zlib
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.path import Path as _Path
from scipy.spatial import ConvexHull

from rcvbench._open3d import open3d as o3d
from rcvbench.config import DATASET, SynthConfig, digest
from rcvbench.errors import ConfigError, DatasetError
from rcvbench.progress import progress_bar

# --- camera and storage --------------------------------------------------------------------

WIDTH, HEIGHT = 640, 480
FX, FY, CX, CY = 572.4114, 573.57043, 325.2611, 242.04899
K_LINEMOD = np.array([[FX, 0.0, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]])
DEPTH_SCALE = 0.1  # millimetres per stored depth unit
TARGET_MIN_VISIB = 0.1  # BOP'19 targets: instances at least 10 % visible
_INCOMPLETE = ".rcvbench_synth_incomplete"
_MARKER = "synth_info.json"


@dataclass(frozen=True)
class SplitStyle:
    """How a split's scenes are laid out and viewed (distances in metres, angles degrees)."""

    name: str
    spread: float  # objects are placed within this radius of the table centre (grows if full)
    gap: float  # minimum clearance between object footprints
    elevation: tuple[float, float]  # camera elevation above the table plane
    distance: tuple[float, float]  # camera distance to the look-at point
    upright: float  # probability an object stands in its natural pose (else on a side)
    occlude: float  # probability a view is aimed so that some target hides behind another
    roll: tuple[float, float] = (-15.0, 15.0)  # camera roll about its optical axis
    # Every target of a frame at least this visible (visib_fract, truncation included): a
    # view that misses it is drawn again (up to VIEW_TRIES times, then the scene is refused).
    min_visib: float = 0.0


@dataclass(frozen=True)
class Level:
    """A difficulty level of the built-in dataset: how its train and test splits look."""

    name: str
    train: SplitStyle
    test: SplitStyle
    purpose: str


# easy: does the pipeline learn at all (minutes on a CPU). Upright targets (yaw free), seen
# from 20-60 deg at 0.5-1.0 m, spread apart, no aimed occlusion, every target >= 70 %
# visible; the test split is drawn from the training distribution.
_EASY = SplitStyle(
    "train",
    spread=0.12,
    gap=0.06,
    elevation=(20, 60),
    distance=(0.5, 1.0),
    upright=1.0,
    occlude=0.0,
    roll=(-5.0, 5.0),
    min_visib=0.7,
)
# medium: CPU ablations. Between the two: mostly upright, tighter layout, views wider in
# elevation and distance, half of them aimed so that a target hides behind a neighbour,
# every target >= 40 % visible; test drawn from the training distribution.
_MEDIUM = SplitStyle(
    "train",
    spread=0.08,
    gap=0.02,
    elevation=(15, 70),
    distance=(0.55, 1.15),
    upright=0.8,
    occlude=0.5,
    min_visib=0.4,
)
# lmo: LM-O-like. Training views spread out, from 10-80 deg (every viewpoint the test split
# uses); test views packed together, low, behind a target's tall neighbour (visible
# fractions down to ~0.3 and below).
TRAIN = SplitStyle(
    "train",
    spread=0.20,
    gap=0.04,
    elevation=(10, 80),
    distance=(0.6, 1.1),
    upright=0.6,
    occlude=0.0,
)
TEST = SplitStyle(
    "test",
    spread=0.03,
    gap=0.0,
    elevation=(10, 35),
    distance=(0.65, 1.2),
    upright=0.7,
    occlude=1.0,
)
LEVELS = {
    "easy": Level(
        "easy", _EASY, replace(_EASY, name="test"), "does the pipeline learn (CPU, minutes)"
    ),
    "medium": Level(
        "medium", _MEDIUM, replace(_MEDIUM, name="test"), "CPU ablations that separate by ADD(S)"
    ),
    "lmo": Level("lmo", TRAIN, TEST, "LM-O-like occlusion and clutter (GPU budgets)"),
}
VIEW_TRIES = 40


def level(name: str) -> Level:
    """The named difficulty level (``synth.level``); ConfigError for an unknown one."""
    if name not in LEVELS:
        raise ConfigError(
            f"synth.level: unknown level {name!r} (expected one of {', '.join(LEVELS)})"
        )
    return LEVELS[name]


OBJ_DISTANCE = (0.4, 1.5)  # every target's centre lies this far from the camera


# --- objects ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class SynthObject:
    """One generated object, in BOP's model units (millimetres, centred on its bbox).

    vertices: (P, 3) float32 mm.  normals: (P, 3) float32.  faces: (F, 3) int32.
    symmetries_discrete: list of flattened 4x4 (translation mm), as models_info.json.
    symmetries_continuous: list of {"axis": [3], "offset": [3] mm}.
    """

    obj_id: int
    name: str
    vertices: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    diameter: float
    symmetries_discrete: list[list[float]] = field(default_factory=list)
    symmetries_continuous: list[dict[str, list[float]]] = field(default_factory=list)


def _rot(rx: float, ry: float, rz: float) -> np.ndarray:
    return o3d.geometry.get_rotation_matrix_from_xyz(np.radians([rx, ry, rz]))


def _box_mesh(sx: float, sy: float, sz: float) -> o3d.geometry.TriangleMesh:
    """A centred box with 4 vertices per face, so vertex normals stay face normals."""
    h = np.array([sx, sy, sz]) / 2
    verts, tris = [], []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        for sign in (-1.0, 1.0):
            n = len(verts)
            for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis], p[u], p[v] = sign * h[axis], du * h[u], dv * h[v]
                verts.append(p)
            for tri in ((n, n + 1, n + 2), (n, n + 2, n + 3)):
                a, b, c = (verts[i] for i in tri)
                # The box is convex and centred: a face normal must point away from 0.
                outward = np.dot(np.cross(b - a, c - a), a + b + c) > 0
                tris.append(tri if outward else (tri[0], tri[2], tri[1]))
    return o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.array(verts)), o3d.utility.Vector3iVector(np.array(tris))
    )


def part(kind: str, *size: float, at=(0.0, 0.0, 0.0), rot=(0.0, 0.0, 0.0)):
    """One primitive, centred at ``at`` after rotating by xyz Euler angles ``rot`` (deg).

    kinds: box (sx, sy, sz) | cyl (r, h; axis z) | sphere (r) | ellipsoid (rx, ry, rz) |
    cone (r, h; axis z, apex up) | torus (R, r; in the xy plane).
    """
    if kind == "box":
        m = _box_mesh(*size)
    elif kind == "cyl":
        m = o3d.geometry.TriangleMesh.create_cylinder(size[0], size[1], resolution=32, split=1)
    elif kind == "sphere":
        m = o3d.geometry.TriangleMesh.create_sphere(size[0], resolution=16)
    elif kind == "ellipsoid":
        m = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=16)
        m.vertices = o3d.utility.Vector3dVector(np.asarray(m.vertices) * np.array(size))
    elif kind == "cone":
        m = o3d.geometry.TriangleMesh.create_cone(size[0], size[1], resolution=32, split=1)
        m.translate((0.0, 0.0, -size[1] / 2))
    elif kind == "torus":
        m = o3d.geometry.TriangleMesh.create_torus(
            size[0], size[1], radial_resolution=32, tubular_resolution=12
        )
    else:
        raise ValueError(f"unknown primitive {kind!r}")
    m.rotate(_rot(*rot), center=(0.0, 0.0, 0.0))
    m.translate(at)
    return m


# name, target diameter (mm), parts, symmetry ("none" | "discrete_z180" | "continuous_z").
# Each recipe's parts are in millimetres, z up; the mesh is rescaled to the diameter.
# fmt: off
RECIPES: list[tuple[str, float, list, str]] = [
    ("driller", 230.0, [
        ("box", (120, 55, 65), (10, 0, 150), (0, 0, 0)),
        ("cyl", (18, 40), (90, 0, 160), (0, 90, 0)),
        ("cone", (12, 28), (122, 0, 160), (0, 90, 0)),
        ("box", (45, 45, 110), (-25, 0, 75), (0, 15, 0)),
        ("box", (90, 65, 35), (-15, 0, 17), (0, 0, 0)),
    ], "none"),
    ("can", 185.0, [
        ("cyl", (50, 140), (0, 0, 0), (0, 0, 0)),
        ("torus", (46, 4), (0, 0, 70), (0, 0, 0)),
        ("cyl", (44, 8), (0, 0, 72), (0, 0, 0)),
    ], "continuous_z"),
    ("glue", 175.0, [
        ("box", (110, 60, 130), (0, 0, 0), (0, 0, 0)),
        ("cyl", (12, 20), (30, 12, 75), (0, 0, 0)),
        ("cyl", (12, 20), (-30, -12, 75), (0, 0, 0)),
    ], "discrete_z180"),
    ("duck", 130.0, [
        ("ellipsoid", (60, 42, 38), (0, 0, 38), (0, 0, 0)),
        ("sphere", (28,), (40, 0, 92), (0, 0, 0)),
        ("cone", (10, 28), (78, 0, 92), (0, 90, 0)),
        ("cone", (14, 24), (-62, 0, 55), (0, -60, 0)),
    ], "none"),
    ("lamp", 245.0, [
        ("cyl", (55, 20), (0, 0, 10), (0, 0, 0)),
        ("cyl", (8, 150), (25, 0, 95), (0, -10, 0)),
        ("sphere", (10,), (12, 0, 170), (0, 0, 0)),
        ("cyl", (6, 90), (50, 0, 175), (0, 60, 0)),
        ("cone", (40, 50), (88, 0, 160), (0, 150, 0)),
    ], "none"),
    ("cat", 160.0, [
        ("ellipsoid", (55, 35, 40), (0, 0, 45), (0, 0, 0)),
        ("sphere", (30,), (55, 0, 90), (0, 0, 0)),
        ("cone", (10, 22), (60, 14, 122), (0, 0, 0)),
        ("cone", (10, 22), (60, -14, 122), (0, 0, 0)),
        ("cyl", (7, 80), (-65, 0, 70), (0, -40, 0)),
        ("cyl", (8, 30), (30, 18, 12), (0, 0, 0)),
        ("cyl", (8, 30), (-30, -18, 12), (0, 0, 0)),
        ("cyl", (8, 30), (30, -18, 12), (0, 0, 0)),
        ("cyl", (8, 30), (-30, 18, 12), (0, 0, 0)),
    ], "none"),
    ("mug", 150.0, [
        ("cyl", (45, 100), (0, 0, 50), (0, 0, 0)),
        ("torus", (28, 7), (50, 0, 50), (90, 0, 0)),
    ], "none"),
    ("benchvise", 250.0, [
        ("box", (160, 80, 30), (0, 0, 15), (0, 0, 0)),
        ("box", (30, 80, 70), (-55, 0, 65), (0, 0, 0)),
        ("box", (30, 80, 60), (35, 0, 60), (0, 0, 0)),
        ("cyl", (10, 140), (10, 0, 60), (0, 90, 0)),
        ("cyl", (6, 100), (85, 0, 60), (90, 0, 0)),
        ("sphere", (9,), (85, 50, 60), (0, 0, 0)),
        ("sphere", (9,), (85, -50, 60), (0, 0, 0)),
    ], "none"),
]
# fmt: on

_KINDS = ("box", "cyl", "sphere", "ellipsoid", "cone", "torus")


def _random_parts(rng: np.random.Generator, n: int, size: tuple[float, float]) -> list:
    """n random primitives (mm) near the origin, for extra objects and distractors."""
    parts = []
    for _ in range(n):
        kind = _KINDS[rng.integers(len(_KINDS))]
        s = rng.uniform(*size, 3)
        dims = {
            "box": (s[0], s[1], s[2]),
            "cyl": (s[0] / 2, s[1]),
            "sphere": (s[0] / 2,),
            "ellipsoid": tuple(s / 2),
            "cone": (s[0] / 2, s[1]),
            "torus": (s[0] / 2, max(s[1] / 8, 3.0)),
        }[kind]
        at = tuple(rng.uniform(-0.4, 0.4, 3) * size[1])
        rot = tuple(rng.uniform(0, 360, 3))
        parts.append((kind, dims, at, rot))
    return parts


def _build(parts: list) -> o3d.geometry.TriangleMesh:
    mesh = o3d.geometry.TriangleMesh()
    for kind, dims, at, rot in parts:
        mesh += part(kind, *dims, at=at, rot=rot)
    return mesh


def _densify(
    mesh: o3d.geometry.TriangleMesh, max_edge_mm: float = 12.0, max_vertices: int = 6000
) -> o3d.geometry.TriangleMesh:
    """Midpoint-subdivide until the mean edge is below ``max_edge_mm`` (or the mesh would
    pass ``max_vertices``). The surface is unchanged; its vertices become a dense sample,
    which ADD/ADD-S and ICP use as the model points, as BOP's scanned models are dense."""
    while True:
        v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
        edges = np.linalg.norm(v[f] - v[np.roll(f, 1, axis=1)], axis=-1)
        if edges.mean() < max_edge_mm or 4 * len(v) > max_vertices:
            return mesh
        mesh = mesh.subdivide_midpoint(1)


def diameter_of(vertices: np.ndarray) -> float:
    """Largest distance between two vertices (BOP's ``diameter``). vertices: (P, 3)."""
    hull = vertices[ConvexHull(vertices).vertices].astype(np.float64)
    d2 = ((hull[:, None, :] - hull[None, :, :]) ** 2).sum(-1)
    return float(np.sqrt(d2.max()))


@functools.lru_cache(maxsize=64)
def make_object(obj_id: int) -> SynthObject:
    """Object ``obj_id`` (1-based): a recipe for 1-8, a random compound beyond (cached:
    objects do not depend on the seed)."""
    if obj_id <= len(RECIPES):
        name, target, parts, sym = RECIPES[obj_id - 1]
    else:
        rng = np.random.default_rng([7, obj_id])
        name, target, sym = f"compound{obj_id}", float(rng.uniform(120, 240)), "none"
        parts = _random_parts(rng, int(rng.integers(3, 6)), (30.0, 110.0))
    mesh = _build(parts)
    v = np.asarray(mesh.vertices)
    centre = (v.min(0) + v.max(0)) / 2  # BOP models are centred on their bounding box
    scale = target / diameter_of(v)
    mesh.vertices = o3d.utility.Vector3dVector((v - centre) * scale)
    mesh = _densify(mesh)
    mesh.compute_vertex_normals()
    vertices = np.asarray(mesh.vertices).astype(np.float32)
    discrete, continuous = [], []
    # The recipe's symmetry axis is its z axis through its origin, now at -centre * scale.
    axis_point = -centre * scale
    if sym == "discrete_z180":
        R = np.diag([-1.0, -1.0, 1.0])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, axis_point - R @ axis_point
        discrete.append([round(float(x), 6) for x in T.reshape(-1)])
    elif sym == "continuous_z":
        continuous.append(
            {"axis": [0.0, 0.0, 1.0], "offset": [round(float(x), 6) for x in axis_point]}
        )
    return SynthObject(
        obj_id=obj_id,
        name=name,
        vertices=vertices,
        normals=np.asarray(mesh.vertex_normals, np.float32),
        faces=np.asarray(mesh.triangles, np.int32),
        diameter=diameter_of(vertices),
        symmetries_discrete=discrete,
        symmetries_continuous=continuous,
    )


def ply_bytes(vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray, comment: str) -> bytes:
    """A binary little-endian PLY: float x y z nx ny nz, uchar-int vertex_indices lists."""
    head = (
        "ply\nformat binary_little_endian 1.0\n"
        f"comment {comment}\n"
        f"element vertex {len(vertices)}\n"
        + "".join(f"property float {p}\n" for p in ("x", "y", "z", "nx", "ny", "nz"))
        + f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    v = np.concatenate([vertices, normals], 1).astype("<f4")
    f = np.zeros(len(faces), np.dtype([("n", "u1"), ("i", "<i4", 3)]))
    f["n"], f["i"] = 3, faces
    return head.encode() + v.tobytes() + f.tobytes()


def models_info(objects: list[SynthObject]) -> dict[str, dict[str, Any]]:
    """models_info.json content: diameter, min_*, size_* (mm), symmetries as BOP writes them."""
    out = {}
    for o in objects:
        lo, hi = o.vertices.min(0).astype(float), o.vertices.max(0).astype(float)
        d: dict[str, Any] = {"diameter": round(o.diameter, 6)}
        for i, a in enumerate("xyz"):
            d[f"min_{a}"] = round(lo[i], 6)
            d[f"size_{a}"] = round(hi[i] - lo[i], 6)
        if o.symmetries_discrete:
            d["symmetries_discrete"] = o.symmetries_discrete
        if o.symmetries_continuous:
            d["symmetries_continuous"] = o.symmetries_continuous
        out[str(o.obj_id)] = d
    return out


# --- scene layout --------------------------------------------------------------------------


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


# --- rendering -------------------------------------------------------------------------------


def pixel_xy(us: np.ndarray, vs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised camera coordinates (x, y), float32, of pixel centres (u, v). Any shape.

    Pixel (u, v) is centred at integer (u, v), as BOP/OpenCV project: u = fx x / z + cx.
    """
    return ((us - CX) / FX).astype(np.float32), ((vs - CY) / FY).astype(np.float32)


def _directions(x: np.ndarray, y: np.ndarray, R_w2c: np.ndarray) -> list[np.ndarray]:
    """World directions (3 arrays like x) of camera rays (x, y, 1); element-wise float32."""
    Rc = R_w2c.T.astype(np.float32)  # camera to world
    return [Rc[i, 0] * x + Rc[i, 1] * y + Rc[i, 2] for i in range(3)]


def pixel_rays(x: np.ndarray, y: np.ndarray, R_w2c: np.ndarray, t_w2c: np.ndarray) -> np.ndarray:
    """World rays (..., 6) float32 through camera points (x, y, 1) of :func:`pixel_xy`.

    The direction has camera-frame z = 1, so a hit's ray parameter is its depth z.
    Element-wise float32 arithmetic: a pixel's ray is bitwise the same in any batch.
    """
    eye = (-R_w2c.T @ t_w2c).astype(np.float32)
    rays = np.empty((*x.shape, 6), np.float32)
    for i, d in enumerate(_directions(x, y, R_w2c)):
        rays[..., i] = eye[i]
        rays[..., 3 + i] = d
    return rays


def _cast(scene: o3d.t.geometry.RaycastingScene, rays: np.ndarray) -> dict[str, np.ndarray]:
    hit = scene.cast_rays(o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays)))
    return {k: v.numpy() for k, v in hit.items()}


@dataclass
class Render:
    """One frame's ray cast of the whole scene.

    z: (H, W) float32 depth, metres (0: no hit).  inst: (H, W) int16 index of the first-hit
    placed item (-1: none).  cos: (H, W) float32 |cos| of the incidence angle, or None.
    """

    z: np.ndarray
    inst: np.ndarray
    cos: np.ndarray | None


class SceneRenderer:
    """Ray casts one static scene from many viewpoints.

    One RaycastingScene holds everything (first hits: depth and instance ids); one more per
    target holds that object alone, for its full silhouette (``mask``, ``px_count_all``).
    """

    def __init__(self, placed: list[Placed]):
        self.placed = placed
        self.scene = o3d.t.geometry.RaycastingScene()
        self.alone: dict[int, o3d.t.geometry.RaycastingScene] = {}
        self.hulls: list[np.ndarray] = []  # convex hull vertices of each object, world
        gids = []
        for k, p in enumerate(placed):
            v = o3d.core.Tensor(p.vertices_world)
            f = o3d.core.Tensor(p.faces.astype(np.uint32))
            gids.append(self.scene.add_triangles(v, f))
            if p.obj_id > 0:
                self.alone[k] = o3d.t.geometry.RaycastingScene()
                self.alone[k].add_triangles(v, f)
            if p.obj_id >= 0:
                hull = p.vertices_world[ConvexHull(p.vertices_world).vertices]
                self.hulls.append(hull.astype(np.float64))
        self.table = next(k for k, p in enumerate(placed) if p.obj_id == -1)
        # geometry id -> item index; the last slot (-1) catches misses.
        self.lookup = np.full(max(gids) + 2, -1, np.int16)
        self.lookup[gids] = np.arange(len(placed))
        us, vs = np.meshgrid(
            np.arange(WIDTH, dtype=np.float64), np.arange(HEIGHT, dtype=np.float64)
        )
        self.x, self.y = pixel_xy(us, vs)
        self.ray_norm = np.sqrt(self.x**2 + self.y**2 + 1.0)

    def object_pixels(self, R_w2c: np.ndarray, t_w2c: np.ndarray) -> np.ndarray:
        """(H, W) bool: the union of the objects' projected bounding boxes (1 px margin)."""
        box = np.zeros((HEIGHT, WIDTH), bool)
        for hull in self.hulls:
            cam = hull @ R_w2c.T + t_w2c
            if cam[:, 2].min() < 0.02:  # reaches behind the camera: cast everything
                box[:] = True
                return box
            u = FX * cam[:, 0] / cam[:, 2] + CX
            v = FY * cam[:, 1] / cam[:, 2] + CY
            u0, u1 = max(int(u.min()) - 1, 0), min(int(math.ceil(u.max())) + 1, WIDTH - 1)
            v0, v1 = max(int(v.min()) - 1, 0), min(int(math.ceil(v.max())) + 1, HEIGHT - 1)
            if u0 <= u1 and v0 <= v1:
                box[v0 : v1 + 1, u0 : u1 + 1] = True
        return box

    def render(
        self, R_w2c: np.ndarray, t_w2c: np.ndarray, incidence: bool = True, cull: bool = True
    ) -> Render:
        """The whole scene from one viewpoint (``incidence``: also compute ``cos``).

        With ``cull``, a pixel outside every object's projected bounding box can only see
        the table, so its ray is intersected with the plane z = 0 analytically and only the
        rest are cast; ``cull=False`` casts every pixel (the reference the tests compare to).
        """
        d = _directions(self.x, self.y, R_w2c)
        eye = (-R_w2c.T @ t_w2c).astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = -eye[2] / d[2]
        on_table = (s > 0) & (np.abs(eye[0] + s * d[0]) <= TABLE_HALF)
        on_table &= np.abs(eye[1] + s * d[1]) <= TABLE_HALF
        z = np.where(on_table, s, np.float32(0.0)).astype(np.float32)
        inst = np.where(on_table, self.table, -1).astype(np.int16)
        cos = np.where(on_table, np.abs(d[2]) / self.ray_norm, 0.0) if incidence else None
        cast = self.object_pixels(R_w2c, t_w2c) if cull else np.ones((HEIGHT, WIDTH), bool)
        rows, cols = np.nonzero(cast)
        rays = np.empty((len(rows), 6), np.float32)
        rays[:, :3] = eye
        for i in range(3):
            rays[:, 3 + i] = d[i][rows, cols]
        hit = _cast(self.scene, rays)
        t_hit = hit["t_hit"]
        miss = ~np.isfinite(t_hit)
        ids = hit["geometry_ids"].astype(np.int64)
        ids[miss] = len(self.lookup) - 1
        z[rows, cols] = np.where(miss, 0.0, t_hit)
        inst[rows, cols] = self.lookup[ids]
        if incidence:
            n = hit["primitive_normals"]
            cos[rows, cols] = np.abs((n * rays[:, 3:]).sum(1)) / self.ray_norm[rows, cols]
        return Render(z, inst, cos)

    def silhouette(self, k: int, R_w2c: np.ndarray, t_w2c: np.ndarray, r: Render):
        """Item k alone: (mask (H, W) bool inside the image, px_count_all, bbox_obj).

        px_count_all and bbox_obj cover the whole silhouette, also outside the image (a
        canvas 3x the image, as bop_toolkit). Only the rays the full render ``r`` cannot
        decide are cast: a pixel whose first hit is k is in; one that hits nothing, or
        something farther than k's farthest vertex, is out; the rest (k may hide behind
        the first hit) and the pixels outside the image are cast against k alone.
        """
        cam = self.placed[k].vertices_world.astype(np.float64) @ R_w2c.T + t_w2c
        zc = np.maximum(cam[:, 2], 1e-3)
        u, v = FX * cam[:, 0] / zc + CX, FY * cam[:, 1] / zc + CY
        u0 = int(max(math.floor(u.min()), -WIDTH))
        u1 = int(min(math.ceil(u.max()), 2 * WIDTH - 1))
        v0 = int(max(math.floor(v.min()), -HEIGHT))
        v1 = int(min(math.ceil(v.max()), 2 * HEIGHT - 1))
        mask = np.zeros((HEIGHT, WIDTH), bool)
        if u1 < u0 or v1 < v0:
            return mask, 0, [-1, -1, -1, -1]
        sil = np.zeros((v1 - v0 + 1, u1 - u0 + 1), bool)
        need = np.ones_like(sil)
        a0, a1, b0, b1 = max(u0, 0), min(u1, WIDTH - 1), max(v0, 0), min(v1, HEIGHT - 1)
        inner = (slice(b0 - v0, b1 - v0 + 1), slice(a0 - u0, a1 - u0 + 1))
        if a0 <= a1 and b0 <= b1:
            first = r.inst[b0 : b1 + 1, a0 : a1 + 1]
            z = r.z[b0 : b1 + 1, a0 : a1 + 1]
            sil[inner] = first == k
            need[inner] = (first != k) & (z > 0) & (z <= cam[:, 2].max() + 1e-4)
        rows, cols = np.nonzero(need)
        if len(rows):
            x, y = pixel_xy(cols + float(u0), rows + float(v0))
            hit = _cast(self.alone[k], pixel_rays(x, y, R_w2c, t_w2c))
            sil[rows, cols] = np.isfinite(hit["t_hit"])
        count = int(np.count_nonzero(sil))
        if count == 0:
            return mask, 0, [-1, -1, -1, -1]
        if a0 <= a1 and b0 <= b1:
            mask[b0 : b1 + 1, a0 : a1 + 1] = sil[inner]
        x0, y0, w, h = mask_bbox(sil)
        return mask, count, [x0 + u0, y0 + v0, w, h]


def mask_bbox(mask: np.ndarray) -> list[int]:
    """[x, y, w, h] of a (H, W) bool mask as bop_toolkit's calc_2d_bbox (w = max - min);
    [-1, -1, -1, -1] if empty."""
    cols, rows = np.flatnonzero(mask.any(0)), np.flatnonzero(mask.any(1))
    if len(cols) == 0:
        return [-1, -1, -1, -1]
    return [int(cols[0]), int(rows[0]), int(cols[-1] - cols[0]), int(rows[-1] - rows[0])]


# --- sensor ------------------------------------------------------------------------------------


def kinect_sigma(z: np.ndarray) -> np.ndarray:
    """Axial noise std (metres) at depth z (metres), Nguyen et al. 2012. z: any shape."""
    return 0.0012 + 0.0019 * (z - 0.4) ** 2


def depth_edges(z: np.ndarray, jump: float = 0.015) -> np.ndarray:
    """(H, W) bool: pixels within one pixel of a depth jump > ``jump`` m or a missing value."""
    valid = z > 0
    edge = np.zeros(z.shape, bool)
    for axis in (0, 1):
        dz = np.abs(np.diff(z, axis=axis))
        dv = np.diff(valid.astype(np.int8), axis=axis) != 0
        e = (dz > jump) | dv
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        edge[tuple(lo)] |= e
        edge[tuple(hi)] |= e
    grown = edge.copy()  # dilate by one pixel (4-neighbourhood)
    grown[1:] |= edge[:-1]
    grown[:-1] |= edge[1:]
    grown[:, 1:] |= edge[:, :-1]
    grown[:, :-1] |= edge[:, 1:]
    return grown & valid


def sensor_depth(r: Render, noise: bool, rng: np.random.Generator) -> np.ndarray:
    """(H, W) uint16 depth PNG values (units of DEPTH_SCALE mm) from a ray cast."""
    valid = r.z > 0
    if not noise:  # exact depth at the storage resolution (0.1 mm)
        units = np.round(r.z * np.float32(1000.0 / DEPTH_SCALE))
        return np.where(valid, units, 0).clip(0, 65535).astype(np.uint16)
    noisy = r.z + kinect_sigma(r.z) * rng.standard_normal(r.z.shape, dtype=np.float32)
    mm = np.round(noisy * np.float32(1000.0))  # 1 mm quantisation
    drop = depth_edges(r.z) & (rng.random(r.z.shape, dtype=np.float32) < 0.5)
    keep = valid & ~drop & (r.cos >= 0.15) & (mm > 0)
    return (
        np.where(keep, mm * np.float32(1.0 / DEPTH_SCALE), 0)
        .round()
        .clip(0, 65535)
        .astype(np.uint16)
    )


# --- writing ----------------------------------------------------------------------------------


def png_bytes(image: np.ndarray) -> bytes:
    """A greyscale PNG of ``image`` (H, W) uint8 or uint16: "Sub" filter, zlib level 1.

    Written here rather than by Pillow because it is about twice as fast, which matters at
    11 PNGs a frame; the bytes depend only on the pixels (no timestamps), and any PNG
    reader (Pillow, imageio, OpenCV) reads them back exactly.
    """
    h, w = image.shape
    bits = 16 if image.dtype == np.uint16 else 8
    raw = image.astype(">u2" if bits == 16 else np.uint8).view(np.uint8).reshape(h, -1)
    bpp = bits // 8
    rows = np.empty((h, raw.shape[1] + 1), np.uint8)
    rows[:, 0] = 1  # filter type Sub: each byte minus the byte one pixel to its left
    rows[:, 1 : 1 + bpp] = raw[:, :bpp]
    np.subtract(raw[:, bpp:], raw[:, :-bpp], out=rows[:, 1 + bpp :])

    def chunk(kind: bytes, body: bytes) -> bytes:
        return (
            struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
        )

    header = struct.pack(">IIBBBBB", w, h, bits, 0, 0, 0, 0)  # greyscale, no interlace
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(rows.tobytes(), 1))
        + chunk(b"IEND", b"")
    )


def _write(path: Path, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)


def json_text(d: dict[str, Any]) -> str:
    """BOP-style JSON: one top-level key per line, keys sorted (numerically if ints)."""
    keys = sorted(d, key=lambda k: (0, int(k)) if str(k).isdigit() else (1, str(k)))
    body = ",\n".join(f"  {json.dumps(str(k))}: {json.dumps(d[k], sort_keys=True)}" for k in keys)
    return "{\n" + body + "\n}\n"


def _floats(a: np.ndarray, digits: int) -> list[float]:
    return [round(float(x), digits) for x in np.asarray(a).reshape(-1)]


@dataclass
class SynthReport:
    """What ``generate`` wrote and how fast. splits: name -> counts and visib_fract stats."""

    out: str
    seed: int
    noise: bool
    frames: int
    seconds: float
    objects: list[dict[str, Any]]
    splits: dict[str, dict[str, Any]]

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("inf")


def _prepare_out(out: Path) -> Path:
    """The temporary folder to write into; refuses to replace what synth did not write."""
    if out.exists() and not (out / _MARKER).exists() and (not out.is_dir() or any(out.iterdir())):
        raise DatasetError(
            f"{out}: exists and is not an rcvbench synthetic dataset "
            f"(no {_MARKER}); refusing to overwrite it"
        )
    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        if not (tmp / _INCOMPLETE).exists():
            raise DatasetError(
                f"{tmp}: exists and was not left by an interrupted synth; "
                "remove it or choose another --out"
            )
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    (tmp / _INCOMPLETE).write_text("written by rcvbench synth; incomplete until renamed\n")
    return tmp


def _finish(tmp: Path, out: Path) -> None:
    (tmp / _INCOMPLETE).unlink()
    if out.exists():
        old = out.with_name(out.name + ".old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old)
    else:
        os.replace(tmp, out)


def dataset_id(cfg: SynthConfig, seed: int) -> str:
    """12-hex id of the dataset ``(cfg, seed)`` generates (``config.digest`` of its scope)."""
    return digest(cfg, DATASET, seed=seed)


def is_current(out: str | Path, cfg: SynthConfig, seed: int) -> bool:
    """Whether ``out`` is a complete synthetic dataset written with this config and seed."""
    try:
        info = json.loads((Path(out) / _MARKER).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(info, dict) and info.get("dataset_id") == dataset_id(cfg, seed)


def ensure(
    out: str | Path, cfg: SynthConfig, seed: int, progress: bool = True
) -> SynthReport | None:
    """Generate the dataset into ``out`` unless it is already there; the report if it ran.

    The one way every stage (training, ablation stores, the demo) gets its synthetic data.
    """
    if is_current(out, cfg, seed):
        return None
    return generate(out, cfg, seed, progress=progress)


def generate(out: str | Path, cfg: SynthConfig, seed: int, progress: bool = True) -> SynthReport:
    """Write the synthetic BOP dataset to ``out`` and report what was written and how fast."""
    out = Path(out)
    if cfg.objects_per_scene > cfg.n_objects or cfg.n_objects < 1:
        raise ConfigError(
            f"synth: objects_per_scene = {cfg.objects_per_scene} must lie in "
            f"[1, n_objects = {cfg.n_objects}]"
        )
    start = time.perf_counter()
    tmp = _prepare_out(out)
    objects = [make_object(i) for i in range(1, cfg.n_objects + 1)]
    for o in objects:
        ply = ply_bytes(o.vertices, o.normals, o.faces, f"rcvbench synthetic object {o.name} (mm)")
        (tmp / "models").mkdir(exist_ok=True)
        _write(tmp / "models" / f"obj_{o.obj_id:06d}.ply", ply)
    (tmp / "models/models_info.json").write_text(json_text(models_info(objects)))
    camera = {
        "cx": CX,
        "cy": CY,
        "depth_scale": DEPTH_SCALE,
        "fx": FX,
        "fy": FY,
        "height": HEIGHT,
        "width": WIDTH,
    }
    (tmp / "camera.json").write_text(json.dumps(camera, indent=2, sort_keys=True) + "\n")

    lvl = level(cfg.level)
    plan = [
        (lvl.train, cfg.train_scenes, cfg.train_frames_per_scene),
        (lvl.test, cfg.test_scenes, cfg.test_frames_per_scene),
    ]
    n_total = sum(s * f for _, s, f in plan)
    stats: dict[str, dict[str, Any]] = {}
    targets: list[dict[str, int]] = []
    bar = progress_bar(n_total, "synth", enabled=progress, unit="frame")  # a log: 10 % lines
    with ThreadPoolExecutor(max_workers=2) as pool:
        for split_index, (style, n_scenes, n_frames) in enumerate(plan):
            fracs: list[float] = []
            for scene_id in range(n_scenes):
                found = _write_scene(
                    tmp / style.name / f"{scene_id:06d}",
                    objects,
                    cfg,
                    style,
                    n_frames,
                    (seed, split_index, scene_id),
                    pool,
                    bar,
                )
                for im_id, obj_id, vf in found:
                    fracs.append(vf)
                    if style is lvl.test and vf >= TARGET_MIN_VISIB:
                        targets.append(
                            {
                                "im_id": im_id,
                                "inst_count": 1,
                                "obj_id": obj_id,
                                "scene_id": scene_id,
                            }
                        )
            stats[style.name] = _split_stats(n_scenes, n_scenes * n_frames, fracs)
    bar.close()
    targets.sort(key=lambda t: (t["scene_id"], t["im_id"], t["obj_id"]))
    (tmp / "test_targets_bop19.json").write_text(
        "[\n" + ",\n".join("  " + json.dumps(t, sort_keys=True) for t in targets) + "\n]\n"
    )
    report_objects = [
        {
            "id": o.obj_id,
            "name": o.name,
            "diameter_mm": round(o.diameter, 1),
            "symmetry": _sym_kind(o),
        }
        for o in objects
    ]
    info = {
        "generator": "rcvbench.data.synth",
        "dataset_id": dataset_id(cfg, seed),
        "seed": seed,
        "synth": asdict(cfg),
        "objects": report_objects,
    }
    (tmp / _MARKER).write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    _finish(tmp, out)
    return SynthReport(
        str(out), seed, cfg.noise, n_total, time.perf_counter() - start, report_objects, stats
    )


def _sym_kind(o: SynthObject) -> str:
    kinds = [
        k
        for k, v in (("discrete", o.symmetries_discrete), ("continuous", o.symmetries_continuous))
        if v
    ]
    return "+".join(kinds) or "none"


def _split_stats(scenes: int, frames: int, fracs: list[float]) -> dict[str, Any]:
    v = np.asarray(fracs, np.float64)
    s: dict[str, Any] = {"scenes": scenes, "frames": frames, "instances": len(v)}
    if len(v):
        s.update(
            visib_min=float(v.min()),
            visib_mean=float(v.mean()),
            visib_median=float(np.median(v)),
            below_half=int((v < 0.5).sum()),
            invisible=int((v == 0).sum()),
        )
    return s


def _write_scene(
    d: Path,
    objects: list[SynthObject],
    cfg: SynthConfig,
    style: SplitStyle,
    n_frames: int,
    key: tuple[int, int, int],
    pool: ThreadPoolExecutor,
    bar,
) -> list[tuple[int, int, float]]:
    """One scene: lay it out, render every frame, write images and the three JSONs.

    PNGs are encoded and written by ``pool`` while the next frame renders.
    Returns (im_id, obj_id, visib_fract) of every target instance.
    """
    rng = np.random.default_rng(list(key))
    placed = layout_scene(objects, cfg, style, rng)
    renderer = SceneRenderer(placed)
    targets = [k for k, p in enumerate(placed) if p.obj_id > 0]
    for sub in ("depth", "mask", "mask_visib"):
        (d / sub).mkdir(parents=True, exist_ok=True)
    scene_camera, scene_gt, scene_gt_info = {}, {}, {}
    found: list[tuple[int, int, float]] = []
    pending: list[Future] = []
    for im_id in range(n_frames):
        frame_rng = np.random.default_rng([*key, im_id])
        R_w2c, t_w2c, r, silhouettes = _view(renderer, targets, style, cfg.noise, frame_rng, d)
        depth = sensor_depth(r, cfg.noise, frame_rng)
        pending.append(pool.submit(_write_png, d / f"depth/{im_id:06d}.png", depth))
        scene_camera[im_id] = {
            "cam_K": _floats(K_LINEMOD, 8),
            "depth_scale": DEPTH_SCALE,
            "cam_R_w2c": _floats(R_w2c, 10),
            "cam_t_w2c": _floats(t_w2c * 1000, 6),
        }
        scene_gt[im_id], scene_gt_info[im_id] = [], []
        for gt_id, k in enumerate(targets):
            gt, info, mask, visib = _annotate(renderer, k, R_w2c, t_w2c, r, depth, silhouettes[k])
            scene_gt[im_id].append(gt)
            scene_gt_info[im_id].append(info)
            found.append((im_id, gt["obj_id"], info["visib_fract"]))
            name = f"{im_id:06d}_{gt_id:06d}.png"
            pending.append(pool.submit(_write_png, d / "mask" / name, mask))
            pending.append(pool.submit(_write_png, d / "mask_visib" / name, visib))
        pending = _drain(pending, limit=64)
        bar.update(1)
    _drain(pending, limit=0)
    (d / "scene_camera.json").write_text(json_text(scene_camera))
    (d / "scene_gt.json").write_text(json_text(scene_gt))
    (d / "scene_gt_info.json").write_text(json_text(scene_gt_info))
    return found


def _view(
    renderer: SceneRenderer,
    targets: list[int],
    style: SplitStyle,
    incidence: bool,
    rng: np.random.Generator,
    where: Path,
):
    """A viewpoint of the scene that shows every target at least ``style.min_visib``.

    Returns R_w2c, t_w2c, the render and {target: silhouette} (see
    :meth:`SceneRenderer.silhouette`). Views are drawn from ``rng`` until one passes (one
    draw when ``min_visib`` is 0); ConfigError after VIEW_TRIES.
    """
    others = [p for p in renderer.placed if p.obj_id == 0]
    for _ in range(VIEW_TRIES):
        R_w2c, t_w2c = sample_camera([renderer.placed[k] for k in targets], others, style, rng)
        r = renderer.render(R_w2c, t_w2c, incidence=incidence)
        sil = {k: renderer.silhouette(k, R_w2c, t_w2c, r) for k in targets}
        if style.min_visib <= 0 or all(
            _visib_fract(r, k, sil[k][1]) >= style.min_visib for k in targets
        ):
            return R_w2c, t_w2c, r, sil
    raise ConfigError(
        f"synth: {where}: no view in {VIEW_TRIES} shows every target at least "
        f"{style.min_visib:.0%} visible; lower synth.objects_per_scene or "
        "synth.distractors_per_scene"
    )


def _visib_fract(r: Render, k: int, px_all: int) -> float:
    """BOP's visib_fract of item k: visible pixels over its whole silhouette's."""
    return int(np.count_nonzero(r.inst == k)) / px_all if px_all else 0.0


def _annotate(
    renderer: SceneRenderer, k: int, R_w2c, t_w2c, r: Render, depth: np.ndarray, silhouette
):
    """scene_gt and scene_gt_info entries of placed item k, and its mask and mask_visib.

    silhouette: (mask, px_count_all, bbox_obj) of k alone (SceneRenderer.silhouette).
    Masks are (H, W) uint8 0/255 as BOP stores them.
    """
    p = renderer.placed[k]
    R, t = R_w2c @ p.R, R_w2c @ p.t + t_w2c  # model to camera
    gt = {"cam_R_m2c": _floats(R, 10), "cam_t_m2c": _floats(t * 1000, 6), "obj_id": p.obj_id}
    mask, px_all, bbox_obj = silhouette
    visib = r.inst == k
    n_visib = int(np.count_nonzero(visib))
    info = {
        "bbox_obj": bbox_obj,
        "bbox_visib": mask_bbox(visib),
        "px_count_all": px_all,
        "px_count_valid": int(np.count_nonzero(depth[mask])),
        "px_count_visib": n_visib,
        "visib_fract": round(n_visib / px_all, 6) if px_all else 0.0,
    }
    return gt, info, mask.astype(np.uint8) * 255, visib.astype(np.uint8) * 255


def _write_png(path: Path, image: np.ndarray) -> None:
    _write(path, png_bytes(image))


def _drain(pending: list[Future], limit: int) -> list[Future]:
    """Wait for the oldest writes until at most ``limit`` are in flight (bounds memory)."""
    while len(pending) > limit:
        pending.pop(0).result()
    return pending


def format_report(report: SynthReport) -> str:
    """The summary ``rcvbench synth`` prints."""
    lines = [
        f"wrote {report.out}  (seed {report.seed}, noise {'on' if report.noise else 'off'})",
        f"{report.frames} frames in {report.seconds:.1f} s = {report.frames_per_s:.1f} frames/s",
        "",
        "objects",
    ]
    for o in report.objects:
        lines.append(
            f"  {o['id']:>3}  {o['name']:<12} {o['diameter_mm']:>6.1f} mm  {o['symmetry']}"
        )
    lines += ["", "splits"]
    for name, s in report.splits.items():
        line = (
            f"  {name:<6} {s['scenes']:>3} scenes {s['frames']:>5} frames "
            f"{s['instances']:>6} instances"
        )
        if s["instances"]:
            line += (
                f"   visib_fract min {s['visib_min']:.2f} median {s['visib_median']:.2f} "
                f"mean {s['visib_mean']:.2f}, {s['below_half']} below 0.5, "
                f"{s['invisible']} hidden"
            )
        lines.append(line)
    return "\n".join(lines)


__all__ = [
    "generate",
    "is_current",
    "ensure",
    "dataset_id",
    "format_report",
    "SynthReport",
    "make_object",
    "RECIPES",
    "K_LINEMOD",
    "WIDTH",
    "HEIGHT",
    "DEPTH_SCALE",
    "SceneRenderer",
    "pixel_rays",
    "sensor_depth",
    "layout_scene",
    "look_at",
    "diameter_of",
    "ply_bytes",
    "models_info",
]
