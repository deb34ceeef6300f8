"""Gather, group and interpolate: moving features along neighbour indices.

All three are differentiable w.r.t. the gathered points/features; no gradient flows
through indices (they come from :mod:`rcvbench.ops.neighbors` / :mod:`.sampling`).
"""

from __future__ import annotations

import torch

from rcvbench.errors import InputError
from rcvbench.ops import dispatch
from rcvbench.ops._checks import check_points, check_same_batch
from rcvbench.ops.neighbors import knn


def _check_index(op: str, name: str, idx: object, n: int, b: int, ndims: tuple[int, ...]):
    if not isinstance(idx, torch.Tensor) or idx.dtype != torch.long:
        got = idx.dtype if isinstance(idx, torch.Tensor) else type(idx).__name__
        raise InputError(f"{op}: {name} must be a long tensor, got {got}")
    if idx.ndim not in ndims:
        shapes = " or ".join({2: "(B, S)", 3: "(B, S, k)"}[d] for d in ndims)
        raise InputError(f"{op}: {name} must have shape {shapes}, got {tuple(idx.shape)}")
    if idx.shape[0] != b:
        raise InputError(f"{op}: {name} has batch size {idx.shape[0]}, expected {b}")
    if idx.numel():
        lo, hi = (int(v) for v in torch.aminmax(idx))  # one reduction, one host sync
        if lo < 0 or hi >= n:
            raise InputError(f"{op}: {name} holds indices outside [0, {n}) (range {lo}..{hi})")


