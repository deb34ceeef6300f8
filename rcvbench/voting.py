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
- :func:`vote` with ``return_accumulators=True``: the full accumulator, visiting only each
  voter's shell: for every (x, y) column the sphere crosses, the shell's z-interval(s)
  are solved analytically and written as +1/-1 into a difference array; a cumulative sum
  along z gives the counts (cost ~ (2r/rho)^2 columns per voter, not the shell volume).
  Where a square-root interval end lies within 1e-3 voxel of an integer, the end is moved
  onto the oracle's own test, so the counts are the oracle's exactly.
- :func:`vote` without accumulators (the fast path): an exact branch-and-bound peak
  search over an octree of boxes per keypoint (all K searched together, so each of its many
  small torch ops serves every keypoint), each box carrying its *pairs*: the voters whose shell
  meets it, all that can vote inside it. A box's bound on any count inside it is its
  number of pairs, and for boxes of edge <= 8 voxels with many pairs also a *slab bound* (one
  direction per box; each voter's possible distances across the box become an interval
  along it, binned; the fullest bin bounds the box, and voters whose bins are all below
  the best count so far leave the box). Boxes whose bound is below a count some voxel
  really has (first from the voxels around a trimmed least-squares intersection of the
  spheres, then from beam dives whenever many boxes are left) are dropped, the rest
  split in 8, down to single voxels, where the pair count is the exact count. The answer
  (peak, count, refined keypoint) is the argmax of the full accumulator. The search counts
  its work as it goes; when the next level would cost more than the shell accumulator
  would (its columns and voxels, in the same units), it stops and the accumulator is run
  over the boxes left (slab by slab along x, so memory stays bounded): a weak peak costs
  at most about twice the accumulator, a strong one far less.

