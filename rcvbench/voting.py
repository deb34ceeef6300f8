"""Radial voting: per-voter predicted radii -> one accumulator per keypoint -> keypoints.

DESIGN.md, "Radial voting, precisely". For keypoint i each voter p_m (camera frame,
metres) with predicted radius r_mi votes for every voxel centre c of the accumulator
whose distance d = |c - p_m| lies in a thin shell around r_mi:

- ``shell="default"``:   | d - r | <= h * rho,  h = sqrt(3)/4 (closed shell);
- ``shell="reference"``: RCVPose's rule, in voxel units: R = round(r / rho) (half to
  even, like ``np.around``) and a vote where 0 < R - d < sqrt(3)/4 (open shell).

The accumulator (shared by all K keypoints, so one ``origin``) spans the valid voters'
bounding box grown by max(r) + ``margin_voxels`` * rho on every side, edge ``rho``; voxel
[i, j, k] has its centre at ``origin + rho * (i, j, k)``. The peak is the argmax (ties ->
lowest flat index of the C-ordered (X, Y, Z) grid), refined to sub-voxel precision by the
vote-weighted centroid of its (2 * refine_radius + 1)^3 neighbourhood.

Every shell test is the same float64 expression, in voxel units:
``d2 = ((i - qx)^2 + (j - qy)^2) + (k - qz)^2`` against per-voter bounds
``lo2 <=(<) d2 <=(<) hi2`` (squared shell radii), where q = (p - origin) / rho is the
voter's exact continuous position (not snapped to a voxel).

Three implementations, one answer:

- :func:`vote_bruteforce`, the oracle: the test at every voxel of the grid.
- :func:`vote` without accumulators (the fast path): an exact branch-and-bound peak
  search over an octree of boxes. A box's upper bound on any voxel count inside it is the
  number of voters whose shell meets the box's distance range [dmin, dmax]; boxes whose
  bound is below a count some voxel really has (first from the voxels around the
  least-squares intersection of all spheres, then from greedy dives if many boxes
  survive) are dropped, the rest split in 8, down to single voxels, where the bound *is*
  the exact count. The answer (peak, count, refined keypoint) is identical to the argmax
  of the full accumulator; its cost grows as the peak weakens (noisy radii).
- :func:`vote` with ``return_accumulators=True``: the full accumulator, visiting only each
  voter's shell: for every (x, y) column the sphere crosses, the shell's z-interval(s)
  are solved analytically and written as +1/-1 into a difference array; a cumulative sum
  along z gives the counts (cost ~ (2r/rho)^2 columns per voter, not the shell volume).
  The interval ends come from square roots, so they match the oracle's direct test
  except for a voxel centre within float64 rounding (~1e-12 voxel^2) of a shell edge.

All three use torch ops only and run unchanged on CPU and CUDA tensors (outputs live on
the voters' device; tests/test_voting.py checks CUDA against CPU where a GPU exists).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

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


# --- the oracle ------------------------------------------------------------------------------


def _accumulate_bruteforce(grid: _Grid, k: int) -> torch.Tensor:
    """Every voxel against every voter: (X, Y, Z) int32.

    d2 = ((i - qx)^2 + (j - qy)^2) + (k - qz)^2 with the per-axis squares computed once
    (the same float64 values as computing them per voxel), in blocks of voters x x-slabs.
    """
    nx, ny, nz = grid.shape
    dev = grid.q.device
    sq = []
    for a, n in enumerate(grid.shape):
        d = torch.arange(n, device=dev, dtype=torch.float64)[None, :] - grid.q[:, a, None]
        sq.append(d * d)  # (M, n_a)
    x2, y2, z2 = sq
    lo2, hi2 = grid.lo2[:, k], grid.hi2[:, k]
    acc = torch.zeros(grid.shape, dtype=torch.int64, device=dev)
    m = grid.q.shape[0]
    voters_per_block = max(1, min(m, (4 * _CHUNK) // (ny * nz)))
    slab = max(1, (4 * _CHUNK) // (voters_per_block * ny * nz))
    for m0 in range(0, m, voters_per_block):
        g = slice(m0, m0 + voters_per_block)
        shell = (lo2[g, None, None, None], hi2[g, None, None, None])
        for i0 in range(0, nx, slab):
            d2 = x2[g, i0 : i0 + slab, None, None] + y2[g, None, :, None]
            d2 = d2 + z2[g, None, None, :]
            acc[i0 : i0 + slab] += _in_shell(d2, *shell, grid.open).sum(0)
    return acc.to(torch.int32)


def vote_bruteforce(
    voters,
    radii,
    rho: float,
    shell: str = "default",
    valid=None,
    margin_voxels: int = 2,
    voxel_budget: int = 64_000_000,
    return_accumulators: bool = False,
    refine_radius: int = 1,
) -> VoteResult:
    """The oracle: :func:`vote` computed by testing every voxel against every voter.

    voters: (M, 3) metres; radii: (M, K) metres; valid: (M,) bool or None. Same result
    as :func:`vote` (see there); cost O(X * Y * Z * M). For tests and benchmarks.
    """
    grid = _prepare(voters, radii, rho, shell, valid, margin_voxels, voxel_budget)
    accs = [_accumulate_bruteforce(grid, k) for k in range(grid.lo2.shape[1])]
    return _from_accumulators(grid, accs, refine_radius, return_accumulators)


# --- full accumulator over each voter's shell ---------------------------------------------------


def _ragged_arange(starts: torch.Tensor, lengths: torch.Tensor):
    """For segments (start_s, length_s): (owner segment, value) of every element."""
    owner = torch.repeat_interleave(torch.arange(lengths.shape[0], device=lengths.device), lengths)
    first = torch.cumsum(lengths, 0) - lengths
    pos = torch.arange(owner.shape[0], device=lengths.device) - first[owner]
    return owner, starts[owner] + pos


def _shell_columns_diff(grid: _Grid, k: int, voters: torch.Tensor, diff: torch.Tensor) -> None:
    """Add the +1/-1 z-interval ends of the given voters' shells into diff (X*Y*(Z+1),)."""
    nx, ny, nz = grid.shape
    q, lo2, hi2 = grid.q[voters], grid.lo2[voters, k], grid.hi2[voters, k]
    reach = hi2.sqrt()
    # x rows each sphere spans (one voxel of slack each side; empty rows fall out below)
    i0 = (torch.ceil(q[:, 0] - reach).long() - 1).clamp(0, nx - 1)
    i1 = (torch.floor(q[:, 0] + reach).long() + 1).clamp(0, nx - 1)
    row_voter, row_i = _ragged_arange(i0, (i1 - i0 + 1).clamp(min=0))
    dx = row_i.double() - q[row_voter, 0]
    sx = dx * dx
    w2 = hi2[row_voter] - sx
    w = w2.clamp(min=0).sqrt()
    qy = q[row_voter, 1]
    j0 = (torch.ceil(qy - w).long() - 1).clamp(0, ny - 1)
    j1 = (torch.floor(qy + w).long() + 1).clamp(0, ny - 1)
    n_cols = torch.where(w2 >= 0, j1 - j0 + 1, 0).clamp(min=0)
    col_row, col_j = _ragged_arange(j0, n_cols)
    # one gather of everything a column needs from its row: sx, qy, qz, lo2, hi2, x*ny
    per_row = torch.stack(
        [sx, qy, q[row_voter, 2], lo2[row_voter], hi2[row_voter], (row_i * ny).double()], 1
    )
    sx_c, qy_c, qz, lo2_c, hi2_c, row_base = per_row[col_row].unbind(1)
    dy = col_j.double() - qy_c
    s = sx_c + dy * dy
    a2, b2 = lo2_c - s, hi2_c - s  # the shell in this column: a2 <=(<) dz^2 <=(<) b2
    b = b2.clamp(min=0).sqrt()
    hole = a2 >= 0 if grid.open else a2 > 0
    a = torch.where(hole, a2.clamp(min=0).sqrt(), -1.0)  # -1: no inner hole in this column
    if grid.open:
        lower = (torch.floor(qz - b) + 1, torch.ceil(qz - a) - 1)
        upper = (torch.floor(qz + a) + 1, torch.ceil(qz + b) - 1)
        column_ok = b2 > 0
    else:
        lower = (torch.ceil(qz - b), torch.floor(qz - a))
        upper = (torch.ceil(qz + a), torch.floor(qz + b))
        column_ok = b2 >= 0
    kc = torch.ceil(qz)  # lower half: k < qz, upper half: k >= qz (no voxel counted twice)
    lower = (lower[0], torch.minimum(lower[1], kc - 1))
    upper = (torch.maximum(upper[0], kc), upper[1])
    base = (row_base.long() + col_j) * (nz + 1)
    dump = diff.shape[0] - 1  # empty intervals write into a spare last slot
    index, value = [], []
    for k_lo, k_hi in (lower, upper):
        k_lo = k_lo.long().clamp_(min=0)
        k_hi = k_hi.long().clamp_(max=nz - 1)
        ok = column_ok & (k_lo <= k_hi)
        index += [torch.where(ok, base + k_lo, dump), torch.where(ok, base + k_hi + 1, dump)]
        value += [1, -1]
    ones = torch.ones(base.shape[0], dtype=diff.dtype, device=diff.device)
    for idx, v in zip(index, value):
        diff.index_add_(0, idx, ones, alpha=v)