def gather(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Rows of ``points`` picked per batch element.

    points: (B, N, C), idx: (B, S) or (B, S, k) long in [0, N).
    Returns (B, S, C) or (B, S, k, C); differentiable w.r.t. points.
    """
    if not isinstance(points, torch.Tensor) or points.ndim != 3:
        got = tuple(points.shape) if isinstance(points, torch.Tensor) else type(points).__name__
        raise InputError(f"gather: points must have shape (B, N, C), got {got}")
    b, n, c = points.shape
    _check_index("gather", "idx", idx, n, b, (2, 3))
    if idx.device != points.device:
        raise InputError(f"gather: idx is on {idx.device}, expected {points.device}")
    # Rows of the flattened (B * N, C) points: index_select copies whole rows (and its
    # backward, index_add, adds whole rows), 4-6x faster on CPU than gather's per-element
    # indices at the backends' sizes, with the same values and gradients.
    offset = torch.arange(b, device=idx.device).mul_(n).view(b, *([1] * (idx.ndim - 1)))
    rows = (idx + offset).reshape(-1)
    return points.reshape(b * n, c).index_select(0, rows).reshape(*idx.shape, c)


def group(
    xyz: torch.Tensor,
    features: torch.Tensor | None,
    centres: torch.Tensor,
    neighbour_idx: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Local neighbourhoods around centres, in centre-relative coordinates.

    xyz: (B, N, 3); features: (B, N, C) or None; centres: (B, S) long indices into xyz
    or (B, S, 3) centre coordinates; neighbour_idx: (B, S, k) long into xyz.
    Returns ``rel_xyz: (B, S, k, 3)`` = neighbour - centre and ``grouped: (B, S, k, C)``
    (None when features is None). Differentiable w.r.t. xyz and features.
    """
    check_points("group", "xyz", xyz)
    b, n, _ = xyz.shape
    if centres.dtype == torch.long:
        _check_index("group", "centres", centres, n, b, (2,))
        centre_xyz = gather(xyz, centres)
    else:
        centre_xyz = check_points("group", "centres", centres)
        check_same_batch("group", ("xyz", "centres"), xyz, centre_xyz)
    _check_index("group", "neighbour_idx", neighbour_idx, n, b, (3,))
    if neighbour_idx.shape[1] != centre_xyz.shape[1]:
        raise InputError(
            f"group: neighbour_idx has {neighbour_idx.shape[1]} centres, "
            f"expected {centre_xyz.shape[1]} (shape (B, S, k))"
        )
    rel = gather(xyz, neighbour_idx) - centre_xyz.unsqueeze(2)
    if features is None:
        return rel, None
    if features.ndim != 3 or features.shape[:2] != xyz.shape[:2]:
        raise InputError(
            f"group: features must have shape (B, N, C) = ({b}, {n}, C), "
            f"got {tuple(features.shape)}"
        )
    return rel, gather(features, neighbour_idx)


def interpolate(
    query_xyz: torch.Tensor,
    ref_xyz: torch.Tensor,
    ref_features: torch.Tensor,
    k: int = 3,
    *,
    eps: float = 1e-8,
    impl: str = "auto",
) -> torch.Tensor:
    """Inverse-distance weighted k-NN interpolation (PointNet++ feature propagation).

    query_xyz: (B, S, 3), ref_xyz: (B, N, 3), ref_features: (B, N, C). Returns (B, S, C):
    sum_j w_j f_j over the k nearest refs with w_j = (1 / (d_j + eps)) / sum_i 1 / (d_i + eps),
    d the Euclidean distance. Differentiable w.r.t. ref_features (weights are constants).
    Small clouds: if N < k, the N available points are used (documented adaptation).
    """
    check_points("interpolate", "query_xyz", query_xyz)
    check_points("interpolate", "ref_xyz", ref_xyz)
    check_same_batch(
        "interpolate", ("query_xyz", "ref_xyz", "ref_features"), query_xyz, ref_xyz, ref_features
    )
    if ref_features.ndim != 3 or ref_features.shape[1] != ref_xyz.shape[1]:
        raise InputError(
            f"interpolate: ref_features must have shape (B, N, C) with "
            f"N = {ref_xyz.shape[1]}, got {tuple(ref_features.shape)}"
        )
    if ref_xyz.shape[1] == 0:
        raise InputError("interpolate: ref_xyz has no points (expected N >= 1)")
    k = min(k, ref_xyz.shape[1])
    with torch.no_grad():
        dist2, idx = knn(query_xyz.detach(), ref_xyz.detach(), k, impl=impl)
        w = 1.0 / (dist2.clamp_min(0).sqrt() + eps)
        w = (w / w.sum(-1, keepdim=True)).to(ref_features.dtype)
    # one neighbour at a time: peak memory (B, S, C), never (B, S, k, C)
    out = w[..., 0:1] * gather(ref_features, idx[..., 0])
    for j in range(1, k):
        out = out + w[..., j : j + 1] * gather(ref_features, idx[..., j])
    return out


class _CompiledMaxPool(torch.autograd.Function):
    """``x.max(dim).values`` with the forward by :func:`rcvbench.ops.compiled.max_rows` (the
    same values and indices) and ``torch.max``'s backward: the gradient scattered to the
    index of each maximum."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, dim: int) -> torch.Tensor:
        from rcvbench.ops import compiled  # numba's import: on the first call

        groups, k = x.shape[:dim].numel(), x.shape[dim]
        values, index = compiled.max_rows(x.detach().reshape(groups, k, -1).numpy())
        out_shape = x.shape[:dim] + x.shape[dim + 1 :]
        index = torch.from_numpy(index).reshape(out_shape)
        ctx.save_for_backward(index)
        ctx.dim, ctx.shape = dim, x.shape
        return torch.from_numpy(values).reshape(out_shape)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: torch.Tensor):
        (index,) = ctx.saved_tensors
        dim = ctx.dim
        grad_x = grad.new_zeros(ctx.shape).scatter_(dim, index.unsqueeze(dim), grad.unsqueeze(dim))
        return grad_x, None


def max_pool(x: torch.Tensor, dim: int = 2) -> torch.Tensor:
    """Max over the neighbour axis ``dim`` of grouped features, e.g. (B, S, k, C) -> (B, S, C).

    The values of ``x.amax(dim)``; the gradient goes to one maximum of each group
    (``torch.max``'s backward, a scatter) where ``amax`` masks every element and splits it
    among ties: 2-3x cheaper for the backward on CPU at the backends' sizes. With no exact
    ties the gradients are identical; a tied group (repeated points, e.g. ball-query padding,
    or equal values by chance) receives the same total either way, on one element. On CPU in
    float32, where numba is installed (``rcvbench.ops.dispatch``), the forward is one
    compiled pass (:func:`rcvbench.ops.compiled.max_rows`; torch's max with indices over a
    middle axis is ~8x slower); values and gradients are ``torch.max``'s, bit for bit.
    """
    dim = dim % x.ndim
    if dispatch.compiled() and x.device.type == "cpu" and x.dtype == torch.float32 and x.numel():
        return _CompiledMaxPool.apply(x, dim)
    return x.max(dim=dim).values
