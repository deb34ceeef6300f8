"""Triangulating a depth point set, and the face adjacency SubdivNet convolves over.

``triangulate_grid`` connects the depth pixels each point came from: every 2x2 pixel cell
is split along the same diagonal, (u, v)-(u+1, v+1), and a triangle is kept only where all
three of its pixels carry a point. With every diagonal one way, the grid at stride 2s is
the grid at stride s coarsened by exact 1 -> 4 subdivision (each coarse triangle covers
four fine ones), which is the pooling hierarchy SubdivNet needs.
``triangulate_delaunay`` is the alternative for points without a pixel grid: a Delaunay
triangulation of their image-plane projections. Both wind faces the same way: with u right
and v down, the signed area (b - a) x (c - a) is negative, so for points in the camera
frame (x ~ u, y ~ v, z forward) the face normal (b - a) x (c - a) points to the camera.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import Delaunay, QhullError

from rcvbench.errors import InputError
from rcvbench.ops import cache


def _check_pairs(op: str, name: str, x: object, integer: bool) -> torch.Tensor:
    t = torch.as_tensor(x)
    if t.ndim != 2 or t.shape[-1] != 2:
        raise InputError(f"{op}: {name} must have shape (N, 2), got {tuple(t.shape)}")
    if integer and (t.is_floating_point() or t.is_complex()):
        raise InputError(f"{op}: {name} must hold integer pixel coordinates, got {t.dtype}")
    if not integer and t.is_floating_point() and not bool(torch.isfinite(t).all()):
        raise InputError(f"{op}: {name} contains NaN or infinite coordinates")
    return t


def triangulate_grid(pixels, height: int, width: int) -> torch.Tensor:
    """Triangles of the depth pixel grid.

    pixels: (N, 2) int, (u, v) = (column, row) of each point, distinct, inside the image.
    Returns faces: (F, 3) long indices into the points, two per 2x2 cell whose pixels all
    carry points: (a, c, d) and (a, d, b) with a = (u, v), b = (u+1, v), c = (u, v+1),
    d = (u+1, v+1); cells in row-major order. A full H x W grid gives 2 (H-1)(W-1) faces.
    Built on the CPU (it is integer bookkeeping), returned on the device of ``pixels``.
    """
    px = _check_pairs("triangulate_grid", "pixels", pixels, integer=True)
    device, px = px.device, px.long().cpu()
    u, v = px[:, 0], px[:, 1]
    if len(px) and (u.min() < 0 or v.min() < 0 or u.max() >= width or v.max() >= height):
        raise InputError(
            f"triangulate_grid: pixels must lie in [0, {width}) x [0, {height}) "
            f"(u, v), got u {int(u.min())}..{int(u.max())}, "
            f"v {int(v.min())}..{int(v.max())}"
        )
    flat = v * width + u
    if len(px) and int(torch.bincount(flat, minlength=1).max()) > 1:
        raise InputError(
            "triangulate_grid: pixels holds the same (u, v) twice (expected one point per pixel)"
        )
    grid = torch.full((height, width), -1, dtype=torch.long)
    grid.view(-1)[flat] = torch.arange(len(px))
    a, b = grid[:-1, :-1], grid[:-1, 1:]
    c, d = grid[1:, :-1], grid[1:, 1:]
    faces = torch.stack([torch.stack([a, c, d], -1), torch.stack([a, d, b], -1)], dim=2)
    faces = faces.reshape(-1, 3)
    return faces[(faces >= 0).all(dim=1)].to(device)


def triangulate_delaunay(uv) -> torch.Tensor:
    """Delaunay triangulation (scipy.spatial.Delaunay) of image-plane projections.

    uv: (N, 2) float, e.g. pixel coordinates (u, v) of each point. Returns faces: (F, 3)
    long, wound like :func:`triangulate_grid`. Needs 3 or more points not all on one line;
    duplicate positions are triangulated once (the extra copies belong to no face).
    """
    t = _check_pairs("triangulate_delaunay", "uv", uv, integer=False)
    if len(t) < 3:
        raise InputError(f"triangulate_delaunay: uv has {len(t)} points, expected >= 3")
    return cache.single("triangulate_delaunay", (), (t,), _delaunay)[0]


def _delaunay(t: torch.Tensor) -> tuple[torch.Tensor]:
    pts = t.detach().cpu().double().numpy()
    try:
        faces = Delaunay(pts).simplices.astype(np.int64)
    except QhullError as e:
        raise InputError(
            "triangulate_delaunay: uv points are degenerate "
            f"(all on one line?): {str(e).splitlines()[0]}"
        ) from None
    a, b, c = (pts[faces[:, j]] for j in range(3))
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    flip = area > 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return (torch.from_numpy(faces).to(t.device),)


def face_adjacency(faces) -> torch.Tensor:
    """Edge neighbours of each triangle.

    faces: (F, 3) long. Returns (F, 3) long: entry j is the face sharing edge
    (faces[f, j], faces[f, (j + 1) % 3]), or -1 where that edge is on the boundary.
    An edge shared by more than two faces (non-manifold) raises InputError.
    """
    f = torch.as_tensor(faces)
    if f.ndim != 2 or f.shape[-1] != 3 or f.is_floating_point():
        raise InputError(
            f"face_adjacency: faces must be a (F, 3) integer tensor, got {tuple(f.shape)} {f.dtype}"
        )
    if len(f) == 0:
        return torch.empty(0, 3, dtype=torch.long, device=f.device)
    return cache.single("face_adjacency", (), (f,), _face_adjacency)[0]


def _face_adjacency(f: torch.Tensor) -> tuple[torch.Tensor]:
    device, f = f.device, f.long().cpu()
    n_faces = len(f)
    lo = torch.minimum(f, f.roll(-1, dims=1))
    hi = torch.maximum(f, f.roll(-1, dims=1))
    key = (lo * (int(f.max()) + 1) + hi).reshape(-1)  # one key per half-edge
    order = torch.argsort(key, stable=True)
    same = key[order][1:] == key[order][:-1]
    if bool((same[1:] & same[:-1]).any()):
        raise InputError(
            "face_adjacency: an edge is shared by more than two faces "
            "(expected a manifold triangulation)"
        )
    i = torch.nonzero(same).squeeze(1)
    adj = torch.full((3 * n_faces,), -1, dtype=torch.long)
    adj[order[i]] = order[i + 1] // 3
    adj[order[i + 1]] = order[i] // 3
    return (adj.reshape(n_faces, 3).to(device),)


def faces_to_points(face_features: torch.Tensor, faces, n_points: int) -> torch.Tensor:
    """Per-point mean of the features of its incident faces (zeros for a point in no face).

    face_features: (B, F, C) or (F, C); faces: (F, 3) long. Returns (B, N, C) or (N, C)
    with N = ``n_points``. Differentiable w.r.t. face_features.
    """
    f = torch.as_tensor(faces, device=face_features.device).long()
    squeeze = face_features.ndim == 2
    x = face_features.unsqueeze(0) if squeeze else face_features
    if x.ndim != 3 or x.shape[1] != len(f):
        raise InputError(
            f"faces_to_points: face_features must have shape (B, F, C) with "
            f"F = {len(f)}, got {tuple(face_features.shape)}"
        )
    b, _, c = x.shape
    idx = f.reshape(-1)  # (3F,) vertex of each face corner
    summed = x.new_zeros(b, n_points, c).index_add(1, idx, x.repeat_interleave(3, dim=1))
    count = torch.bincount(idx, minlength=n_points).clamp(min=1).to(x.dtype)
    out = summed / count.view(1, -1, 1)
    return out[0] if squeeze else out