def _accumulate_shells(grid: _Grid, k: int, max_columns: int = 1 << 20) -> torch.Tensor:
    """The accumulator of keypoint k from each voter's shell columns: (X, Y, Z) int32."""
    nx, ny, nz = grid.shape
    dev = grid.q.device
    diff = torch.zeros(nx * ny * (nz + 1) + 1, dtype=torch.int64, device=dev)  # + dump slot
    reach = grid.hi2[:, k].sqrt()
    est = ((2 * reach + 3) ** 2).tolist()  # columns per voter (upper estimate): chunking
    m = grid.q.shape[0]
    start = 0
    while start < m:
        stop = start + 1
        budget = est[start]
        while stop < m and budget + est[stop] <= max_columns:
            budget += est[stop]
            stop += 1
        _shell_columns_diff(grid, k, torch.arange(start, stop, device=dev), diff)
        start = stop
    acc = diff[:-1].view(nx, ny, nz + 1).cumsum(2)[..., :nz]
    return acc.to(torch.int32).contiguous()


# --- exact branch-and-bound peak search ---------------------------------------------------------


def _slab_tables(grid: _Grid, boxes: torch.Tensor, size: int):
    """Squared distance terms per axis for the distinct box coordinates (all axes at once).

    Box coordinate c on axis a covers voxels [c * size, min(c * size + size - 1, n_a - 1)].
    Returns near (U, M) and far (U, M), the squared distance along that axis from each
    voter to the nearest / farthest voxel centre of the slab, and rows (3, N), each box's
    table row per axis. Both are squares of actual fl(i - q) differences (or 0), so bounds
    built from them hold in floating point, and for size 1 they equal the oracle's terms
    bit for bit.
    """
    dev = boxes.device
    n = torch.tensor(grid.shape, device=dev)
    stride = int(n.max()) // size + 2  # keys (axis, coordinate) -> axis * stride + c
    keys = (boxes + torch.arange(3, device=dev) * stride).T.reshape(-1)
    uniq, rows = torch.unique(keys, return_inverse=True)
    axis = torch.div(uniq, stride, rounding_mode="floor")
    # size 1: float64, the oracle's arithmetic; coarser: float32 (see _upper_bounds)
    dtype = torch.float64 if size == 1 else torch.float32
    lo = ((uniq - axis * stride) * size).to(dtype)[:, None]
    hi = torch.minimum(lo + (size - 1), (n[axis] - 1).to(dtype)[:, None])
    q = (grid.qt if size == 1 else grid.qt32).index_select(0, axis)  # (U, M)
    d_lo, d_hi = lo - q, q - hi
    near = torch.maximum(d_lo, d_hi).clamp_(min=0)
    far = torch.minimum(d_lo, d_hi)  # -(largest distance along the axis)
    return near.mul_(near), far.mul_(far), rows.view(3, -1)


