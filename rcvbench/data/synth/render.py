"""Ray-cast rendering: depth and first-hit instance ids of a whole scene per viewpoint, and
each target's full silhouette (open3d ``RaycastingScene``; table pixels analytically)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from rcvbench._open3d import open3d as o3d
from rcvbench.data.synth.camera import CX, CY, FX, FY, HEIGHT, WIDTH
from rcvbench.data.synth.layout import TABLE_HALF, Placed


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
