"""Input checks shared by the ops: clear :class:`InputError` messages instead of index errors."""

from __future__ import annotations

import torch

from rcvbench.errors import InputError


def check_points(
    op: str, name: str, x: object, dim: int | None = 3, finite: bool = True
) -> torch.Tensor:
    """``x`` must be a floating tensor of shape (B, N, dim) (any dim if None), all finite."""
    want = f"(B, N, {dim if dim is not None else 'D'})"
    if not isinstance(x, torch.Tensor):
        raise InputError(
            f"{op}: {name} must be a torch.Tensor of shape {want}, got {type(x).__name__}"
        )
    if x.ndim != 3 or (dim is not None and x.shape[-1] != dim) or x.shape[-1] == 0:
        raise InputError(f"{op}: {name} must have shape {want}, got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise InputError(f"{op}: {name} must be a floating tensor, got {x.dtype}")
    # one reduction: a sum is finite iff every entry is (a full check confirms an overflow)
    if (
        finite
        and x.numel()
        and not bool(torch.isfinite(x.sum()))
        and not bool(torch.isfinite(x).all())
    ):
        raise InputError(f"{op}: {name} contains NaN or infinite coordinates")
    return x


def check_same_batch(op: str, names: tuple[str, ...], *xs: torch.Tensor) -> None:
    """Every tensor has the same batch size and device."""
    b, dev = xs[0].shape[0], xs[0].device
    for name, x in zip(names, xs):
        if x.shape[0] != b:
            raise InputError(
                f"{op}: {name} has batch size {x.shape[0]}, expected {b} "
                f"(the batch size of {names[0]})"
            )
        if x.device != dev:
            raise InputError(f"{op}: {name} is on {x.device}, expected {dev}")


def check_count(op: str, name: str, value: int, n: int, what: str) -> None:
    """``1 <= value <= n`` for a sample/neighbour count against the available points."""
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise InputError(f"{op}: {name} = {value!r} must be a positive int")
    if value > n:
        raise InputError(
            f"{op}: {name} = {value} exceeds the {n} points of {what} (expected {name} <= N)"
        )


def check_impl(op: str, impl: str, choices: tuple[str, ...]) -> str:
    if impl not in choices:
        raise InputError(f"{op}: impl = {impl!r} is not one of {', '.join(choices)}")
    return impl