def _upper_bounds(grid: _Grid, k: int, boxes: torch.Tensor, size: int, pad=None):
    """Upper bound on the vote count of any voxel in each box: (N, 3) -> (N,) int64.

    A voter counts when its shell [lo2, hi2] meets the box's squared distance range
    [near, far]. For size 1 this is the exact count, in float64 with the oracle's
    arithmetic. For size > 1 everything runs in float32 against ``pad``: the shell widened
    by 0.01 voxel each side, far more than float32 rounding of positions (~1e-5 voxel)
    and squares (~1e-7 relative) can move a distance, so the bound stays valid.
    """
    near_t, far_t, rows = _slab_tables(grid, boxes, size)
    lo2, hi2 = (grid.lo2[None, :, k], grid.hi2[None, :, k]) if size == 1 else pad
    step = max(1, _CHUNK // grid.q.shape[0])
    out = []
    for s in range(0, boxes.shape[0], step):
        x, y, z = rows[:, s : s + step]
        near = near_t.index_select(0, x)  # in place: (x + y) + z, the oracle's order
        near += near_t.index_select(0, y)
        near += near_t.index_select(0, z)
        if size == 1:  # near == far == d2
            hit = _in_shell(near, lo2, hi2, grid.open)
        else:
            far = far_t.index_select(0, x)
            far += far_t.index_select(0, y)
            far += far_t.index_select(0, z)
            hit = (near <= hi2) & (far >= lo2)
        out.append(torch.count_nonzero(hit, dim=1))
    return torch.cat(out)


def _padded_shell(grid: _Grid, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(1, M) float32 squared shell bounds widened by 0.01 voxel, for float32 bounds."""
    lo = (grid.lo2[:, k].sqrt() - 0.01).clamp(min=0)
    hi = grid.hi2[:, k].sqrt() + 0.01
    return (lo * lo).float()[None, :], (hi * hi).float()[None, :]


_OCTANTS = torch.tensor([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
_PAIR = torch.tensor([[0, 0, 0], [1, 1, 1]])


def _octant_sum(t: torch.Tensor, x, y, z) -> torch.Tensor:
    """(x + y) + z over the 2 x 2 x 2 child slabs: rows x, y, z (2P,) of t (U, M) -> (P, 8, M)."""
    p, m = x.shape[0] // 2, t.shape[1]
    xy = t.index_select(0, x).view(p, 2, 1, 1, m) + t.index_select(0, y).view(p, 1, 2, 1, m)
    return (xy + t.index_select(0, z).view(p, 1, 1, 2, m)).view(p, 8, m)


def _child_bounds(grid: _Grid, k: int, parents: torch.Tensor, size: int, pad):
    """Upper bounds of the 8 half-size children of each box (exact counts when the children
    are voxels). parents: (P, 3) box indices at ``size`` -> (children (P, 8, 3),
    bounds (P, 8), with -1 for children outside the grid).

    Children share slab coordinates (2 per axis per parent), so their squared distances
    are broadcast sums of per-axis rows instead of one gather per child and axis."""
    dev = parents.device
    child = size // 2
    last = torch.tensor([(n - 1) // child for n in grid.shape], device=dev)
    coords = parents[:, None, :] * 2 + _PAIR.to(dev)  # (P, 2, 3): child offsets 0 and 1
    inside = None
    if bool((coords > last).any()):  # at the grid's far faces: mask, use a stand-in
        ok = coords <= last
        inside = ok[:, :, None, None, 0] & ok[:, None, :, None, 1] & ok[:, None, None, :, 2]
        inside = inside.reshape(-1, 8)
        coords = torch.minimum(coords, last)
    near_t, far_t, rows = _slab_tables(grid, coords.reshape(-1, 3), child)
    lo2, hi2 = (grid.lo2[None, None, :, k], grid.hi2[None, None, :, k]) if child == 1 else pad
    step = 2 * max(1, _CHUNK // (8 * grid.q.shape[0]))  # rows come in (parent, 2) pairs
    out = []
    for s in range(0, rows.shape[1], step):
        x, y, z = rows[:, s : s + step]
        near = _octant_sum(near_t, x, y, z)
        if child == 1:  # near == far == d2, in the oracle's order (x + y) + z
            hit = _in_shell(near, lo2, hi2, grid.open)
        else:
            hit = (near <= hi2) & (_octant_sum(far_t, x, y, z) >= lo2)
        out.append(torch.count_nonzero(hit, dim=2))
    ub = torch.cat(out)
    if inside is not None:
        ub = torch.where(inside, ub, -1)
    return parents[:, None, :] * 2 + _OCTANTS.to(dev), ub


def _dive(grid: _Grid, k: int, boxes: torch.Tensor, size: int, pad) -> int:
    """Greedy descent from each box into its best child down to one voxel: the largest
    exact count found (a lower bound on the peak count, in practice the peak itself)."""
    rows = torch.arange(boxes.shape[0], device=boxes.device)
    while size > 1:
        kids, ub = _child_bounds(grid, k, boxes, size, pad)
        boxes = kids[rows, ub.argmax(1)]
        size //= 2
    return int(_upper_bounds(grid, k, boxes, 1).max())


def _probe(grid: _Grid, k: int, radius: int = 1) -> int:
    """The largest exact count near the least-squares intersection of all spheres.

    Subtracting the mean of |x - q_m|^2 = r_m^2 over m leaves a linear system in x; its
    (pseudo-inverse) solution lands next to the peak when the radii are decent, and a
    (2 radius + 1)^3 block of exact counts there is a strong first lower bound."""
    q = grid.q
    r2 = ((grid.lo2[:, k].sqrt() + grid.hi2[:, k].sqrt()) / 2) ** 2
    q2 = (q * q).sum(1)
    a = q - q.mean(0)
    b = 0.5 * ((q2 - q2.mean()) - (r2 - r2.mean()))
    x = torch.linalg.pinv(a.T @ a) @ (a.T @ b)
    shape = torch.tensor(grid.shape, device=q.device)
    centre = torch.nan_to_num(x).round().long()
    idx, _ = _neighbourhood(centre, radius, grid.shape)
    idx = torch.minimum(idx.clamp(min=0), shape - 1)
    return int(_upper_bounds(grid, k, idx, 1).max())


_DIVES = 4  # greedy dives run when a level keeps more than _DIVE_ABOVE boxes
_DIVE_ABOVE = 256


def _search_peak(grid: _Grid, k: int):
    """Exact argmax (lowest flat index on ties) of keypoint k's accumulator, and its count.

    Breadth-first over an octree of boxes. ``best`` is always a count some voxel really
    has (first from :func:`_probe`; if more than ``_DIVE_ABOVE`` boxes survive a level,
    once more from greedy dives); every box whose upper bound is below it is dropped, the
    rest are split, down to single voxels, whose bound is the exact count."""
    dev = grid.q.device
    size = 1
    while size * 4 < max(grid.shape):
        size *= 2
    nb = [(n + size - 1) // size for n in grid.shape]
    axes = [torch.arange(n, device=dev) for n in nb]
    boxes = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    pad = _padded_shell(grid, k)
    best = _probe(grid, k)
    ub = _upper_bounds(grid, k, boxes, size, pad)
    dived = False
    while size > 1:
        keep = ub >= best
        if not dived and int(keep.sum()) > _DIVE_ABOVE:
            top = torch.topk(ub, min(_DIVES, ub.shape[0])).indices
            best = max(best, _dive(grid, k, boxes[top], size, pad))
            dived, keep = True, ub >= best
        kids, ub = _child_bounds(grid, k, boxes[keep], size, pad)
        kids, ub = kids.reshape(-1, 3), ub.reshape(-1)
        inside = ub >= 0
        boxes, ub = kids[inside], ub[inside]
        size //= 2
    count = int(ub.max())
    winners = boxes[ub == count]
    flat = (winners[:, 0] * grid.shape[1] + winners[:, 1]) * grid.shape[2] + winners[:, 2]
    return winners[int(torch.argmin(flat))], count


# --- the public entry point ----------------------------------------------------------------------


def vote(
    voters,
    radii,
    rho: float,
    shell: str = "default",
    valid=None,
    margin_voxels: int = 2,
    voxel_budget: int = 64_000_000,
    return_accumulators: bool = False,
    refine_radius: int = 1,
) -> VoteResult:
    """Radial voting for K keypoints in one call.

    voters: (M, 3) foreground points p_m, metres (torch or numpy; CPU or CUDA).
    radii: (M, K) predicted radii r_mi, metres, finite and >= 0.
    rho: voxel edge, metres (paper: 0.005).
    shell: "default" (| d - r | <= sqrt(3)/4 rho) or "reference" (RCVPose's rule).
    valid: (M,) bool, voters that vote (None: all).
    margin_voxels: extra voxels around the grown bounding box.
    voxel_budget: refuse (InputError) accumulators with more voxels than this.
    return_accumulators: also return the K full accumulators (int32 (X, Y, Z)).
    refine_radius: neighbourhood half-size of the centroid refinement (1 -> 3x3x3).

    Returns a :class:`VoteResult`; tensors on the voters' device. Raises InputError on an
    empty voter set, NaN/negative radii, mismatched shapes or a grid over budget.
    """
    grid = _prepare(voters, radii, rho, shell, valid, margin_voxels, voxel_budget)
    n_keypoints = grid.lo2.shape[1]
    if return_accumulators:
        accs = [_accumulate_shells(grid, k) for k in range(n_keypoints)]
        return _from_accumulators(grid, accs, refine_radius, True)
    peaks, counts, keypoints = [], [], []
    for k in range(n_keypoints):
        peak, count = _search_peak(grid, k)
        idx, inside = _neighbourhood(peak, refine_radius, grid.shape)
        w = torch.zeros(idx.shape[0], dtype=torch.int64, device=idx.device)
        w[inside] = _counts_at(grid, k, idx[inside])
        peaks.append(peak)
        counts.append(torch.tensor(count, device=idx.device))
        keypoints.append(_refine(grid, peak, count, idx, w))
    return _result(grid, peaks, counts, keypoints)


def accumulator_windows(
    voters,
    radii,
    rho: float,
    centres,
    half_voxels: int = 24,
    shell: str = "default",
    valid=None,
    margin_voxels: int = 2,
    voxel_budget: int = 64_000_000,
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Each keypoint's accumulator in a window of the full grid around a centre.

    centres: (K, 3) metres, e.g. the voted keypoints. The window is the (2h + 1)^3 voxels
    of :func:`vote`'s grid around the voxel nearest each centre (h = half_voxels, clipped
    at the grid's edges), with the same counts as the full accumulator there. Filling a
    window costs about voters x window^2 columns instead of voters x shell^2, which is what
    a recording of the peak's neighbourhood needs.
    Returns K pairs (counts (X, Y, Z) int32, origin (3,) metres = centre of voxel [0, 0, 0]).
    """
    grid = _prepare(voters, radii, rho, shell, valid, margin_voxels, voxel_budget)
    centres = _as_tensor(centres, "centres", grid.q.device).to(torch.float64).reshape(-1, 3)
    if centres.shape[0] != grid.lo2.shape[1] or not bool(torch.isfinite(centres).all()):
        raise InputError(
            f"centres: expected ({grid.lo2.shape[1]}, 3) finite, got {tuple(centres.shape)}"
        )
    shape = torch.tensor(grid.shape, device=grid.q.device)
    out = []
    for k, centre in enumerate(centres):
        nearest = torch.round((centre - grid.origin.double()) / grid.rho).long()
        start = (nearest - half_voxels).clamp(min=0).minimum(shape - 1)
        size = torch.minimum(nearest + half_voxels + 1, shape) - start
        size = size.clamp(min=1)
        offset = start.to(grid.q.dtype)
        window = replace(
            grid,
            q=grid.q - offset,
            qt=grid.qt - offset[:, None],
            qt32=grid.qt32 - offset[:, None].to(grid.qt32.dtype),
            origin=grid.origin + start.to(grid.origin.dtype) * grid.rho,
            shape=tuple(int(n) for n in size),
        )
        out.append((_accumulate_shells(window, k), window.origin))
    return out


__all__ = ["VoteResult", "vote", "vote_bruteforce", "accumulator_windows", "H", "SHELLS"]
