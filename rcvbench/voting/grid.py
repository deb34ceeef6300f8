"""The accumulator grid: :class:`VoteResult`, the input checks and the grid's geometry
with every voter's shell (:func:`_prepare`), the vote test, exact counts at given voxels,
and the peak's refinement and the result read off full accumulators."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from rcvbench.errors import InputError

H = math.sqrt(3.0) / 4.0  # shell half-thickness in voxels (both rules)
SHELLS = ("default", "reference")
_CHUNK = 1 << 21  # elements per (voters x voxels) block: bounds peak memory


@dataclass
class VoteResult:
    """What :func:`vote` returns.

    keypoints: (K, 3) refined keypoints, metres, dtype of ``voters`` (float32 if integer);
        NaN where a keypoint received no vote at all (then ``counts`` is 0).
    counts: (K,) int64 vote count of each peak voxel.
    peaks: (K, 3) int64 voxel index [i, j, k] of each peak.
    origin: (3,) float64 centre of voxel [0, 0, 0], metres.
    rho: voxel edge, metres.
    shape: (X, Y, Z) accumulator size in voxels.
    accumulators: list of K int32 tensors (X, Y, Z), only when asked for.
    """

    keypoints: torch.Tensor
    counts: torch.Tensor
    peaks: torch.Tensor
    origin: torch.Tensor
    rho: float
    shape: tuple[int, int, int]
    accumulators: list[torch.Tensor] | None = None


@dataclass
class _Grid:
    """The accumulator geometry and every voter's shell, in voxel units (float64)."""

    q: torch.Tensor  # (M, 3) voter positions, voxel units relative to origin
    qt: torch.Tensor  # (3, M) the same, transposed (rows per axis)
    qt32: torch.Tensor  # (3, M) float32 copy, for the coarse (padded) bounds
    lo2: torch.Tensor  # (M, K) squared inner shell radius
    hi2: torch.Tensor  # (M, K) squared outer shell radius
    open: bool  # True: lo2 < d2 < hi2 (reference); False: lo2 <= d2 <= hi2
    origin: torch.Tensor  # (3,) metres
    rho: float
    shape: tuple[int, int, int]
    out_dtype: torch.dtype


# --- input checks and grid ----------------------------------------------------------------


def _as_tensor(x, name: str, device=None) -> torch.Tensor:
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(np.ascontiguousarray(x))
    if not isinstance(x, torch.Tensor):
        raise InputError(f"{name}: expected a torch.Tensor or numpy array, got {type(x).__name__}")
    return x if device is None else x.to(device)


def _prepare(voters, radii, rho, shell, valid, margin_voxels, voxel_budget) -> _Grid:
    voters = _as_tensor(voters, "voters")
    radii = _as_tensor(radii, "radii", voters.device)
    if shell not in SHELLS:
        raise InputError(f"shell: {shell!r} is not one of {', '.join(SHELLS)}")
    if not (isinstance(rho, (int, float)) and math.isfinite(rho) and rho > 0):
        raise InputError(f"rho: {rho!r} must be a finite number > 0 (voxel edge, metres)")
    if not (isinstance(margin_voxels, int) and margin_voxels >= 0):
        raise InputError(f"margin_voxels: {margin_voxels!r} must be an int >= 0")
    if voters.ndim != 2 or voters.shape[1] != 3:
        raise InputError(f"voters: expected shape (M, 3), got {tuple(voters.shape)}")
    if radii.ndim != 2 or radii.shape[0] != voters.shape[0]:
        raise InputError(
            f"radii: expected shape (M, K) with M = {voters.shape[0]} (one row per voter), "
            f"got {tuple(radii.shape)}"
        )
    if radii.shape[1] == 0:
        raise InputError("radii: K = 0 keypoints (expected shape (M, K) with K >= 1)")
    q = voters.double()
    r = radii.double()
    if valid is not None:
        valid = _as_tensor(valid, "valid", voters.device)
        if valid.dtype != torch.bool or valid.shape != (voters.shape[0],):
            raise InputError(
                f"valid: expected a bool tensor of shape ({voters.shape[0]},), "
                f"got {valid.dtype} {tuple(valid.shape)}"
            )
        q, r = q[valid], r[valid]
    if q.shape[0] == 0:
        raise InputError("voters: empty voter set (no valid voters to vote with)")
    if not bool(torch.isfinite(q).all()):
        raise InputError("voters: contains NaN or infinite coordinates")
    if not bool(torch.isfinite(r).all()):
        raise InputError("radii: contains NaN or infinite values")
    if bool((r < 0).any()):
        raise InputError(f"radii: negative radius {float(r.min()):.6g} (radii are distances >= 0)")

    lo, hi = q.min(0).values, q.max(0).values
    grow = float(r.max()) + margin_voxels * rho
    origin = lo - grow
    shape = tuple(int(n) for n in (torch.floor((hi + grow - origin) / rho) + 1).tolist())
    n_voxels = shape[0] * shape[1] * shape[2]
    if n_voxels > voxel_budget:
        raise InputError(
            f"voxel_budget: the accumulator would have {shape[0]}x{shape[1]}x{shape[2]} = "
            f"{n_voxels} voxels > voxel_budget = {voxel_budget} (radii too large for rho = "
            f"{rho}? max radius {float(r.max()):.4g} m)"
        )

    rv = r / rho
    if shell == "default":
        inner, outer = rv - H, rv + H
    else:
        outer = torch.round(rv)  # RCVPose: int(np.around(r)), half to even
        inner = outer - H
    out_dtype = voters.dtype if voters.dtype.is_floating_point else torch.float32
    qv = (q - origin) / rho
    return _Grid(
        q=qv,
        qt=qv.T.contiguous(),
        qt32=qv.T.float().contiguous(),
        lo2=inner.clamp(min=0) ** 2,
        hi2=outer**2,
        open=shell == "reference",
        origin=origin,
        rho=float(rho),
        shape=shape,
        out_dtype=out_dtype,
    )


