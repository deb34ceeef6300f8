"""The exact accumulators: the oracle's test at every voxel, the full accumulator from
each voter's shell columns, sub-grid windows, and the exact peak over a box of voxels
(the search's fallback)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from rcvbench.voting.grid import _CHUNK, _Grid, _in_shell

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
