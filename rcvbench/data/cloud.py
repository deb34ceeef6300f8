"""Depth map -> scene point cloud: back-projection, sampling to N, labels, normalisation.

The paper (Sec. 5.2): "we use the camera intrinsic parameters to transform the depth maps
into point clouds. Each point cloud is then downsampled to contain a total of N = 2^15
points ... then recentered based on its bounding box, and normalized based on its maximum
point value."

Conventions:
- pixels are ``(u, v)`` = (column, row) with pixel centres at integer coordinates, as in
  BOP and bop_toolkit (``u = K @ p / z`` lands on the pixel index, no half-pixel offset);
- points are in the camera frame, metres, float32;
- the network sees normalised points; radii targets and voting stay in metres, so
  :meth:`Normalisation.invert_length` is only needed where a length is predicted in
  normalised units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rcvbench.errors import InputError


def backproject(depth: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points of the valid pixels of a depth map (pinhole model).

    depth: (H, W) metres; pixels with depth <= 0 or non-finite are invalid (no reading).
    K: (3, 3) intrinsics; ``[u, v, 1]^T ~ K @ p``.
    Returns ``points`` (P, 3) float32 metres and ``pixels`` (P, 2) int32 ``(u, v)``, one row
    per valid pixel in row-major order (v, then u), so ``p = depth[v, u] * K^-1 [u, v, 1]``.
    """
    pixels = valid_pixels(depth)
    return backproject_pixels(depth, K, pixels), pixels


def valid_pixels(depth: np.ndarray) -> np.ndarray:
    """(P, 2) int32 ``(u, v)`` of the pixels with a depth reading (> 0, finite), row-major.

    depth: (H, W) metres.
    """
    depth = np.asarray(depth)
    return pixels_of(valid_flat(depth), depth.shape[1])


def valid_flat(depth: np.ndarray) -> np.ndarray:
    """(P,) int64 row-major flat indices of the pixels with a depth reading (> 0, finite).

    depth: (H, W) metres. Cheaper than :func:`valid_pixels` when only some are needed.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise InputError(f"backproject: depth must be (H, W), got shape {depth.shape}")
    return np.flatnonzero(np.isfinite(depth) & (depth > 0))


def pixels_of(flat: np.ndarray, width: int) -> np.ndarray:
    """(P, 2) int32 ``(u, v)`` of row-major flat pixel indices (P,) in an image ``width`` wide."""
    out = np.empty((len(flat), 2), np.int32)
    out[:, 1], out[:, 0] = np.divmod(flat, width)
    return out


def backproject_pixels(depth: np.ndarray, K: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Camera-frame points of the given pixels: ``depth[v, u] * K^-1 [u, v, 1]``.

    depth: (H, W) metres.  K: (3, 3).  pixels: (P, 2) int ``(u, v)`` inside the image.
    Returns (P, 3) float32 metres. Sampling pixels first and back-projecting only those is
    what :mod:`rcvbench.data.samples` does (N = 2^15 of ~300k pixels).
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise InputError(f"backproject: K must be (3, 3), got shape {K.shape}")
    u, v = pixels[:, 0], pixels[:, 1]
    z = depth[v, u].astype(np.float64)
    # Rays through pixel centres, ray = K^-1 [u, v, 1] (handles skew and non-square pixels),
    # written per row of K^-1: a (P, 3) @ (3, 3) matmul is several times slower in numpy.
    k_inv = np.linalg.inv(K)
    uf, vf = u.astype(np.float64), v.astype(np.float64)
    rays = [k_inv[i, 0] * uf + k_inv[i, 1] * vf + k_inv[i, 2] for i in range(3)]
    points = np.empty((len(z), 3), np.float32)
    scale = z / rays[2]
    for i in range(3):
        points[:, i] = rays[i] * scale
    return points


def project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pinhole projection, the inverse of :func:`backproject` on its pixels.

    points: (P, 3) camera frame, z > 0.  K: (3, 3).  Returns (P, 2) float64 ``(u, v)``.
    """
    uvw = np.asarray(points, dtype=np.float64) @ np.asarray(K, dtype=np.float64).T
    return uvw[:, :2] / uvw[:, 2:3]