def _in_shell(d2: torch.Tensor, lo2: torch.Tensor, hi2: torch.Tensor, open_: bool):
    """The vote test on squared distances (broadcasting)."""
    if open_:
        return (d2 > lo2) & (d2 < hi2)
    return (d2 >= lo2) & (d2 <= hi2)


def _counts_at(grid: _Grid, k: int, idx: torch.Tensor) -> torch.Tensor:
    """Exact vote counts of keypoint k at voxels idx: (V, 3) int64 -> (V,) int64."""
    lo2, hi2 = grid.lo2[:, k, None], grid.hi2[:, k, None]
    step = max(1, _CHUNK // grid.q.shape[0])
    out = []
    for s in range(0, idx.shape[0], step):
        f = idx[s : s + step].double()
        dx = f[None, :, 0] - grid.q[:, 0, None]
        dy = f[None, :, 1] - grid.q[:, 1, None]
        dz = f[None, :, 2] - grid.q[:, 2, None]
        d2 = (dx * dx + dy * dy) + dz * dz
        out.append(_in_shell(d2, lo2, hi2, grid.open).sum(0))
    if not out:
        return torch.zeros(0, dtype=torch.int64, device=idx.device)
    return torch.cat(out)


# --- peak refinement and the result ---------------------------------------------------------


def _neighbourhood(peak: torch.Tensor, radius: int, shape) -> tuple[torch.Tensor, torch.Tensor]:
    """(V, 3) voxel indices of the (2 radius + 1)^3 cube around peak, and an in-grid mask."""
    r = torch.arange(-radius, radius + 1, device=peak.device)
    off = torch.stack(torch.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    idx = peak[None, :] + off
    size = torch.tensor(shape, device=peak.device)
    inside = ((idx >= 0) & (idx < size)).all(1)
    return idx, inside


def _refine(grid: _Grid, peak: torch.Tensor, count: int, idx, weights) -> torch.Tensor:
    """Vote-weighted centroid of the neighbourhood voxels, metres (3,) float64."""
    if count == 0:
        return torch.full((3,), float("nan"), dtype=torch.float64, device=peak.device)
    w = weights.double()
    centre = (w[:, None] * idx.double()).sum(0) / w.sum()
    return grid.origin + grid.rho * centre


def _result(grid: _Grid, peaks, counts, keypoints, accumulators=None) -> VoteResult:
    return VoteResult(
        keypoints=torch.stack(keypoints).to(grid.out_dtype),
        counts=torch.stack(counts).long(),
        peaks=torch.stack(peaks).long(),
        origin=grid.origin,
        rho=grid.rho,
        shape=grid.shape,
        accumulators=accumulators,
    )


def _from_accumulators(grid: _Grid, accs: list[torch.Tensor], refine_radius: int, keep: bool):
    """Peaks and refined keypoints read off full accumulators."""
    peaks, counts, keypoints = [], [], []
    size = torch.tensor(grid.shape, device=grid.q.device)
    for acc in accs:
        flat = int(torch.argmax(acc.reshape(-1)))  # first maximum = lowest flat index
        peak = torch.tensor(np.unravel_index(flat, grid.shape), device=grid.q.device)
        count = int(acc.reshape(-1)[flat])
        idx, inside = _neighbourhood(peak, refine_radius, grid.shape)
        safe = torch.minimum(idx.clamp(min=0), size - 1)
        w = torch.where(inside, acc[safe[:, 0], safe[:, 1], safe[:, 2]].long(), 0)
        peaks.append(peak)
        counts.append(torch.tensor(count, device=grid.q.device))
        keypoints.append(_refine(grid, peak, count, idx, w))
    return _result(grid, peaks, counts, keypoints, accs if keep else None)
