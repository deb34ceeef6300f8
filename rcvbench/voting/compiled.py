"""The peak search as one compiled kernel (numba, CPU): the same exact branch-and-bound as
:mod:`~rcvbench.voting.search`, depth first, one fused pass per voter-box pair.

The torch search spends ~100 ns on a voter-box pair (~30 element-wise passes, each
touching memory), so a bound that needs a few more passes per pair costs more than it
prunes (docs/decisions.md, "Voting"). Compiled, a pair's child tests are a few ns each,
which pays for the tighter bound the torch search could not afford: the *grouped slab
bound*, evaluated at every voxel of the box.

The search, per keypoint: a stack of boxes (corner, edge, their voters in a shared
buffer), the box with the most voters popped first. A box whose bound is below the best
(count, lowest flat index) found so far is dropped; one of edge 2 has voxel children,
whose counts are the oracle's own float64 test. The first bound is the probe's
(:func:`~rcvbench.voting.search._probe`), a count some voxel really has. Each pair visit
stands for shell voxels a voter really has near the box, so the work is bounded by the
shell accumulator's (every voter's shell voxels) whatever the radii; a strong peak prunes
far below it.

Slab bound (boxes of edge 4 and 8 with more than ``_SLAB_ABOVE`` voters): box centre c,
voxel centres c + delta, |delta_a| <= a = (edge - 1) / 2, |delta| <= R = a sqrt(3). A voter
at distance D > R from c in unit direction n (voter to c) is at a distance in [D + n.delta,
D + n.delta + kappa] from c + delta, kappa = R^2 / (2 (D - R)). The voters are split in
four groups by the side of two planes through the mean direction their n lies on; group g
has its own unit direction m_g (its voters' mean n), and with t = m_g.delta and eps = a
sum_a |n_a - m_g,a| >= |(n - m_g).delta| the voter can vote at c + delta only if t lies in
[lo - D - kappa - eps, hi - D + eps] (lo, hi: its padded shell radii). Binned along t,
each group's histogram bounds its voters' votes at a voxel by the bin holding the voxel's
t; the sum over groups bounds the voxel's count (voters with D <= R count everywhere),
and the largest over the box's voxels bounds the box. A voter none of whose bins holds a
voxel that can still win leaves the box: it cannot vote where the peak can be.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from rcvbench.jit import jit  # numba: imported by voting.api on the first vote
from rcvbench.voting.search import _probe

_BIN = 0.1  # slab bin width, voxels
_MARGIN = 1e-6  # voxels added to every slab interval (float64 rounding is ~1e-13 here)
_PAD = 1e-9  # squared voxels added to the padded shell (box tests; the leaf test is exact)
_SLAB_FROM, _SLAB_UP_TO = 4, 8  # boxes of these edges and between get the slab bound ...
_SLAB_ABOVE = 16  # ... when they hold more voters than this
_GROUPS = 4


@jit
def _axis_ranges(c, lo, half, n):
    """Squared nearest and farthest voxel-centre offsets along one axis from coordinate c to
    the two halves [lo, lo + half - 1] and [lo + half, lo + 2 half - 1], clipped to [0, n - 1]
    (a half outside the grid gets anything: its children are skipped): (near0, near1, far0,
    far1)."""
    a0, b0 = lo, min(lo + half - 1, n - 1)
    a1, b1 = lo + half, min(lo + 2 * half - 1, n - 1)
    d0 = a0 - c if c < a0 else (c - b0 if c > b0 else 0.0)
    d1 = a1 - c if c < a1 else (c - b1 if c > b1 else 0.0)
    e0 = max(abs(c - a0), abs(c - b0))
    e1 = max(abs(c - a1), abs(c - b1))
    return d0 * d0, d1 * d1, e0 * e0, e1 * e1


@jit(fastmath=True)
def _slab_bound(px, py, pz, rlo, rhi, buf, off, n, corner, edge, shape, best, best_flat, scratch):
    """The grouped slab bound of one box (module docstring): returns the number of its voters
    that can still vote where the peak can be, compacted to the front of buf[off:off + n], or
    -1 when no voxel of the box can beat (best, best_flat)."""
    ux, uy, uz, dist, lo, hi, group, lo_bin, hi_bin, hist, hot, gm = scratch
    a = (edge - 1) / 2.0
    reach = a * math.sqrt(3.0)
    cx, cy, cz = corner[0] + a, corner[1] + a, corner[2] + a
    for t in range(n):  # gathered once, so the passes below run on contiguous arrays
        v = buf[off + t]
        ux[t], uy[t], uz[t] = cx - px[v], cy - py[v], cz - pz[v]
        lo[t], hi[t] = rlo[v], rhi[v]
    for t in range(n):  # n = u / D: the direction from the voter to the box centre
        d = math.sqrt(ux[t] * ux[t] + uy[t] * uy[t] + uz[t] * uz[t])
        inv = 1.0 / max(d, 1e-12)
        ux[t], uy[t], uz[t] = ux[t] * inv, uy[t] * inv, uz[t] * inv
        dist[t] = d
    _group_directions(ux, uy, uz, n, group, gm)
    n_bins = int(2 * reach / _BIN) + 2
    for t in range(n):  # each voter's bins along t = m_g.delta (-1: every bin, -2: none)
        g = group[t]
        d = dist[t]
        eps = a * (abs(ux[t] - gm[g, 0]) + abs(uy[t] - gm[g, 1]) + abs(uz[t] - gm[g, 2]))
        kappa = reach * reach / (2.0 * max(d - reach, 1e-12))
        b0 = math.floor((lo[t] - d - kappa - eps - _MARGIN + reach) / _BIN)
        b1 = math.floor((hi[t] - d + eps + _MARGIN + reach) / _BIN)
        b0, b1 = max(b0, -2.0), min(b1, n_bins - 1.0)
        misses = b1 < 0 or b0 > n_bins - 1
        lo_bin[t] = np.int64(-1 if d <= reach else (-2 if misses else max(b0, 0)))
        hi_bin[t] = np.int64(b1)
    hist[:, : n_bins + 1] = 0
    everywhere = 0
    for t in range(n):
        b0 = lo_bin[t]
        if b0 >= 0:
            hist[group[t], b0] += 1
            hist[group[t], hi_bin[t] + 1] -= 1
        else:
            everywhere += b0 == -1
    for g in range(_GROUPS):
        for b in range(1, n_bins + 1):
            hist[g, b] += hist[g, b - 1]
    args = (corner, edge, shape, gm, hist, everywhere, n_bins, best, best_flat, hot)
    if not _hot_bins(*args):
        return -1
    kept = 0
    for t in range(n):  # useful: a hot bin of its group lies in its range
        b0 = lo_bin[t]
        buf[off + kept] = buf[off + t]  # kept only if useful: branch-free
        if b0 >= 0:
            kept += hot[group[t], hi_bin[t] + 1] > hot[group[t], b0]
        else:
            kept += b0 == -1
    return kept


@jit(fastmath=True)
def _group_directions(ux, uy, uz, n, group, gm):
    """Each voter's group (the signs of n.e and n.f, e and f two unit axes perpendicular to
    the voters' mean direction m) into group (n,), and each group's unit mean direction m_g
    into gm (G, 3) (m itself for an empty group)."""
    mx, my, mz = ux[:n].sum(), uy[:n].sum(), uz[:n].sum()
    length = math.sqrt(mx * mx + my * my + mz * mz)
    if length < 1e-12:
        mx, my, mz = 1.0, 0.0, 0.0
    else:
        mx, my, mz = mx / length, my / length, mz / length
    ex, ey, ez = (1.0, 0.0, 0.0) if abs(mx) < 0.9 else (0.0, 1.0, 0.0)
    dot = ex * mx + ey * my + ez * mz
    ex, ey, ez = ex - dot * mx, ey - dot * my, ez - dot * mz
    length = math.sqrt(ex * ex + ey * ey + ez * ez)
    ex, ey, ez = ex / length, ey / length, ez / length
    fx, fy, fz = my * ez - mz * ey, mz * ex - mx * ez, mx * ey - my * ex
    for t in range(n):
        on_e = ux[t] * ex + uy[t] * ey + uz[t] * ez > 0
        on_f = ux[t] * fx + uy[t] * fy + uz[t] * fz > 0
        group[t] = 2 * np.int64(on_e) + np.int64(on_f)
    gm[:] = 0.0
    for t in range(n):
        g = group[t]
        gm[g, 0] += ux[t]
        gm[g, 1] += uy[t]
        gm[g, 2] += uz[t]
    for g in range(_GROUPS):
        length = math.sqrt(gm[g, 0] ** 2 + gm[g, 1] ** 2 + gm[g, 2] ** 2)
        if length < 1e-12:
            gm[g, 0], gm[g, 1], gm[g, 2] = mx, my, mz
        else:
            gm[g, 0], gm[g, 1], gm[g, 2] = gm[g, 0] / length, gm[g, 1] / length, gm[g, 2] / length


@jit(fastmath=True)
def _hot_bins(corner, edge, shape, gm, hist, everywhere, n_bins, best, best_flat, hot):
    """Each voxel's bound (the voters counting everywhere plus, per group, its histogram at
    the voxel's bin along m_g); the bins of the voxels whose bound can still beat (best,
    best_flat) are *hot*. hot (G, n_bins + 1) becomes, per group, the number of hot bins
    before each bin. Returns whether any voxel is hot."""
    bx, by, bz = corner
    nx, ny, nz = shape
    a = (edge - 1) / 2.0
    reach = a * math.sqrt(3.0)
    cx, cy, cz = bx + a, by + a, bz + a
    hot[:, : n_bins + 1] = 0
    any_hot = False
    bins = np.empty(_GROUPS, np.int64)
    for i in range(bx, min(bx + edge, nx)):
        for j in range(by, min(by + edge, ny)):
            row = (i * ny + j) * nz
            for k in range(bz, min(bz + edge, nz)):
                dx, dy, dz = i - cx, j - cy, k - cz
                bound = everywhere
                for g in range(_GROUPS):
                    t_bin = int((gm[g, 0] * dx + gm[g, 1] * dy + gm[g, 2] * dz + reach) / _BIN)
                    t_bin = min(max(t_bin, 0), n_bins - 1)
                    bins[g] = t_bin
                    bound += hist[g, t_bin]
                if bound > best or (bound == best and row + k <= best_flat):
                    any_hot = True
                    for g in range(_GROUPS):
                        hot[g, bins[g]] = 1
    for g in range(_GROUPS):
        running = 0
        for b in range(n_bins + 1):
            h = hot[g, b]
            hot[g, b] = running
            running += h
    return any_hot


@jit
def _pops_before(count, a, b):
    """Child a pops before child b: more voters, or as many and a lower index."""
    return count[a] > count[b] or (count[a] == count[b] and a < b)


@jit
def _push(stack, top, i, j, k, edge, off, n, region_end):
    """Put a box on the stack (row top): corner, edge, voters buf[off:off + n], the end of
    the region holding its siblings' lists. Returns the new top."""
    stack[top, 0], stack[top, 1], stack[top, 2], stack[top, 3] = i, j, k, edge
    stack[top, 4], stack[top, 5], stack[top, 6] = off, n, region_end
    return top + 1


