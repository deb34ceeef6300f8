"""Compiled (numba, CPU) FPS and ball query, the coordinate ops a training step misses in the
cache cost most, and the max pool's forward.

The CPU presets draw most training samples only a few times, so the coordinate cache
(:mod:`rcvbench.ops.cache`) mostly misses and every step pays for FPS, ball query and the
interpolation kNN afresh (docs/profile.md, "Cold steps"). NumPy's FPS makes ~10 passes over
(B, N) per centre, the KD-tree's ball query builds Python lists of every point in every
ball. Here each is one loop, and each returns exactly what the path it replaces returns:

- :func:`fps`: the NumPy loop's float32 arithmetic, ((dx^2 + dy^2) + dz^2), in the same
  order, first maximum on ties: the same indices.
- :func:`ball_query`: the first ``k`` points in index order with float32 direct-difference
  d2 < radius^2 (the KD-tree path's exact test), padded with the first; a query whose ball
  is empty gets its nearest point by float64 distance (what the tree's query returns). The
  scan stops at the ``k``-th point found, so a full ball costs ~k N / (points in it).
- :func:`max_rows`: ``torch.max(x, dim=1)`` of a (G, K, C) array, values and first indices,
  in one pass: torch's max with indices over a middle axis is ~8x slower on CPU than this
  (and than ``amax``, which has no indices), and the max pool's backward needs them.

Compiled once and cached on disk beside the package (a few seconds on the first call after
an install). Everything runs on the calling thread: the ops are called per training step,
where the dense layers own the thread budget. kNN stays on the KD-tree: a compiled grid
search was no faster at the interpolations' k = 3 and breaks exact distance ties by index
where the tree does not, which changes training (docs/profile.md, item 8).
"""

from __future__ import annotations

import numpy as np

from rcvbench.jit import jit  # the float order is the contract: no fastmath


@jit
def _update(xe, ye, ze, px, py, pz, min_d2):  # pragma: no cover - compiled
    """min_d2[j] = min(min_d2[j], |p_j - p|^2): the NumPy loop's float32 operations in its
    order, ((dx^2 + dy^2) + dz^2). No reduction in the loop, so LLVM vectorises it."""
    for j in range(xe.shape[0]):
        dx = xe[j] - px
        dy = ye[j] - py
        dz = ze[j] - pz
        d2 = dx * dx + dy * dy + dz * dz
        m = min_d2[j]
        min_d2[j] = d2 if d2 < m else m


@jit
def _first_max(v, b):  # pragma: no cover - compiled
    """The index of the first maximum of v (as argmax), the maximum in 8 independent chains
    ``b`` (8,) (a scalar max reduction is latency-bound; max is exact in any order)."""
    n = v.shape[0]
    b[:] = -np.inf
    n8 = n - n % 8
    for j in range(0, n8, 8):
        for lane in range(8):
            x = v[j + lane]
            if x > b[lane]:
                b[lane] = x
    best = b.max()
    for j in range(n8, n):
        if v[j] > best:
            best = v[j]
    for j in range(n):
        if v[j] == best:
            return j
    return 0


@jit
def _fps(x, y, z, s, starts):  # pragma: no cover - compiled
    """x, y, z: (B, N) float32 coordinates, one array each (contiguous for the vector loop)."""
    b, n = x.shape
    idx = np.empty((b, s), dtype=np.int64)
    min_d2 = np.empty(n, dtype=np.float32)
    lanes = np.empty(8, dtype=np.float32)
    for e in range(b):
        xe, ye, ze = x[e], y[e], z[e]
        min_d2[:] = np.float32(np.inf)
        cur = starts[e]
        for i in range(s):
            idx[e, i] = cur
            _update(xe, ye, ze, xe[cur], ye[cur], ze[cur], min_d2)
            cur = _first_max(min_d2, lanes)
    return idx


def fps(xyz: np.ndarray, s: int, starts: np.ndarray) -> np.ndarray:
    """xyz: (B, N, 3) float32, starts: (B,) int -> (B, S) int64 farthest-point indices."""
    x, y, z = (np.ascontiguousarray(xyz[..., a], dtype=np.float32) for a in range(3))
    return _fps(x, y, z, s, starts.astype(np.int64))


@jit
def _ball_query(query, ref, r2, k):  # pragma: no cover - compiled
    b, s, _ = query.shape
    n = ref.shape[1]
    out = np.empty((b, s, k), dtype=np.int64)
    for e in range(b):
        for i in range(s):
            qx, qy, qz = query[e, i, 0], query[e, i, 1], query[e, i, 2]
            count = 0
            for j in range(n):
                dx = ref[e, j, 0] - qx
                dy = ref[e, j, 1] - qy
                dz = ref[e, j, 2] - qz
                if dx * dx + dy * dy + dz * dz < r2:
                    out[e, i, count] = j
                    count += 1
                    if count == k:
                        break
            if count == 0:  # the nearest point, by float64 distance
                best, best_j = np.inf, 0
                for j in range(n):
                    dx = np.float64(ref[e, j, 0]) - np.float64(qx)
                    dy = np.float64(ref[e, j, 1]) - np.float64(qy)
                    dz = np.float64(ref[e, j, 2]) - np.float64(qz)
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 < best:
                        best, best_j = d2, j
                out[e, i, 0] = best_j
                count = 1
            for c in range(count, k):
                out[e, i, c] = out[e, i, 0]
    return out


def ball_query(query: np.ndarray, ref: np.ndarray, radius: float, k: int) -> np.ndarray:
    """query: (B, S, 3), ref: (B, N, 3) float32 -> (B, S, k) int64 (see the module doc)."""
    r2 = np.float32(radius) * np.float32(radius)
    q = np.ascontiguousarray(query, dtype=np.float32)
    r = np.ascontiguousarray(ref, dtype=np.float32)
    return _ball_query(q, r, r2, k)


@jit
def _max_rows(x, values, index):  # pragma: no cover - compiled
    """values[g, c] = max_j x[g, j, c] and index[g, c] its first j, NaN above everything
    (torch.max's values and indices). The c loop has no reduction: LLVM vectorises it."""
    g_n, k, c_n = x.shape
    for g in range(g_n):
        for c in range(c_n):
            values[g, c] = x[g, 0, c]
            index[g, c] = 0
        for j in range(1, k):
            for c in range(c_n):
                v = x[g, j, c]
                best = values[g, c]
                take = v > best or (v != v and best == best)
                values[g, c] = v if take else best
                index[g, c] = j if take else index[g, c]


def max_rows(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x: (G, K, C) float32 -> the max over K (G, C) float32 and its first index (G, C) int64:
    ``torch.max(x, dim=1)``'s values and indices, bit for bit."""
    x = np.ascontiguousarray(x, dtype=np.float32)
    values = np.empty((x.shape[0], x.shape[2]), dtype=np.float32)
    index = np.empty((x.shape[0], x.shape[2]), dtype=np.int64)
    _max_rows(x, values, index)
    return values, index
