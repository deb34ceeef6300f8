"""The feature backends on this CPU: parameter counts beside the paper's, and the median
forward time of each (what ``rcvbench backends`` prints).

Every backend is timed on the same input, a fixed 2.5-D depth-like surface
(:func:`depth_like_cloud`), in eval mode without gradients, batch 1, after one untimed
warm-up pass (:func:`time_forward_ms`).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Iterator, Sequence

import torch
from torch import nn

from rcvbench.backends import PAPER_PARAMS, build_backend, count_parameters


def depth_like_cloud(n_points: int) -> torch.Tensor:
    """A fixed 2.5-D depth-like surface in [-1, 1]^3 (a wavy plane, a raised disc on it):
    xyz (1, N, 3), seed 0."""
    gen = torch.Generator().manual_seed(0)
    uv = torch.rand(n_points, 2, generator=gen) * 2 - 1
    z = 0.3 * torch.sin(2 * uv[:, :1]) * torch.cos(3 * uv[:, 1:])
    z = z + 0.2 * (uv.norm(dim=1, keepdim=True) < 0.4)
    return torch.cat([uv, z], dim=1)[None]


def time_forward_ms(model: nn.Module, xyz: torch.Tensor, repeats: int) -> float:
    """Median wall time of ``repeats`` forward passes of ``model`` on ``xyz`` (B, N, 3),
    without gradients, after one untimed warm-up."""
    times = []
    with torch.no_grad():
        model(xyz)
        for _ in range(repeats):
            start = time.perf_counter()
            model(xyz)
            times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def forward_table(
    names: Sequence[str],
    size: str,
    n_points: int,
    repeats: int,
    out_channels: int,
    threads: int | None = None,
) -> Iterator[str]:
    """The lines of the table, each as soon as it is known: a heading, then one row per
    backend (name, parameters, the paper's, their ratio, forward ms).

    threads: torch intra-op threads for the timing (None: torch's); set for the process,
    as ``rcvbench backends --threads`` asks.
    """
    if threads:
        torch.set_num_threads(threads)
    xyz = depth_like_cloud(n_points)
    yield (
        f"size {size}, N = {n_points}, batch 1, eval mode, CPU, "
        f"{torch.get_num_threads()} torch threads, median of {repeats}"
    )
    header = f"{'backend':<18} {'params':>11} {'paper':>7} {'ratio':>6} {'forward ms':>11}"
    yield header
    yield "-" * len(header)
    for name in names:
        torch.manual_seed(0)
        model = build_backend(name, 0, out_channels, size).eval()
        params = count_parameters(model)
        paper = PAPER_PARAMS[name]
        ms = time_forward_ms(model, xyz, repeats)
        yield f"{name:<18} {params:>11,} {paper / 1e6:>6.1f}M {params / paper:>6.2f} {ms:>11.1f}"


__all__ = ["depth_like_cloud", "time_forward_ms", "forward_table"]