All three use torch ops only and run unchanged on CPU and CUDA tensors (outputs live on
the voters' device; tests/test_voting.py checks CUDA against CPU where a GPU exists). On
CPU :func:`vote` and :func:`accumulator_windows` run on one intra-op thread (the caller's
setting is restored): they are thousands of small ops, each of which an OpenMP thread
team would have to wake up for.
"""

from __future__ import annotations

import contextlib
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


def _exact_ends(ends, raw, hole, s, qz, lo2, hi2, open_: bool) -> None:
    """Put the square-root interval ends of a column onto the oracle's own test, in place.

    ends: [outer start, hole start - 1, hole end + 1, outer end] (float voxel indices) from
    raw = (qz - b, qz - a, qz + a, qz + b). Rounding of the square roots and of the test can
    only disagree about a voxel whose raw end lies within ~1e-5 voxel of an integer; for those
    columns (any raw end within 1e-3 of one) each end moves by at most one voxel onto the
    first / last voxel that passes d2 = s + fl(k - qz)^2, the oracle's float64 expression."""
    close = [(x - torch.round(x)).abs() < 1e-3 for x in raw]
    idx = (close[0] | close[3] | (hole & (close[1] | close[2]))).nonzero().squeeze(1)
    if idx.numel() == 0:
        return
    s, qz, lo2, hi2, hole = s[idx], qz[idx], lo2[idx], hi2[idx], hole[idx]

    def d2(k):
        dz = k - qz
        return s + dz * dz

    def outer(k):  # inside the outer sphere: an interval of k around qz
        return d2(k) < hi2 if open_ else d2(k) <= hi2

    def in_hole(k):  # inside the inner sphere: an interval of k around qz (or none)
        return d2(k) <= lo2 if open_ else d2(k) < lo2

    def first(test, k0):
        return torch.where(test(k0 - 1), k0 - 1, torch.where(test(k0), k0, k0 + 1))

    def last(test, k0):
        return torch.where(test(k0 + 1), k0 + 1, torch.where(test(k0), k0, k0 - 1))

    e = [x[idx] for x in ends]
    ends[0][idx] = first(outer, e[0])
    ends[3][idx] = last(outer, e[3])
    ends[1][idx] = torch.where(hole, first(in_hole, e[1] + 1) - 1, e[1])
    ends[2][idx] = torch.where(hole, last(in_hole, e[2] - 1) + 1, e[2])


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
    raw = (qz - b, qz - a, qz + a, qz + b)
    if grid.open:
        ends = [torch.floor(raw[0]) + 1, torch.ceil(raw[1]) - 1]
        ends += [torch.floor(raw[2]) + 1, torch.ceil(raw[3]) - 1]
        column_ok = b2 > 0
    else:
        ends = [torch.ceil(raw[0]), torch.floor(raw[1]), torch.ceil(raw[2]), torch.floor(raw[3])]
        column_ok = b2 >= 0
    _exact_ends(ends, raw, hole, s, qz, lo2_c, hi2_c, grid.open)
    kc = torch.ceil(qz)  # lower half: k < qz, upper half: k >= qz (no voxel counted twice)
    lower = (ends[0], torch.minimum(ends[1], kc - 1))
    upper = (torch.maximum(ends[2], kc), ends[3])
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


def _window(grid: _Grid, start: torch.Tensor, shape, voters=None) -> _Grid:
    """The sub-grid of voxels start + [0, shape) (the same voxel centres, so the same counts
    there), optionally with only some voters (int64 indices).

    q - start is exact in float64 (start is an integer), so every d2 is bit-identical."""
    if voters is not None:
        grid = replace(
            grid,
            q=grid.q[voters],
            qt=grid.qt[:, voters],
            qt32=grid.qt32[:, voters],
            lo2=grid.lo2[voters],
            hi2=grid.hi2[voters],
        )
    offset = start.to(grid.q.dtype)
    return replace(
        grid,
        q=grid.q - offset,
        qt=grid.qt - offset[:, None],
        qt32=grid.qt32 - offset[:, None].to(grid.qt32.dtype),
        origin=grid.origin + start.to(grid.origin.dtype) * grid.rho,
        shape=tuple(int(n) for n in shape),
    )


_SLAB_VOXELS = 1 << 23  # voxels per slab of the fallback accumulator (64 MiB of int64)


def _shell_peak(grid: _Grid, k: int, lo: torch.Tensor, hi: torch.Tensor, voters):
    """Exact argmax (lowest flat index on ties) and count of keypoint k's accumulator over the
    voxels lo..hi (inclusive, (3,) int64), from the given voters, slab by slab along x so the
    memory stays bounded. Right wherever those voters are all that can vote at counts that
    matter (the search's fallback)."""
    lo, hi = lo.tolist(), hi.tolist()
    ny, nz = hi[1] - lo[1] + 1, hi[2] - lo[2] + 1
    step = max(1, _SLAB_VOXELS // (ny * (nz + 1)))
    count, peak = -1, None
    for x0 in range(lo[0], hi[0] + 1, step):
        shape = (min(step, hi[0] + 1 - x0), ny, nz)
        start = torch.tensor([x0, lo[1], lo[2]], device=grid.q.device)
        acc = _accumulate_shells(_window(grid, start, shape, voters), k).reshape(-1)
        flat = int(torch.argmax(acc))  # first maximum = lowest flat index
        if int(acc[flat]) > count:  # later slabs only win with more votes
            count = int(acc[flat])
            peak = start + torch.tensor(np.unravel_index(flat, shape), device=start.device)
    return peak, count


# --- exact branch-and-bound peak search over voter-box pairs ----------------------------------

_OCTANTS = torch.tensor([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
_BLOCK = 1 << 16  # pairs per block of the child tests: keeps their temporaries in cache
_BIN = 0.1  # bin width of the slab bound, voxels
_SLAB_MARGIN = 0.02  # voxels added to every slab interval: far above float32 rounding
_SLAB_ABOVE = 32768  # a level gets slab bounds once it has more pairs than this
_SLAB_UP_TO = 8  # ... and its boxes are this small (larger ones gain little: eps ~ size)
_DIVES = 4  # dives start from this many of the best boxes and keep _BEAM on the way down,
_BEAM = 4  # once a level has more than _DIVE_ABOVE boxes per level below it
_DIVE_ABOVE = 8
_FLOAT32_UP_TO = 1024  # grid extents (voxels) up to which float32 bounds keep their margin
# what the shell accumulator costs in the search's pair visits (CPU, measured: ~150 ns per
# visit, ~250 ns per estimated column, voxel passes included; the same ratio on CUDA is a guess)
_VISITS_PER_COLUMN = 1.5
_VISITS_PER_VOXEL = 0.1


@dataclass
class _Pairs:
    """The voter-box pairs of one search level, grouped by box (box ids non-decreasing).

    A pair exists for every voter whose padded shell meets the box's distance range, so a
    box's pairs are all the voters that can vote for a voxel inside it (an upper bound on
    any count there is their number)."""

    box: torch.Tensor  # (P,) int64 box index
    voter: torch.Tensor  # (P,) int64 voter index
    f: torch.Tensor  # (5, P) voter - box centre (x, y, z) and padded shell radii (lo, hi)
    start: torch.Tensor  # (B + 1,) int64: box b's pairs are start[b]:start[b + 1]


def _octant_sum(t: torch.Tensor) -> torch.Tensor:
    """(x + y) + z over the 2 x 2 x 2 child slabs: t (2, 3, P) -> (8, P), child 4i + 2j + k."""
    x, y, z = t[:, 0], t[:, 1], t[:, 2]
    return ((x[:, None, None] + y[None, :, None]) + z[None, None, :]).reshape(8, -1)


def _child_hits(grid: _Grid, boxes, kp, size: int, pairs: _Pairs):
    """Which of its box's 8 half-size children each pair's voter can vote in: (8, P) bool,
    and how many pairs hit each child: (8, B) int64. kp: (B,) each box's keypoint.

    Children of size > 1: the padded shell [lo, hi] against the child's distance range
    (nearest / farthest voxel centre, per axis from the voter's offset to the child's
    centre), in the work dtype. Children of size 1 are voxels: the oracle's test, in its
    float64 arithmetic (so their counts are the exact ones)."""
    half = size // 2
    n_pairs = pairs.box.shape[0]
    hits = torch.empty(8, n_pairs, dtype=torch.bool, device=boxes.device)
    counts = torch.zeros(8, boxes.shape[0], dtype=torch.int64, device=boxes.device)
    if half == 1:
        first = (boxes * 2).double()
        n_keypoints = grid.lo2.shape[1]
        lo2, hi2 = grid.lo2.reshape(-1), grid.hi2.reshape(-1)  # (voter, keypoint) flat
    for s in range(0, n_pairs, _BLOCK):
        e = min(s + _BLOCK, n_pairs)
        if half == 1:
            voter, box = pairs.voter[s:e], pairs.box[s:e]
            q = grid.qt.index_select(1, voter)
            i0 = first.index_select(0, box).T
            d = torch.empty(2, 3, e - s, dtype=q.dtype, device=q.device)
            torch.sub(i0, q, out=d[0])  # fl(i - q), as the oracle
            torch.sub(i0 + 1.0, q, out=d[1])
            d2 = _octant_sum(d.mul_(d))
            shell = voter * n_keypoints + kp.index_select(0, box)
            hit = _in_shell(d2, lo2.index_select(0, shell), hi2.index_select(0, shell), grid.open)
        else:
            u, lo, hi = pairs.f[0:3, s:e], pairs.f[3, s:e], pairs.f[4, s:e]
            w = torch.empty(2, 3, e - s, dtype=u.dtype, device=u.device)
            torch.add(u, half / 2, out=w[0])  # offsets to the child slabs' centres
            torch.sub(u, half / 2, out=w[1])
            w.abs_()
            extent = (half - 1) / 2
            near = (w - extent).clamp_(min=0)
            far = w.add_(extent)
            hit = _octant_sum(near.mul_(near)) <= hi * hi
            hit &= _octant_sum(far.mul_(far)) >= lo * lo
        hits[:, s:e] = hit
        _add_block_counts(counts, hit, pairs.start, s, e)
    return hits, counts


def _add_block_counts(counts, hit, start, s: int, e: int) -> None:
    """Add the hits (8, e - s) of pairs s:e to their boxes' counts (8, B), in place: a box's
    count is a difference of running hit counts at its pair range's ends, clipped to the
    block (one running count over the 8 rows back to back; rows never mix at range ends)."""
    n = e - s
    running = torch.zeros(8 * n + 1, dtype=torch.int32, device=hit.device)
    torch.cumsum(hit.reshape(-1).view(torch.uint8), 0, dtype=torch.int32, out=running[1:])
    b0 = int(torch.searchsorted(start, s, right=True)) - 1  # boxes whose pairs meet s:e
    b1 = int(torch.searchsorted(start, e, right=False))
    lo = (start[b0:b1] - s).clamp_(0, n)
    hi = (start[b0 + 1 : b1 + 1] - s).clamp_(0, n)
    row = torch.arange(8, device=hit.device)[:, None] * n
    counts[:, b0:b1] += running[row + hi] - running[row + lo]


def _split(grid: _Grid, boxes, kp, size: int, pairs: _Pairs):
    """The 8 children of every box: (children (8, B, 3), counts (8, B) int64, hits (8, P)).

    counts: each child's number of pairs that hit it (an upper bound on its counts; the
    exact vote count when children are voxels), -1 for children outside the grid. Child c
    of box b is box 2 b + (c >> 2, c >> 1 & 1, c & 1) at half the size."""
    hits, counts = _child_hits(grid, boxes, kp, size, pairs)
    children = boxes[None] * 2 + _OCTANTS.to(boxes.device)[:, None]
    n = torch.tensor(grid.shape, device=boxes.device)
    inside = (children * (size // 2) <= n - 1).all(2)
    return children, torch.where(inside, counts, -1), hits


def _narrow(pairs: _Pairs, hits, keep, counts, size: int) -> _Pairs:
    """The pairs of the kept children (keep (8, B)), grouped by child in the order
    children[keep] lists them (child-major: (c, b) after (c, b') for b' < b)."""
    n_pairs = hits.shape[1]
    lengths = counts[keep]
    start = torch.zeros(lengths.shape[0] + 1, dtype=torch.int64, device=lengths.device)
    torch.cumsum(lengths, 0, out=start[1:])
    child, parent = keep.nonzero().unbind(1)  # kept children, child-major
    parent_lengths = (pairs.start[1:] - pairs.start[:-1]).index_select(0, parent)
    if bool((lengths == parent_lengths).all()):  # every pair hits its kept children
        box, p = _ragged_arange(pairs.start.index_select(0, parent), parent_lengths)
        f = pairs.f.index_select(1, p)
        f[0:3] += _child_steps(size, f).index_select(1, child.index_select(0, box))
        return _Pairs(box, pairs.voter.index_select(0, p), f, start)
    flags = keep.T.reshape(-1).view(torch.int64)  # a box's 8 flags as one word
    sel = hits & flags.index_select(0, pairs.box).view(torch.bool).view(n_pairs, 8).T
    p = sel.view(-1).nonzero().squeeze(1)  # child-major, then pair order: grouped
    # child c's pairs are one contiguous run of p (its kept boxes' pair ranges), so neither
    # a per-pair child index nor a box lookup is needed: new box ids are the runs' ranks
    first_box = torch.zeros(9, dtype=torch.int64, device=keep.device)
    torch.cumsum(keep.sum(1), 0, out=first_box[1:])
    run = start.index_select(0, first_box).tolist()  # child c: pairs run[c]:run[c + 1]
    steps = _child_steps(size, pairs.f)
    for c in range(1, 8):
        p[run[c] : run[c + 1]] -= c * n_pairs
    f = pairs.f.index_select(1, p)
    for c in range(8):
        f[0:3, run[c] : run[c + 1]] += steps[:, c : c + 1]
    return _Pairs(_group_ids(start), pairs.voter.index_select(0, p), f, start)


def _group_ids(start: torch.Tensor) -> torch.Tensor:
    """(P,) int64 group of every element of groups laid end to end, group g being
    start[g]:start[g + 1] ((G + 1,) non-decreasing, start[0] = 0; empty groups allowed): a
    running count of the group starts (cheaper than repeat_interleave at these sizes)."""
    n = int(start[-1])
    marks = torch.zeros(n + 1, dtype=torch.int64, device=start.device)
    inner = start[1:-1]
    marks.index_add_(0, inner, torch.ones_like(inner))
    return marks[:n].cumsum_(0)


def _child_steps(size: int, like: torch.Tensor) -> torch.Tensor:
    """(3, 8) offset from a box's centre to each child's, as the pairs' u = voter - centre
    changes: parent u -> child u (child c = 4i + 2j + k)."""
    return (1 - 2 * _OCTANTS.to(like.device)).T.to(like.dtype) * (size // 4)


def _slab_prune(boxes, size: int, pairs: _Pairs, centroid, best):
    """Slab bounds: each box's bound on the counts inside it (B,) int, and whether each pair
    can still vote at a voxel whose bound is >= its box's best (B,) (P,) bool.

    Box centre c, voxel centres c + delta, |delta_a| <= a = (size - 1) / 2, |delta| <= r =
    a sqrt(3). A voter at distance D > r from c, in direction n (voter to c), is at a distance
    in [D + n.delta, D + n.delta + kappa] from each voxel, kappa = r^2 / (2 (D - r)). With one
    unit direction m per box (the voters' centroid to c), t = m.delta and |(n - m).delta| <=
    eps = a sum_a |n_a - m_a|, the voter can vote at c + delta only if t lies in [lo - D -
    kappa - eps, hi - D + eps] (lo, hi: its padded shell). So a voxel's count is at most the
    number of these intervals that hold its t: binned along t (nearer voters: every bin), no
    count in the box exceeds its fullest bin, and a voter whose bins are all below best only
    votes where counts are below best, so it cannot change the peak. Shells of voters on one
    side of the box are nearly parallel inside it (n close to m): unlike the pair count
    (shells that meet the box anywhere) this separates shells that cross it at different
    depths."""
    a = (size - 1) / 2
    reach = a * math.sqrt(3.0)
    m = boxes.to(pairs.f.dtype) * size + a - centroid
    m = (m / m.norm(dim=1, keepdim=True).clamp(min=1e-6)).T.contiguous()
    n_bins = int(2 * reach / _BIN) + 2
    t_range = a * m.abs().sum(0) + _SLAB_MARGIN
    t_lo = ((reach - t_range) / _BIN).floor().clamp(0, n_bins - 1).long()
    t_hi = ((reach + t_range) / _BIN).floor().clamp(0, n_bins - 1).long()
    hist = torch.zeros(boxes.shape[0] * (n_bins + 1), dtype=torch.int32, device=boxes.device)
    n_pairs = pairs.box.shape[0]
    ends = torch.empty(2, n_pairs, dtype=torch.int64, device=boxes.device)
    for s in range(0, n_pairs, _BLOCK):
        e = min(s + _BLOCK, n_pairs)
        box = pairs.box[s:e]
        u, lo, hi = pairs.f[0:3, s:e], pairs.f[3, s:e], pairs.f[4, s:e]
        dist = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt_()
        eps = (u / dist.clamp(min=1e-6)).add_(m.index_select(1, box))  # n - m, n = -u / D
        eps = eps.abs_().sum(0).mul_(a)
        kappa = (reach * reach) / (2 * (dist - reach)).clamp(min=1e-6)
        far = dist > reach
        first = torch.where(far, (lo - dist - kappa - eps - _SLAB_MARGIN + reach) / _BIN, 0.0)
        after = torch.where(far, (hi - dist + eps + _SLAB_MARGIN + reach) / _BIN, n_bins - 1.0)
        row = box * (n_bins + 1)
        first = torch.add(first.clamp_(0, n_bins).long(), row, out=ends[0, s:e])  # floor: >= 0
        after = torch.add(after.clamp_(-1, n_bins - 1).floor_().long(), row + 1, out=ends[1, s:e])
        ones = torch.ones(box.shape[0], dtype=hist.dtype, device=hist.device)
        hist.index_add_(0, first, ones)
        hist.index_add_(0, after, ones, alpha=-1)
    bins = hist.view(boxes.shape[0], n_bins + 1).cumsum(1)
    where = torch.arange(n_bins + 1, device=bins.device)
    own = (where >= t_lo[:, None]) & (where <= t_hi[:, None])
    hot = own & (bins >= best[:, None])  # bins that may hold a candidate voxel
    hot_before = torch.zeros(hot.numel() + 1, dtype=torch.int64, device=hot.device)
    torch.cumsum(hot.view(-1), 0, out=hot_before[1:])
    useful = hot_before.index_select(0, ends[1]) > hot_before.index_select(0, ends[0])
    return torch.where(own, bins, 0).amax(1), useful


def _select(pairs: _Pairs, alive: torch.Tensor, useful: torch.Tensor) -> _Pairs:
    """The useful (P,) pairs of the boxes with alive (B,) True, boxes renumbered in order."""
    keep = useful & alive.index_select(0, pairs.box)
    p = keep.nonzero().squeeze(1)
    before = torch.zeros(keep.shape[0] + 1, dtype=torch.int64, device=p.device)
    torch.cumsum(keep, 0, out=before[1:])
    last = torch.ones(1, dtype=torch.bool, device=p.device)
    start = before.index_select(0, pairs.start)[torch.cat([alive, last])]
    box = _group_ids(start)  # a dead box keeps no pair: the kept pairs stay grouped
    return _Pairs(box, pairs.voter.index_select(0, p), pairs.f.index_select(1, p), start)


def _dive(grid: _Grid, boxes, kp: int, size: int, pairs: _Pairs) -> tuple[int, int]:
    """Beam descent from boxes of keypoint kp down to single voxels, keeping the ``_BEAM``
    children with the most pairs at each level: (the largest exact count found, pair
    visits). The count is a lower bound on the peak count, in practice near the peak."""
    visits = 0
    while True:
        visits += pairs.box.shape[0] + 8 * boxes.shape[0]
        box_kp = torch.full((boxes.shape[0],), kp, dtype=torch.int64, device=boxes.device)
        children, counts, hits = _split(grid, boxes, box_kp, size, pairs)
        if size == 2:
            return int(counts.max()), visits
        keep = torch.zeros(counts.numel(), dtype=torch.bool, device=boxes.device)
        keep[torch.topk(counts.view(-1), min(_BEAM, counts.numel())).indices] = True
        keep = keep.view(8, -1) & (counts >= 0)
        pairs = _narrow(pairs, hits, keep, counts, size)
        boxes, size = children[keep], size // 2


def _subset(pairs: _Pairs, which: torch.Tensor) -> _Pairs:
    """The pairs of the boxes ``which`` (sorted (W,) indices), renumbered 0..W-1; their
    ranges are contiguous, as pairs are grouped."""
    lengths = (pairs.start[1:] - pairs.start[:-1]).index_select(0, which)
    box, p = _ragged_arange(pairs.start.index_select(0, which), lengths)
    start = torch.zeros(which.shape[0] + 1, dtype=torch.int64, device=p.device)
    torch.cumsum(lengths, 0, out=start[1:])
    return _Pairs(box, pairs.voter.index_select(0, p), pairs.f.index_select(1, p), start)


def _dive_from(grid: _Grid, boxes, kp, size: int, pairs: _Pairs, bounds, best):
    """Dives (:func:`_dive`) for each keypoint that has more boxes than a dive splits
    (``_BEAM`` per level below), from its ``_DIVES`` boxes with the largest bounds (B,):
    (best (K,) raised to what they found, pair visits)."""
    per_keypoint = torch.bincount(kp, minlength=best.shape[0]).tolist()
    visits = 0
    for k, n_boxes in enumerate(per_keypoint):
        if n_boxes <= _DIVE_ABOVE * size.bit_length():
            continue
        mine = (kp == k).nonzero().squeeze(1)
        top = mine[torch.topk(bounds[mine], min(_DIVES, n_boxes)).indices].sort().values
        found, cost = _dive(grid, boxes.index_select(0, top), k, size, _subset(pairs, top))
        best[k] = max(int(best[k]), found)
        visits += cost
    return best, visits


def _probe(grid: _Grid, k: int, radius: int = 1, rounds: int = 6) -> int:
    """The largest exact count near a robust least-squares intersection of the spheres.

    Subtracting the mean of |x - q_m|^2 = r_m^2 over the voters leaves a linear system in x.
    Its solution is refit (up to ``rounds`` times, until it moves less than a quarter voxel)
    on the half of the voters whose spheres pass nearest to it: outlier voters drag a plain
    fit far off. A (2 radius + 1)^3 block of exact counts there is a first lower bound,
    strong when most radii are decent."""
    q = grid.q
    r = (grid.lo2[:, k].sqrt() + grid.hi2[:, k].sqrt()) / 2
    use = torch.ones(q.shape[0], dtype=torch.bool, device=q.device)
    x = None
    for _ in range(rounds + 1):
        qs, rs = q[use], r[use] ** 2
        q2 = (qs * qs).sum(1)
        a = qs - qs.mean(0)
        b = 0.5 * ((q2 - q2.mean()) - (rs - rs.mean()))
        normal = a.T @ a  # 3 x 3; a small ridge keeps it solvable (any x is a valid probe)
        ridge = 1e-9 * normal.trace() + 1e-12
        eye = torch.eye(3, dtype=normal.dtype, device=normal.device)
        fit = torch.nan_to_num(torch.linalg.solve(normal + ridge * eye, a.T @ b))
        moved = x is None or bool((fit - x).abs().max() > 0.25)
        x = fit
        if not moved:
            break
        miss = ((q - x).norm(dim=1) - r).abs()
        use = miss <= miss.median()
    shape = torch.tensor(grid.shape, device=q.device)
    idx, _ = _neighbourhood(x.round().long(), radius, grid.shape)
    idx = torch.minimum(idx.clamp(min=0), shape - 1)
    return int(_counts_at(grid, k, idx).max())


def _root_pairs(grid: _Grid, size: int) -> _Pairs:
    """Every voter paired with each keypoint's root box (voxels [0, size - 1] on every axis):
    box k holds keypoint k's pairs."""
    dev = grid.q.device
    m, n_keypoints = grid.lo2.shape
    dtype = torch.float32 if max(grid.shape) <= _FLOAT32_UP_TO else torch.float64
    # the shell widened by 0.01 voxel each side: far more than float32 rounding of positions
    # (~1e-4 voxel here, accumulated over levels) and of squares (~1e-7 relative) can move a
    # distance, so the float32 bounds stay valid
    lo = (grid.lo2.T.sqrt() - 0.01).clamp(min=0).reshape(1, -1)
    hi = (grid.hi2.T.sqrt() + 0.01).reshape(1, -1)
    u = (grid.qt - (size - 1) / 2).repeat(1, n_keypoints)
    f = torch.cat([u, lo, hi]).to(dtype)
    box = torch.arange(n_keypoints, device=dev).repeat_interleave(m)
    start = torch.arange(n_keypoints + 1, device=dev) * m
    return _Pairs(box, torch.arange(m, device=dev).repeat(n_keypoints), f, start)


def _search_peaks(grid: _Grid, budget: float):
    """Exact argmax (lowest flat index on ties) of every keypoint's accumulator, and its count.

    Breadth-first over octrees of boxes, one per keypoint, searched together (boxes carry
    their keypoint, kp), each box carrying its pairs (:class:`_Pairs`). best[k] is always a
    count some voxel really has (first from :func:`_probe`; when a keypoint has more boxes
    than a dive would split, also from beam dives); a box is dropped when a bound on the
    counts inside it (its pair count, or its slab bound) is below its keypoint's best, the
    rest are split, down to single voxels, whose pair count is the exact count.

    budget: pair visits allowed (about the shell accumulators' cost; a dive's visits count
    once it has run, so the search ends at most one dive past it). Returns ([(peak (3,),
    count)] * K, None), or (None, (boxes, kp, size, pairs)) with the boxes left when the
    next level would exceed the budget."""
    dev = grid.q.device
    n_keypoints = grid.lo2.shape[1]
    size = 2
    while size < max(grid.shape):
        size *= 2
    boxes = torch.zeros(n_keypoints, 3, dtype=torch.int64, device=dev)
    kp = torch.arange(n_keypoints, device=dev)
    pairs = _root_pairs(grid, size)
    centroid = pairs.f[0:3, : grid.q.shape[0]].mean(1) + (size - 1) / 2
    best = torch.tensor([_probe(grid, k) for k in range(n_keypoints)], device=dev)
    work = 0
    while True:
        n_pairs = pairs.box.shape[0]
        slab = size <= _SLAB_UP_TO and n_pairs > _SLAB_ABOVE
        cost = n_pairs * (2 if slab else 1) + 8 * boxes.shape[0]
        if work + cost > budget:
            return None, (boxes, kp, size, pairs)
        work += cost
        bounds = pairs.start[1:] - pairs.start[:-1]  # pair counts
        if slab:
            slab_bounds, useful = _slab_prune(boxes, size, pairs, centroid, best[kp])
            bounds = torch.minimum(bounds, slab_bounds)
            alive = bounds >= best[kp]
            pairs = _select(pairs, alive, useful)
            boxes, kp, bounds = boxes[alive], kp[alive], bounds[alive]
        if size > 2 and boxes.shape[0] > _DIVE_ABOVE * size.bit_length():
            best, visits = _dive_from(grid, boxes, kp, size, pairs, bounds, best)
            work += visits
            if work > budget:  # past it by one dive at most
                return None, (boxes, kp, size, pairs)
        children, counts, hits = _split(grid, boxes, kp, size, pairs)
        if size == 2:
            break
        keep = counts >= best[kp]
        pairs = _narrow(pairs, hits, keep, counts, size)
        boxes, kp, size = children[keep], kp.expand(8, -1)[keep], size // 2
    return _final_peaks(grid, children.reshape(-1, 3), counts.reshape(-1), kp.repeat(8)), None


def _final_peaks(grid: _Grid, voxels, counts, kp):
    """Per keypoint, the voxel with the largest exact count (lowest flat index on ties)."""
    flat = (voxels[:, 0] * grid.shape[1] + voxels[:, 1]) * grid.shape[2] + voxels[:, 2]
    out = []
    for k in range(grid.lo2.shape[1]):
        mine = torch.where(kp == k, counts, -1)
        count = int(mine.max())
        winner = torch.argmin(torch.where(mine == count, flat, flat.max() + 1))
        out.append((voxels[winner], count))
    return out


# --- the public entry point ----------------------------------------------------------------------


@contextlib.contextmanager
def _one_intra_op_thread(device: torch.device):
    """Run voting's torch ops on one intra-op thread (CPU), restoring the caller's setting.

    Voting is thousands of small ops (blocks of ~32k elements). Each one torch runs in
    parallel is an OpenMP region whose threads must wake up and meet; with threads spinning
    (no OMP_WAIT_POLICY=PASSIVE) or the other cores busy, meeting costs far more than the op
    (a frame measured 27x slower). One thread never enters a parallel region."""
    before = torch.get_num_threads()
    if device.type != "cpu" or before == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _search_budget(grid: _Grid) -> float:
    """The exact shell accumulators' work for all keypoints, in the search's pair visits:
    their columns (upper estimate (2 reach + 3)^2 per voter) plus a pass over every voxel."""
    columns = float(((2 * grid.hi2.sqrt() + 3) ** 2).sum())
    voxels = grid.shape[0] * grid.shape[1] * grid.shape[2] * grid.lo2.shape[1]
    return _VISITS_PER_COLUMN * columns + _VISITS_PER_VOXEL * voxels


def _peaks(grid: _Grid) -> list[tuple[torch.Tensor, int]]:
    """Every keypoint's peak voxel and count: the branch-and-bound search while it costs less
    than the shell accumulators would, else each accumulator over the boxes left for it."""
    found, left = _search_peaks(grid, _search_budget(grid))
    if found is not None:
        return found
    boxes, kp, size, pairs = left
    last = torch.tensor(grid.shape, device=boxes.device) - 1
    out = []
    for k in range(grid.lo2.shape[1]):
        mine = (kp == k).nonzero().squeeze(1)
        lo = boxes[mine].min(0).values * size
        hi = torch.minimum(boxes[mine].max(0).values * size + size - 1, last)
        voters = torch.unique(_subset(pairs, mine).voter)
        out.append(_shell_peak(grid, k, lo, hi, voters))
    return out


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
    with _one_intra_op_thread(grid.q.device):
        return _vote(grid, refine_radius, return_accumulators)


def _vote(grid: _Grid, refine_radius: int, return_accumulators: bool) -> VoteResult:
    n_keypoints = grid.lo2.shape[1]
    if return_accumulators:
        accs = [_accumulate_shells(grid, k) for k in range(n_keypoints)]
        return _from_accumulators(grid, accs, refine_radius, True)
    peaks, counts, keypoints = [], [], []
    for k, (peak, count) in enumerate(_peaks(grid)):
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
        window = _window(grid, start, size)
        with _one_intra_op_thread(grid.q.device):
            out.append((_accumulate_shells(window, k), window.origin))
    return out


__all__ = ["VoteResult", "vote", "vote_bruteforce", "accumulator_windows", "H", "SHELLS"]
