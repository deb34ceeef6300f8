"""The sensor model: Kinect-like axial noise, 1 mm quantisation, dropouts at depth
discontinuities and grazing incidence; exact depth at the storage resolution without noise."""

from __future__ import annotations

import numpy as np

from rcvbench.data.synth.camera import DEPTH_SCALE
from rcvbench.data.synth.render import Render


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