def sample_indices(n_available: int, n: int, gen: np.random.Generator) -> np.ndarray:
    """Up to ``n`` distinct indices into ``range(n_available)``, sorted ascending.

    Without replacement. If ``n_available <= n`` every index is returned (fewer than ``n``):
    the caller pads and keeps a validity mask; nothing is ever duplicated.
    Sorting keeps the row-major pixel order of :func:`backproject` (the depth-grid meshing
    of the SubdivNet backend relies on neighbouring pixels staying recognisable).
    Returns (min(n, n_available),) int64.
    """
    if n_available < 0 or n < 0:
        raise InputError(
            f"sample_indices: sizes must be >= 0, got n_available={n_available}, n={n}"
        )
    if n_available <= n:
        return np.arange(n_available, dtype=np.int64)
    idx = gen.choice(n_available, size=n, replace=False)
    return np.sort(idx).astype(np.int64)


def labels_from_mask(pixels: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per-point foreground labels read from a visible-object mask (``mask_visib``).

    pixels: (N, 2) int ``(u, v)``.  mask: (H, W) bool.  Returns (N,) bool.
    """
    pixels = np.asarray(pixels)
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise InputError(f"labels_from_mask: mask must be (H, W), got shape {mask.shape}")
    if pixels.ndim != 2 or pixels.shape[1] != 2:
        raise InputError(f"labels_from_mask: pixels must be (N, 2), got shape {pixels.shape}")
    h, w = mask.shape
    u, v = pixels[:, 0], pixels[:, 1]
    if len(pixels) and (u.min() < 0 or v.min() < 0 or u.max() >= w or v.max() >= h):
        raise InputError(f"labels_from_mask: pixels fall outside the {w}x{h} mask")
    return mask[v, u].astype(bool)


@dataclass(frozen=True)
class Normalisation:
    """The paper's per-cloud normalisation: ``x_n = (x - center) / scale``.

    center: (3,) float32 metres, the centre of the cloud's axis-aligned bounding box.
    scale: metres, the largest absolute coordinate after centring (so ``x_n`` is in [-1, 1]).
    ``apply``/``invert`` take (..., 3) numpy arrays or torch tensors; ``apply_length`` /
    ``invert_length`` take lengths (radii) of any shape.
    """

    center: np.ndarray
    scale: float

    def apply(self, x):
        """(..., 3) metres -> (..., 3) normalised."""
        return (x - _like(self.center, x)) / self.scale

    def invert(self, x):
        """(..., 3) normalised -> (..., 3) metres."""
        return x * self.scale + _like(self.center, x)

    def apply_length(self, r):
        """Lengths (any shape) metres -> normalised units."""
        return r / self.scale

    def invert_length(self, r):
        """Lengths (any shape) normalised units -> metres (e.g. predicted radii)."""
        return r * self.scale


def _like(center: np.ndarray, x):
    """``center`` as the same array type (numpy or torch, dtype, device) as ``x``."""
    if isinstance(x, np.ndarray):
        return center.astype(x.dtype, copy=False) if x.dtype.kind == "f" else center
    import torch

    if isinstance(x, torch.Tensor):
        return torch.as_tensor(center, dtype=x.dtype, device=x.device)
    return center


def normalise(
    points: np.ndarray, valid: np.ndarray | None = None
) -> tuple[np.ndarray, Normalisation]:
    """Re-centre on the bounding-box centre and scale by the max absolute coordinate.

    points: (N, 3) metres.  valid: (N,) bool or None (all valid); only valid points define
    the bounding box, and invalid (padding) rows come out as exactly 0.
    Returns ``points_n`` (N, 3) float32 with every valid point in [-1, 1] and the
    :class:`Normalisation` that maps back. A cloud of one repeated point gets scale 1.
    """
    points = np.asarray(points, dtype=np.float32)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"normalise: points must be (N, 3), got shape {points.shape}")
    valid = np.ones(len(points), bool) if valid is None else np.asarray(valid, bool)
    if valid.shape != (len(points),):
        raise InputError(f"normalise: valid must be ({len(points)},), got {valid.shape}")
    if not valid.any():
        raise InputError("normalise: no valid points to normalise")
    inside = points[valid].astype(np.float64)
    center = (inside.min(axis=0) + inside.max(axis=0)) / 2
    scale = float(np.abs(inside - center).max())
    if scale == 0.0:
        scale = 1.0  # a single repeated point: any scale keeps it at the origin
    norm = Normalisation(center=center.astype(np.float32), scale=scale)
    points_n = ((points.astype(np.float64) - center) / scale).astype(np.float32)
    # float32 rounding can push the extreme coordinate a hair past 1.
    np.clip(points_n, -1.0, 1.0, out=points_n)
    points_n[~valid] = 0.0
    return points_n, norm


__all__ = [
    "backproject",
    "project",
    "sample_indices",
    "labels_from_mask",
    "Normalisation",
    "normalise",
]
