"""Farthest point sampling (FPS): the centres of every set-abstraction / transition-down layer.

``fps`` dispatches by device: on CPU one compiled loop (:mod:`rcvbench.ops.compiled`, numba;
where numba is not installed a NumPy loop over the S samples with in-place vectorised
distance updates), on CUDA the same loop in torch (it stays on the device, no host syncs).
``fps_reference`` is the plain torch loop the tests compare against. All of them compute
squared distances by direct differences in float32 in the same order, so they pick the same
indices; ties go to the lowest index (first maximum).
"""

from __future__ import annotations

import numpy as np
import torch

from rcvbench.errors import InputError
from rcvbench.ops import cache, dispatch
from rcvbench.ops._checks import check_count, check_impl, check_points

IMPLS = ("auto", "compiled", "numpy", "torch")


def _start_indices(
    op: str, start: int | None, b: int, n: int, generator: torch.Generator | None
) -> torch.Tensor:
    """(B,) long start index per batch element: ``start`` for all, or random if None."""
    if start is None:
        return torch.randint(n, (b,), generator=generator)
    if not isinstance(start, int) or isinstance(start, bool) or not 0 <= start < n:
        raise InputError(f"{op}: start = {start!r} must be an int in [0, {n}) or None")
    return torch.full((b,), start, dtype=torch.long)


def fps(
    xyz: torch.Tensor,
    n_samples: int,
    start: int | None = 0,
    *,
    impl: str = "auto",
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Farthest point sampling.

    xyz: (B, N, 3). Returns idx: (B, S) long with S = ``n_samples``; ``idx[:, 0]`` is ``start``
    (or, if ``start`` is None, a random index drawn from ``generator``), and each next index is
    the point farthest from those already chosen (ties: lowest index). No gradient.
    ``impl``: ``"auto"`` (compiled on CPU where numba is installed, else NumPy; torch on
    CUDA), ``"compiled"``, ``"numpy"`` or ``"torch"``.
    """
    check_points("fps", "xyz", xyz)
    b, n, _ = xyz.shape
    check_count("fps", "n_samples", n_samples, n, "xyz")
    check_impl("fps", impl, IMPLS)
    starts = _start_indices("fps", start, b, n, generator)
    dispatch.check_impl("fps", impl)
    if impl == "auto" and xyz.device.type == "cpu":
        impl = "compiled" if dispatch.compiled() else "numpy"
    elif impl == "auto":
        impl = "torch"

    def compute(x: torch.Tensor) -> tuple[torch.Tensor]:
        s = starts[: x.shape[0]]  # a fixed start, the same for every element
        if impl == "torch":
            return (_fps_torch(x, n_samples, s.to(x.device)),)
        pts = x.detach().to("cpu", torch.float32).numpy()
        if impl == "compiled":
            from rcvbench.ops import compiled  # numba's import: on the first call

            return (torch.from_numpy(compiled.fps(pts, n_samples, s.numpy())).to(x.device),)
        return (torch.from_numpy(_fps_numpy(pts, n_samples, s.numpy())).to(x.device),)

    if start is None:  # random starts: nothing to reuse
        return compute(xyz)[0]
    return cache.batched("fps", (n_samples, start, impl), (xyz,), compute)[0]


def fps_reference(
    xyz: torch.Tensor,
    n_samples: int,
    start: int | None = 0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """The pure torch FPS loop (any device): same contract as :func:`fps`."""
    return fps(xyz, n_samples, start, impl="torch", generator=generator)


@torch.no_grad()
def _fps_torch(xyz: torch.Tensor, s: int, starts: torch.Tensor) -> torch.Tensor:
    b, n, _ = xyz.shape
    xyz = xyz.detach().float()
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    rows = torch.arange(b, device=xyz.device)
    min_d2 = torch.full((b, n), float("inf"), device=xyz.device)
    idx = torch.empty((b, s), dtype=torch.long, device=xyz.device)
    cur = starts
    for i in range(s):
        idx[:, i] = cur
        p = xyz[rows, cur]  # (B, 3)
        dx, dy, dz = x - p[:, 0:1], y - p[:, 1:2], z - p[:, 2:3]
        d2 = dx * dx + dy * dy + dz * dz
        min_d2 = torch.minimum(min_d2, d2)
        cur = min_d2.argmax(dim=1)
    return idx


def _fps_numpy(xyz: np.ndarray, s: int, starts: np.ndarray) -> np.ndarray:
    """xyz: (B, N, 3) float32 -> (B, S) int64; in-place updates keep each step to ~10 passes."""
    b, n, _ = xyz.shape
    x, y, z = (np.ascontiguousarray(xyz[..., c]) for c in range(3))  # (B, N) each
    rows = np.arange(b)
    min_d2 = np.full((b, n), np.inf, dtype=np.float32)
    d2 = np.empty((b, n), dtype=np.float32)
    tmp = np.empty((b, n), dtype=np.float32)
    idx = np.empty((b, s), dtype=np.int64)
    cur = starts.astype(np.int64)
    for i in range(s):
        idx[:, i] = cur
        np.subtract(x, x[rows, cur][:, None], out=d2)
        np.multiply(d2, d2, out=d2)
        np.subtract(y, y[rows, cur][:, None], out=tmp)
        np.multiply(tmp, tmp, out=tmp)
        np.add(d2, tmp, out=d2)
        np.subtract(z, z[rows, cur][:, None], out=tmp)
        np.multiply(tmp, tmp, out=tmp)
        np.add(d2, tmp, out=d2)
        np.minimum(min_d2, d2, out=min_d2)
        cur = min_d2.argmax(axis=1)
    return idx
