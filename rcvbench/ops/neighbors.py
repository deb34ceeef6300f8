"""Neighbour search: k nearest neighbours and PointNet++ ball query.

Both dispatch by device and size behind one function (``impl="auto"``): a SciPy KD-tree on
CPU (``cKDTree`` with as many workers as torch has intra-op threads, so the caller's thread
budget is respected; for the ball query, where numba is installed, the compiled scan of
:mod:`rcvbench.ops.compiled` instead, which returns exactly the tree path's balls) unless the
search is small, chunked brute force in torch on CUDA and for small CPU searches (below
``TORCH_BELOW`` query-reference pairs per cloud the tree's per-cloud Python overhead costs
more than all the distances: ED_M's 128-voter clouds, the coarse PointNet++ levels).
``impl="torch"`` is the pure torch reference path on any device, the one the tests compare
the others to.

Precision: brute force uses the expansion |q|^2 - 2 q.r + |r|^2, which in float32 loses
the small distances between points at 0.6-1.5 m depth; both clouds are therefore centred
on the reference mean first, candidates are re-ranked with direct differences, and the
returned squared distances are always direct differences, whichever path found them.

Memory: the brute-force path never holds more than ``chunk_elems`` distances at a time
(a (B, c, N) block of c queries), so N = 2^15 stays bounded on a GPU.
"""

from __future__ import annotations

import itertools

import numpy as np
import torch
from scipy.spatial import cKDTree

from rcvbench.errors import InputError
from rcvbench.ops import cache, dispatch
from rcvbench.ops._checks import check_count, check_impl, check_points, check_same_batch

IMPLS = ("auto", "kdtree", "torch")
BALL_IMPLS = ("auto", "compiled", "kdtree", "torch")
CHUNK_ELEMS = {"cpu": 2**23, "cuda": 2**26}  # distances per brute-force block (32 MB / 256 MB)
_RERANK_MARGIN = 8  # extra expansion candidates re-ranked with exact differences


KDTREE_MAX_DIM = 4  # beyond a few dimensions a KD-tree is no faster than brute force
# S x N per cloud below which brute force beats the tree on CPU (2 cores, 1-2 threads):
# ball query (16, 32, 128) 3.3 vs 18.6 ms, (8, 256, 1024) 16 vs 31 ms, (8, 1024, 4096) 160
# vs 67 ms; kNN (16, 128, 128) 6.9 vs 12.7 ms, (8, 1024, 256) 24 vs 15 ms.
TORCH_BELOW = {"ball_query": 2**20, "knn": 2**16}


def _resolve(impl: str, device: torch.device, dim: int = 3, op: str = "", pairs: int = 0) -> str:
    """``impl`` itself unless "auto"; then torch on CUDA, beyond ``KDTREE_MAX_DIM`` and for
    searches of fewer than ``TORCH_BELOW[op]`` query-reference ``pairs`` per cloud; else the
    compiled ball query where numba is installed and the KD-tree for everything else."""
    dispatch.check_impl(op, impl)
    if impl != "auto":
        return impl
    if device.type != "cpu" or dim > KDTREE_MAX_DIM or pairs < TORCH_BELOW.get(op, 0):
        return "torch"
    return "compiled" if op == "ball_query" and dispatch.compiled() else "kdtree"


def _workers() -> int:
    return max(1, torch.get_num_threads())


