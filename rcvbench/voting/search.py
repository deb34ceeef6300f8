"""The exact branch-and-bound peak search over voter-box pairs, its tuning constants and
its budget, and :func:`_peaks`: the search while it costs less than the shell
accumulators would, else the accumulator over the boxes it left."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from rcvbench.voting.accumulators import _ragged_arange, _shell_peak
from rcvbench.voting.grid import _counts_at, _Grid, _in_shell, _neighbourhood
from rcvbench.voting.kernels import flatnonzero, index_select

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
            q = index_select(grid.qt, 1, voter)
            i0 = index_select(first, 0, box).T
            d = torch.empty(2, 3, e - s, dtype=q.dtype, device=q.device)
            torch.sub(i0, q, out=d[0])  # fl(i - q), as the oracle
            torch.sub(i0 + 1.0, q, out=d[1])
            d2 = _octant_sum(d.mul_(d))
            shell = voter * n_keypoints + index_select(kp, 0, box)
            hit = _in_shell(d2, index_select(lo2, 0, shell), index_select(hi2, 0, shell), grid.open)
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
    running = torch.empty(8 * n + 1, dtype=torch.int32, device=hit.device)
    running[0] = 0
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
        box, p = _ragged_arange(index_select(pairs.start, 0, parent), parent_lengths)
        f = index_select(pairs.f, 1, p)
        f[0:3] += index_select(_child_steps(size, f), 1, index_select(child, 0, box))
        return _Pairs(box, index_select(pairs.voter, 0, p), f, start)
    flags = keep.T.reshape(-1).view(torch.int64)  # a box's 8 flags as one word
    sel = hits & index_select(flags, 0, pairs.box).view(torch.bool).view(n_pairs, 8).T
    p = flatnonzero(sel)  # child-major, then pair order: grouped
    # child c's pairs are one contiguous run of p (its kept boxes' pair ranges), so neither
    # a per-pair child index nor a box lookup is needed: new box ids are the runs' ranks
    first_box = torch.zeros(9, dtype=torch.int64, device=keep.device)
    torch.cumsum(keep.sum(1), 0, out=first_box[1:])
    run = index_select(start, 0, first_box).tolist()  # child c: pairs run[c]:run[c + 1]
    steps = _child_steps(size, pairs.f)
    for c in range(1, 8):
        p[run[c] : run[c + 1]] -= c * n_pairs
    f = index_select(pairs.f, 1, p)
    for c in range(8):
        f[0:3, run[c] : run[c + 1]] += steps[:, c : c + 1]
    return _Pairs(_group_ids(start), index_select(pairs.voter, 0, p), f, start)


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
        eps = (u / dist.clamp(min=1e-6)).add_(index_select(m, 1, box))  # n - m, n = -u / D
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
    useful = index_select(hot_before, 0, ends[1]) > index_select(hot_before, 0, ends[0])
    return torch.where(own, bins, 0).amax(1), useful


def _select(pairs: _Pairs, alive: torch.Tensor, useful: torch.Tensor) -> _Pairs:
    """The useful (P,) pairs of the boxes with alive (B,) True, boxes renumbered in order."""
    keep = useful & index_select(alive, 0, pairs.box)
    p = flatnonzero(keep)
    before = torch.zeros(keep.shape[0] + 1, dtype=torch.int64, device=p.device)
    torch.cumsum(keep, 0, out=before[1:])
    last = torch.ones(1, dtype=torch.bool, device=p.device)
    start = index_select(before, 0, pairs.start)[torch.cat([alive, last])]
    box = _group_ids(start)  # a dead box keeps no pair: the kept pairs stay grouped
    return _Pairs(box, index_select(pairs.voter, 0, p), index_select(pairs.f, 1, p), start)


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
    box, p = _ragged_arange(index_select(pairs.start, 0, which), lengths)
    start = torch.zeros(which.shape[0] + 1, dtype=torch.int64, device=p.device)
    torch.cumsum(lengths, 0, out=start[1:])
    return _Pairs(box, index_select(pairs.voter, 0, p), index_select(pairs.f, 1, p), start)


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
        found, cost = _dive(grid, index_select(boxes, 0, top), k, size, _subset(pairs, top))
        best[k] = max(int(best[k]), found)
        visits += cost
    return best, visits


def _probe(grid: _Grid, k: int, radius: int = 1, rounds: int = 6) -> tuple[int, int]:
    """The largest exact count near a robust least-squares intersection of the spheres, and
    the flat index of its voxel (the lowest, on ties): (count, flat).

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
    counts = _counts_at(grid, k, idx)
    count = int(counts.max())
    flat = (idx[:, 0] * grid.shape[1] + idx[:, 1]) * grid.shape[2] + idx[:, 2]
    return count, int(flat[counts == count].min())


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
    best = torch.tensor([_probe(grid, k)[0] for k in range(n_keypoints)], device=dev)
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


# --- the peaks: the search, or the shell accumulator over the boxes it left -----------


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
