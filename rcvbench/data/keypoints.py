"""Keypoint selection per object model: K points in the model frame whose radii are voted for.

Strategies (``data.keypoint_strategy``):

- ``disperse`` (default, RCVPose-style): keypoints far from the object. The candidates are
  the 8 corners of the object's bounding box grown about its centre by ``scale``
  half-extents; greedy farthest-point selection starting at the (+, +, +) corner picks K
  mutually distant ones. For K > 8 the grown box's 12 edge midpoints and 6 face centres
  follow (K <= 26). With
  ``scale > 1`` every keypoint lies outside the object's bounding box. RCVPose found
  keypoints away from the surface vote more accurately; the paper does not say how they
  were chosen, so this is our deterministic choice.
- ``fps`` (PVN3D-style surface keypoints): farthest-point sampling on the model vertices,
  seeded with the bounding-box centre (which is not itself returned). ``scale`` is unused.
- ``bbox``: the bounding-box centre, then corners of the box grown by ``scale``.

Every strategy refuses a collinear choice: the pose fit (Horn/Umeyama) needs at least three
non-collinear keypoints, so a candidate that would leave the set collinear is skipped.
"""

from __future__ import annotations

import itertools

import numpy as np

from rcvbench.config import KEYPOINT_STRATEGIES
from rcvbench.data.types import ObjectModel
from rcvbench.errors import ConfigError, InputError

_COLLINEAR_TOL = 1e-6  # relative: second singular value / first


def select_keypoints(
    model: ObjectModel,
    k: int = 3,
    strategy: str = "disperse",
    scale: float = 2.0,
    gen: np.random.Generator | None = None,
) -> np.ndarray:
    """K keypoints of ``model`` in its model frame.

    model: the object (``min_corner`` (3,), ``extent`` (3,), ``points`` (P, 3) metres).
    k: number of keypoints, >= 3.  strategy: ``disperse`` | ``fps`` | ``bbox``.
    scale: ``disperse``/``bbox``: box growth in half-extents (> 0).
    gen: ``fps`` only: if given, FPS starts from a random vertex instead of the vertex
        farthest from the centre; ``disperse`` and ``bbox`` are fully deterministic.
    Returns (K, 3) float32 metres, never collinear.
    """
    if strategy not in KEYPOINT_STRATEGIES:
        raise ConfigError(
            f"data.keypoint_strategy = {strategy!r} is not one of {', '.join(KEYPOINT_STRATEGIES)}"
        )
    if k < 3:
        raise ConfigError(
            f"data.n_keypoints = {k} must be >= 3 (a rigid fit needs three non-collinear keypoints)"
        )
    if not scale > 0:
        raise ConfigError(f"data.keypoint_scale = {scale!r} must be > 0")
    center, half = _bbox(model)
    if strategy == "disperse":
        # Corners first (farthest from the object), then edge midpoints and face centres.
        grid = np.array(list(itertools.product((1, 0, -1), repeat=3)), np.float64)
        grid = grid[np.argsort(-np.abs(grid).sum(axis=1), kind="stable")][:26]
        candidates = center + scale * grid * half
        corners = _greedy_farthest(
            candidates[:8], min(k, 8), start=[0], name="disperse", obj=model.obj_id
        )
        start = [int(np.flatnonzero((candidates == c).all(axis=1))[0]) for c in corners]
        chosen = _greedy_farthest(candidates, k, start=start, name="disperse", obj=model.obj_id)
    elif strategy == "bbox":
        corners = np.array(list(itertools.product((1, -1), repeat=3)), np.float64)
        candidates = np.concatenate([center[None], center + scale * corners * half])
        chosen = _greedy_farthest(candidates, k, start=[0], name="bbox", obj=model.obj_id)
    else:
        vertices = np.asarray(model.points, np.float64)
        if gen is None:
            first = int(np.argmax(np.linalg.norm(vertices - center, axis=1)))
        else:
            first = int(gen.integers(len(vertices)))
        chosen = _greedy_farthest(
            vertices, k, start=[first], name="fps", obj=model.obj_id, seed_points=center[None]
        )
    return chosen.astype(np.float32)


def is_collinear(points: np.ndarray, tol: float = _COLLINEAR_TOL) -> bool:
    """Whether (P, 3) points lie on one line (or one point), relative tolerance ``tol``."""
    points = np.asarray(points, np.float64)
    if len(points) < 3:
        return True
    s = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return bool(s[0] == 0 or s[1] <= tol * s[0])


def _bbox(model: ObjectModel) -> tuple[np.ndarray, np.ndarray]:
    """Bounding-box centre (3,) and half-extents (3,) in metres, from ``models_info``."""
    half = np.asarray(model.extent, np.float64) / 2
    center = np.asarray(model.min_corner, np.float64) + half
    if not np.all(np.isfinite(half)) or np.count_nonzero(half > 0) < 2:
        raise InputError(
            f"object {model.obj_id}: extent {list(model.extent)} is degenerate "
            "(need a positive size along at least two axes for keypoints)"
        )
    return center, half


def _greedy_farthest(
    candidates: np.ndarray,
    k: int,
    start: list[int],
    name: str,
    obj: int,
    seed_points: np.ndarray | None = None,
) -> np.ndarray:
    """Farthest-point selection of ``k`` rows of ``candidates`` (C, 3) -> (k, 3).

    ``start`` rows are taken first; each next pick maximises the distance to everything
    chosen so far (plus ``seed_points``, which are never returned), ties broken by the
    lowest index, skipping candidates that would leave exactly-three-point sets collinear.
    """
    if k > len(candidates):
        raise ConfigError(
            f"data.n_keypoints = {k}: strategy {name!r} has only "
            f"{len(candidates)} candidates for object {obj}"
        )
    chosen = list(start)
    refs = [candidates[i] for i in chosen]
    if seed_points is not None:
        refs += list(seed_points)
    dist = np.min(np.linalg.norm(candidates[:, None] - np.array(refs)[None], axis=2), axis=1)
    while len(chosen) < k:
        order = np.argsort(-dist, kind="stable")  # farthest first, lowest index on ties
        for i in order:
            if i in chosen or dist[i] == 0:
                continue
            # Only the third point can make the set collinear; after that rank 2 stays.
            if len(chosen) == 2 and is_collinear(candidates[chosen + [i]]):
                continue
            break
        else:
            raise InputError(
                f"object {obj}: strategy {name!r} cannot find {k} distinct non-collinear keypoints"
            )
        chosen.append(int(i))
        dist = np.minimum(dist, np.linalg.norm(candidates - candidates[i], axis=1))
    return candidates[chosen]


__all__ = ["select_keypoints", "is_collinear"]