def _chunk_rows(b: int, n: int, device: torch.device, chunk_elems: int | None) -> int:
    elems = chunk_elems or CHUNK_ELEMS.get(device.type, CHUNK_ELEMS["cuda"])
    return max(1, elems // max(1, b * n))


def _block_dist2(q: torch.Tensor, r: torch.Tensor, r2: torch.Tensor) -> torch.Tensor:
    """(B, c, 3), (B, N, 3), (B, N) -> (B, c, N) squared distances by the expansion."""
    q2 = (q * q).sum(-1, keepdim=True)
    return torch.baddbmm(r2.unsqueeze(1), q, r.transpose(1, 2), alpha=-2.0).add_(q2)


def _exact_dist2(query: torch.Tensor, ref: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """(B, S, 3), (B, N, 3), (B, S, k) -> (B, S, k) direct-difference squared distances.

    Uncentred on purpose: the difference of two nearby float32 coordinates is exact.
    Summed as (dx^2 + dy^2) + dz^2 for 3-D, like :func:`_exact_dist2_np`, so both agree.
    """
    b, s, k = idx.shape
    c = ref.shape[-1]
    nb = ref.gather(1, idx.reshape(b, s * k, 1).expand(-1, -1, c)).reshape(b, s, k, c)
    d = nb - query.unsqueeze(2)
    if c != 3:
        return (d * d).sum(-1)
    return d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]


def _exact_dist2_np(query: np.ndarray, ref: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """NumPy twin of :func:`_exact_dist2` for one batch element: (S, D), (N, D), (S, k)."""
    d = ref[idx] - query[:, None, :]
    if d.shape[-1] != 3:
        return (d * d).sum(-1)
    return d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]


def _sort_by_dist_then_index(dist2: torch.Tensor, idx: torch.Tensor):
    """Ascending distance; equal distances in ascending index order (deterministic ties)."""
    idx, order = idx.sort(dim=-1)
    dist2 = dist2.gather(-1, order)
    dist2, order = dist2.sort(dim=-1, stable=True)
    return dist2, idx.gather(-1, order)


def knn(
    query: torch.Tensor,
    ref: torch.Tensor,
    k: int,
    *,
    impl: str = "auto",
    chunk_elems: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` nearest points of ``ref`` to each point of ``query``.

    query: (B, S, 3), ref: (B, N, 3). Returns ``dist2: (B, S, k)`` squared distances sorted
    ascending (differentiable w.r.t. query and ref, by direct differences) and
    ``idx: (B, S, k)`` long indices into ref; equal distances in ascending index order.
    A point of ``query`` that is also in ``ref`` finds itself first. Of two references tied
    exactly at the k-th distance the torch path keeps the lower index, the KD-tree either
    (depth frames' pixel lattice makes such ties: 2 of 100 easy-preset batches had one).
    ``impl``: ``"auto"`` (KD-tree on CPU, chunked torch on CUDA and for small searches),
    ``"kdtree"`` or ``"torch"``.
    Feature-space neighbours (DGCNN's dynamic graph): any last dimension D works, (B, S, D)
    and (B, N, D); ``"auto"`` then uses brute force for D > 4. Pass detached inputs when
    only ``idx`` is needed, or the graph of ``dist2`` holds a (B, S, k, D) tensor.
    """
    check_points("knn", "query", query, dim=None)
    check_points("knn", "ref", ref, dim=None)
    check_same_batch("knn", ("query", "ref"), query, ref)
    if query.shape[-1] != ref.shape[-1]:
        raise InputError(
            f"knn: query has {query.shape[-1]} coordinates per point, ref has "
            f"{ref.shape[-1]} (expected (B, S, D) and (B, N, D), the same D)"
        )
    check_count("knn", "k", k, ref.shape[1], "ref")
    pairs = query.shape[1] * ref.shape[1]
    impl = _resolve(check_impl("knn", impl, IMPLS), query.device, query.shape[-1], "knn", pairs)

    @torch.no_grad()
    def compute(q: torch.Tensor, r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if impl == "kdtree":
            return _knn_kdtree(q, r, k)
        return _knn_torch(q, r, k, chunk_elems)

    if query.shape[-1] == 3:  # coordinates (feature-space neighbours change every step)
        dist2, idx = cache.batched("knn", (k, impl), (query, ref), compute)
    else:
        dist2, idx = compute(query, ref)
    if query.requires_grad or ref.requires_grad:
        dist2 = _exact_dist2(query, ref, idx)  # same values, now with a graph
    return dist2, idx


def _knn_kdtree(query: torch.Tensor, ref: torch.Tensor, k: int):
    """SciPy KD-tree search, exact float32 distances and tie order, all in NumPy (no torch
    intra-op threads competing with the tree's workers)."""
    dtype = torch.float64 if query.dtype == torch.float64 else torch.float32
    q = query.detach().cpu().to(dtype).numpy()
    r = ref.detach().cpu().to(dtype).numpy()
    idx = np.empty((q.shape[0], q.shape[1], k), dtype=np.int64)
    dist2 = np.empty((q.shape[0], q.shape[1], k), dtype=q.dtype)
    for b in range(q.shape[0]):
        _, i = cKDTree(r[b].astype(np.float64)).query(
            q[b].astype(np.float64), k=k, workers=_workers()
        )
        i = i.reshape(q.shape[1], k)
        d2 = _exact_dist2_np(q[b], r[b], i)
        if not (d2[:, 1:] > d2[:, :-1]).all():  # ties, or float64 and float32 orders differ
            order = np.lexsort((i, d2), axis=-1)  # by distance, then index
            i, d2 = np.take_along_axis(i, order, -1), np.take_along_axis(d2, order, -1)
        idx[b], dist2[b] = i, d2
    device = query.device
    return torch.from_numpy(dist2).to(device, query.dtype), torch.from_numpy(idx).to(device)


def _knn_torch(query: torch.Tensor, ref: torch.Tensor, k: int, chunk_elems: int | None):
    b, s, _ = query.shape
    n = ref.shape[1]
    query, ref = query.detach(), ref.detach()
    centre = ref.mean(dim=1, keepdim=True)
    q, r = (query - centre).float(), (ref - centre).float()
    r2 = (r * r).sum(-1)
    n_cand = min(n, k + _RERANK_MARGIN)
    rows = _chunk_rows(b, n, query.device, chunk_elems)
    out_d2, out_idx = [], []
    for s0 in range(0, s, rows):
        qc = q[:, s0 : s0 + rows]
        cand = _block_dist2(qc, r, r2).topk(n_cand, dim=-1, largest=False, sorted=False).indices
        exact = _exact_dist2(query[:, s0 : s0 + rows], ref, cand)
        d2, cand = _sort_by_dist_then_index(exact, cand)
        out_d2.append(d2[..., :k])
        out_idx.append(cand[..., :k])
    return torch.cat(out_d2, dim=1), torch.cat(out_idx, dim=1)


def ball_query(
    query: torch.Tensor,
    ref: torch.Tensor,
    radius: float,
    k: int,
    *,
    impl: str = "auto",
    chunk_elems: int | None = None,
) -> torch.Tensor:
    """PointNet++ ball query: up to ``k`` points of ``ref`` within ``radius`` of each query.

    query: (B, S, 3), ref: (B, N, 3). Returns idx: (B, S, k) long: the first ``k`` points
    (in index order) with squared distance < radius^2, padded by repeating the first one
    found; a query with no point inside the ball gets its nearest point (PointNet++ would
    give index 0 there). ``k`` may exceed N (the padding covers it). No gradient.
    ``impl``: ``"auto"`` (compiled where numba is installed, else KD-tree, on CPU; chunked
    torch on CUDA and for small searches), ``"compiled"``, ``"kdtree"`` or ``"torch"``.
    """
    check_points("ball_query", "query", query)
    check_points("ball_query", "ref", ref)
    check_same_batch("ball_query", ("query", "ref"), query, ref)
    check_count("ball_query", "k", k, max(k, 1), "ref")
    if ref.shape[1] == 0:
        raise InputError("ball_query: ref has no points (expected shape (B, N, 3), N >= 1)")
    if not float(radius) > 0:
        raise InputError(f"ball_query: radius = {radius!r} must be > 0")
    pairs = query.shape[1] * ref.shape[1]
    impl = check_impl("ball_query", impl, BALL_IMPLS)
    impl = _resolve(impl, query.device, 3, "ball_query", pairs)
    radius = float(radius)

    @torch.no_grad()
    def compute(q: torch.Tensor, r: torch.Tensor) -> tuple[torch.Tensor]:
        if impl == "kdtree":
            return (_ball_kdtree(q, r, radius, k),)
        if impl == "compiled":
            from rcvbench.ops import compiled  # numba's import: on the first call

            q32, r32 = (t.detach().cpu().float().numpy() for t in (q, r))
            return (torch.from_numpy(compiled.ball_query(q32, r32, radius, k)).to(q.device),)
        return (_ball_torch(q, r, radius, k, chunk_elems),)

    return cache.batched("ball_query", (radius, k, impl), (query, ref), compute)[0]


def _pad_first(first: torch.Tensor, count: torch.Tensor, nearest: torch.Tensor) -> torch.Tensor:
    """first: (..., k) indices valid where j < count; pad with first[..., 0] or nearest."""
    k = first.shape[-1]
    j = torch.arange(k, device=first.device)
    head = torch.where(count > 0, first[..., 0], nearest).unsqueeze(-1)
    return torch.where(j < count.unsqueeze(-1), first, head)


def _ball_torch(query, ref, radius, k, chunk_elems) -> torch.Tensor:
    b, s, _ = query.shape
    n = ref.shape[1]
    centre = ref.mean(dim=1, keepdim=True)
    q, r = (query - centre).float(), (ref - centre).float()
    r2 = (r * r).sum(-1)
    # float keys are exact for indices below 2^24; outside the ball the key is n
    position = torch.arange(n, device=query.device, dtype=torch.float32)
    outside = torch.tensor(float(n), device=query.device)
    rows = _chunk_rows(b, 2 * n, query.device, chunk_elems)  # distance + key per element
    out = []
    for s0 in range(0, s, rows):
        d2 = _block_dist2(q[:, s0 : s0 + rows], r, r2)
        key = torch.where(d2 < radius * radius, position, outside)
        first = key.topk(min(k, n), dim=-1, largest=False, sorted=True).values.long()
        if k > n:
            first = torch.cat([first, first.new_full((*first.shape[:-1], k - n), n)], -1)
        count = (first < n).sum(-1)  # min(#inside, k): all the padding needs
        if query.device.type != "cpu" or bool((count == 0).any()):
            nearest = d2.argmin(dim=-1)
        else:
            nearest = first[..., 0]
        out.append(_pad_first(first, count, nearest))
    return torch.cat(out, dim=1)


def _ball_kdtree(query, ref, radius, k, block: int = 4096) -> torch.Tensor:
    """cKDTree candidates in a slightly larger ball, then the exact float32 test d2 < r^2."""
    q32 = query.detach().cpu().float().numpy()
    r32 = ref.detach().cpu().float().numpy()
    bsz, s, _ = q32.shape
    out = np.empty((bsz, s, k), dtype=np.int64)
    r2 = np.float32(radius) * np.float32(radius)
    jj = np.arange(k)
    for b in range(bsz):
        tree = cKDTree(r32[b].astype(np.float64))
        for s0 in range(0, s, block):  # bounded lists of Python ints per block
            qb = q32[b, s0 : s0 + block]
            lists = tree.query_ball_point(
                qb.astype(np.float64),
                radius * (1 + 1e-5) + 1e-9,
                workers=_workers(),
                return_sorted=True,
            )
            lengths = np.fromiter(map(len, lists), dtype=np.int64, count=len(lists))
            flat = np.fromiter(
                itertools.chain.from_iterable(lists), dtype=np.int64, count=int(lengths.sum())
            )
            owner = np.repeat(np.arange(len(qb)), lengths)
            d = r32[b][flat] - qb[owner]  # the float32 test of the torch path, exactly
            keep = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2] < r2
            flat, owner = flat[keep], owner[keep]
            count = np.bincount(owner, minlength=len(qb))
            offset = np.concatenate([[0], np.cumsum(count)[:-1]])
            pos = offset[:, None] + np.where(jj < count[:, None], jj, 0)
            res = flat[np.minimum(pos, max(len(flat) - 1, 0))] if len(flat) else pos * 0
            empty = count == 0
            if empty.any():  # nothing inside: the nearest point, as in the torch path
                _, nearest = tree.query(qb[empty].astype(np.float64), k=1, workers=_workers())
                res[empty] = np.asarray(nearest).reshape(-1, 1)
            out[b, s0 : s0 + block] = res
    return torch.from_numpy(out).to(query.device)
