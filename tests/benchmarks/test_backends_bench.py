"""The six feature backends on CPU: forward and forward+backward, with parameters and peak memory.

Run with ``nox -s bench`` or
``pytest tests/benchmarks/test_backends_bench.py --benchmark-only``.

Cases (batch 1, ``in_channels = 0``, ``out_channels = 4``, a normalised depth-like surface):

- N = 4096 at sizes ``"ci"`` and ``"paper"``;
- N = 2^15 (the paper's N) at size ``"smoke"`` only. At ``"paper"`` size one pass at 2^15
  takes tens of seconds per backend on a 2-core CPU (forward 10-20 s, forward+backward
  20-40 s on the shared development machine), which is GPU work, not a CPU benchmark.

The whole file (36 cases, 3 timed rounds at N = 4096, 1 at 2^15, plus one profiled warm-up
pass each) took about 10 minutes on the shared, loaded 2-core development machine.

``forward`` is eval mode under ``torch.no_grad``; ``forward_backward`` is train mode, the
mean squared output backpropagated to every parameter. ``benchmark.extra_info`` holds the
parameter count (ours and the paper's) and ``peak_tensor_mib``: the peak of live torch tensor
memory during one pass, from ``torch.profiler`` memory events at operator granularity
(buffers NumPy / SciPy / Open3D allocate inside coordinate-only ops are not torch tensors
and are not counted); ``process_max_rss_mib`` is the process-wide peak RSS so far (context
only: it never goes down).

The coordinate cache (``rcvbench.ops.cache``) is off here: every pass computes its FPS,
neighbours, normals and meshes, as inference on a new frame does (training steps with a warm
cache are in ``test_train_bench.py``).
"""

from __future__ import annotations

import resource

import pytest
import torch
from torch.profiler import ProfilerActivity, profile

from rcvbench.backends import PAPER_PARAMS, REGISTRY, build_backend, count_parameters
from rcvbench.ops import cache

CASES = [("ci", 4096), ("paper", 4096), ("smoke", 2**15)]
MODES = ["forward", "forward_backward"]


def depth_surface(n: int, seed: int = 0) -> torch.Tensor:
    """(1, n, 3) in [-1, 1]^3: a wavy plane seen from +z with a raised box on it."""
    g = torch.Generator().manual_seed(seed)
    uv = torch.rand(n, 2, generator=g) * 2 - 1
    z = 0.3 * torch.sin(2 * uv[:, 0]) * torch.cos(3 * uv[:, 1])
    box = (uv[:, 0].abs() < 0.3) & (uv[:, 1].abs() < 0.3)
    z = torch.where(box, z - 0.4, z) + 0.005 * torch.randn(n, generator=g)
    return torch.cat([uv, z[:, None]], dim=1)[None]


@pytest.fixture(autouse=True)
def no_cache():
    with cache.disabled():
        yield


def peak_tensor_bytes(fn) -> int:
    """Peak live torch tensor bytes while ``fn()`` runs (torch.profiler, op granularity)."""
    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        fn()
    # Allocations inside an op are attributed to it (self memory, net of its own frees);
    # frees outside any op are separate "[memory]" events. Their running sum is the live set.
    events = sorted((e.time_range.start, e.self_cpu_memory_usage) for e in prof.events())
    live = peak = 0
    for _, delta in events:
        live += delta
        peak = max(peak, live)
    return peak


def _pass(model: torch.nn.Module, xyz: torch.Tensor, mode: str):
    if mode == "forward":
        model.eval()

        def run():
            with torch.no_grad():
                return model(xyz)

    else:
        model.train()

        def run():
            model.zero_grad(set_to_none=True)
            out = model(xyz)
            out.square().mean().backward()
            return out

    return run


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize(("size", "n_points"), CASES, ids=[f"{s}-N{n}" for s, n in CASES])
@pytest.mark.parametrize("name", list(REGISTRY))
def test_backend(benchmark, name, size, n_points, mode):
    benchmark.group = f"backends {mode} size={size} N={n_points}"
    torch.manual_seed(0)
    model = build_backend(name, 0, 4, size)
    xyz = depth_surface(n_points)
    run = _pass(model, xyz, mode)
    peak = peak_tensor_bytes(run)  # doubles as the warm-up pass
    benchmark.extra_info.update(
        backend=name,
        size=size,
        n_points=n_points,
        mode=mode,
        threads=torch.get_num_threads(),
        parameters=count_parameters(model),
        paper_parameters=int(PAPER_PARAMS[name]),
        peak_tensor_mib=round(peak / 2**20, 1),
        process_max_rss_mib=round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    )
    rounds = 1 if n_points > 4096 else 3
    out = benchmark.pedantic(run, rounds=rounds, iterations=1)
    assert out.shape == (1, n_points, 4)
    assert torch.isfinite(out).all()