@jit
def _scratch(m, edge):
    """Work arrays of :func:`_slab_bound` for up to m voters and boxes up to this edge: per
    voter n (3 axes), D, padded shell radii, group and bin range; per group the histogram,
    the hot bins and the direction m_g."""
    n_bins = int((edge - 1) * math.sqrt(3.0) / _BIN) + 3
    per_voter = (np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m))
    index = (np.empty(m, np.int64), np.empty(m, np.int64), np.empty(m, np.int64))
    per_group = (
        np.empty((_GROUPS, n_bins), np.int64),
        np.empty((_GROUPS, n_bins), np.int64),
        np.empty((_GROUPS, 3)),
    )
    return per_voter + index + per_group


@jit
def _voxel_counts(px, py, pz, lo2, hi2, open_, buf, off, n, bx, by, bz, count):
    """The exact counts of the 8 voxels of the edge-2 box at (bx, by, bz) from the voters
    buf[off:off + n], into count (8,), child c = 4 i + 2 j + k: the oracle's test, in its
    float64 arithmetic."""
    count[:] = 0
    for t in range(n):
        v = buf[off + t]
        dx0, dy0, dz0 = bx - px[v], by - py[v], bz - pz[v]
        dx1, dy1, dz1 = dx0 + 1.0, dy0 + 1.0, dz0 + 1.0
        for c in range(8):
            dx = dx1 if c & 4 else dx0
            dy = dy1 if c & 2 else dy0
            dz = dz1 if c & 1 else dz0
            d2 = (dx * dx + dy * dy) + dz * dz
            if open_:
                count[c] += (d2 > lo2[v]) & (d2 < hi2[v])
            else:
                count[c] += (d2 >= lo2[v]) & (d2 <= hi2[v])


@jit
def _split(px, py, pz, lo_pad, hi_pad, buf, off, n, bx, by, bz, half, shape, base, count):
    """The voters buf[off:off + n] whose padded shell meets each child of the box at (bx, by,
    bz), edge 2 half: child c's list at buf[base + c n:] (count[c] of them), child c = 4 i +
    2 j + k."""
    nx, ny, nz = shape
    count[:] = 0
    for t in range(n):
        v = buf[off + t]
        nx0, nx1, fx0, fx1 = _axis_ranges(px[v], bx, half, nx)
        ny0, ny1, fy0, fy1 = _axis_ranges(py[v], by, half, ny)
        nz0, nz1, fz0, fz1 = _axis_ranges(pz[v], bz, half, nz)
        lo, hi = lo_pad[v], hi_pad[v]
        for c in range(8):
            near = (nx1 if c & 4 else nx0) + (ny1 if c & 2 else ny0) + (nz1 if c & 1 else nz0)
            far = (fx1 if c & 4 else fx0) + (fy1 if c & 2 else fy0) + (fz1 if c & 1 else fz0)
            buf[base + c * n + count[c]] = v  # kept only if it hits: branch-free
            count[c] += (near <= hi) & (far >= lo)


@jit
def _search(px, py, pz, lo2, hi2, open_, shape, best, best_flat, slab):
    """Exact argmax (lowest flat index on ties) of one keypoint's accumulator: (flat index,
    count, pair visits of the splits, pairs given a slab bound).

    px, py, pz: (M,) voter positions in voxel units; lo2, hi2: (M,) their squared shell
    radii; (best, best_flat): a count some voxel really has, and that voxel; slab: (smallest
    edge, largest edge, fewest voters + 1) of the boxes given a slab bound."""
    m = px.shape[0]
    nx, ny, nz = shape
    size, depth = 2, 1
    while size < max(nx, ny, nz):
        size, depth = size * 2, depth + 1
    lo_pad = lo2 - _PAD * (1.0 + lo2)
    hi_pad = hi2 + _PAD * (1.0 + hi2)
    rlo, rhi = np.sqrt(np.maximum(lo_pad, 0.0)), np.sqrt(hi_pad)
    scratch = _scratch(m, min(slab[1], size))  # no box is larger than the root
    # the boxes' voters, stacked: a split writes its 8 children's lists (n each) above
    # everything still in use; a popped box's region ends where its siblings' lists end
    buf = np.empty(8 * m * (depth + 1) + m, np.int32)
    buf[:m] = np.arange(m)
    stack = np.empty((8 * (depth + 2), 7), np.int64)  # corner (3), edge, offset, n, region end
    top = _push(stack, 0, 0, 0, 0, size, 0, m, m)
    visits = slab_pairs = 0
    count = np.empty(8, np.int64)
    order = np.empty(8, np.int64)
    while top > 0:
        top -= 1
        bx, by, bz, edge = stack[top, 0], stack[top, 1], stack[top, 2], stack[top, 3]
        off, n, region_end = stack[top, 4], stack[top, 5], stack[top, 6]
        if n < best or (n == best and (bx * ny + by) * nz + bz > best_flat):
            continue
        if slab[0] <= edge <= slab[1] and n > slab[2]:
            slab_pairs += n
            corner = (bx, by, bz)
            n = _slab_bound(
                px, py, pz, rlo, rhi, buf, off, n, corner, edge, shape, best, best_flat, scratch
            )
            if n < 0:
                continue
        visits += n
        half = edge // 2
        if half == 1:
            _voxel_counts(px, py, pz, lo2, hi2, open_, buf, off, n, bx, by, bz, count)
            for c in range(8):
                i, j, k = bx + (c >> 2), by + ((c >> 1) & 1), bz + (c & 1)
                if i < nx and j < ny and k < nz:
                    flat = (i * ny + j) * nz + k
                    if count[c] > best or (count[c] == best and flat < best_flat):
                        best, best_flat = count[c], flat
            continue
        base = region_end
        _split(px, py, pz, lo_pad, hi_pad, buf, off, n, bx, by, bz, half, shape, base, count)
        kept = 0
        for c in range(8):
            i, j, k = bx + (c >> 2) * half, by + ((c >> 1) & 1) * half, bz + (c & 1) * half
            if i < nx and j < ny and k < nz and count[c] >= best:
                order[kept] = c
                kept += 1
        # pushed by count ascending (ties: higher child first), so the fullest pops first
        for x in range(1, kept):
            c = order[x]
            y = x - 1
            while y >= 0 and _pops_before(count, order[y], c):
                order[y + 1] = order[y]
                y -= 1
            order[y + 1] = c
        for x in range(kept):
            c = order[x]
            i, j, k = bx + (c >> 2) * half, by + ((c >> 1) & 1) * half, bz + (c & 1) * half
            top = _push(stack, top, i, j, k, half, base + c * n, count[c], base + 8 * n)
    return best_flat, best, visits, slab_pairs


def peaks(grid, slab=(_SLAB_FROM, _SLAB_UP_TO, _SLAB_ABOVE)) -> list[tuple[torch.Tensor, int]]:
    """Every keypoint's peak voxel ((3,) int64) and count, by the compiled search.

    grid: a :class:`~rcvbench.voting.grid._Grid` (on another device its arrays are copied
    to the CPU; the voxels come back on its device). slab: (smallest edge, largest edge,
    fewest voters + 1) of the boxes given a slab bound (tests vary it)."""
    q = grid.q.cpu().numpy()
    px, py, pz = (np.ascontiguousarray(q[:, a]) for a in range(3))
    lo2, hi2 = grid.lo2.cpu().numpy(), grid.hi2.cpu().numpy()
    out = []
    for k in range(lo2.shape[1]):
        count, flat = _probe(grid, k)
        flat, count, _, _ = _search(
            px,
            py,
            pz,
            np.ascontiguousarray(lo2[:, k]),
            np.ascontiguousarray(hi2[:, k]),
            grid.open,
            grid.shape,
            count,
            flat,
            slab,
        )
        voxel = torch.tensor(np.unravel_index(flat, grid.shape), device=grid.q.device)
        out.append((voxel, int(count)))
    return out
