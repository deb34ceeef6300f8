"""Point ops on CPU at the backends' sizes: fast paths (compiled / KD-tree / NumPy / Open3D) vs
the pure torch reference. Points lie on a surface at 0.6-1.5 m depth, like a sampled depth frame.

``test_cache_*``: the same calls through ``rcvbench.ops.cache`` at the training batch of the
smoke preset (8 clouds of 2048 points), every element a hit, against computing them.

Run with ``nox -s bench`` or ``pytest tests/benchmarks/test_ops_bench.py --benchmark-only``.
The brute-force references at N = 2^15 take seconds per call, so they run a single round.
"""

from __future__ import annotations

import pytest
import torch

from rcvbench.ops import ball_query, cache, estimate_normals, fpfh, fps, gather, knn


@pytest.fixture(autouse=True)
def no_cache():
    """The op benchmarks time the computations (``test_cache`` below times the cache)."""
    with cache.disabled():
        yield


def surface(n: int, seed: int = 0) -> torch.Tensor:
    """(1, n, 3): a tilted plane (0.6 m wide, 0.8-1.4 m deep) with a 10 cm bump."""
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, 2, generator=g) * 0.6 - 0.3
    bump = 0.1 * torch.exp(-(xy**2).sum(-1) / 0.01)
    z = 1.1 + xy[:, 1] - bump + 0.002 * torch.randn(n, generator=g)
    return torch.cat([xy, z[:, None]], dim=1)[None]


@pytest.fixture(scope="module")
def clouds():
    return {n: surface(n) for n in (4096, 2**15)}


def _rounds(impl: str, n: int) -> int:
    return 1 if impl == "torch" and n == 2**15 else 3


@pytest.mark.benchmark(group="fps N=2^15 -> 1024")
@pytest.mark.parametrize("impl", ["compiled", "numpy", "torch"])
def test_fps(benchmark, clouds, impl):
    x = clouds[2**15]
    idx = benchmark.pedantic(fps, (x, 1024), {"impl": impl}, rounds=3, iterations=1)
    assert idx.shape == (1, 1024)


@pytest.mark.benchmark(group="knn S=N")
@pytest.mark.parametrize("n", [4096, 2**15])
@pytest.mark.parametrize("k", [16, 20])
@pytest.mark.parametrize("impl", ["kdtree", "torch"])
def test_knn(benchmark, clouds, impl, k, n):
    x = clouds[n]
    rounds = _rounds(impl, n)
    _, idx = benchmark.pedantic(knn, (x, x, k), {"impl": impl}, rounds=rounds, iterations=1)
    assert idx.shape == (1, n, k)


@pytest.mark.benchmark(group="ball_query 1024 centres in N=2^15, r=5cm, k=32")
@pytest.mark.parametrize("impl", ["compiled", "kdtree", "torch"])
def test_ball_query(benchmark, clouds, impl):
    x = clouds[2**15]
    centres = gather(x, fps(x, 1024))
    idx = benchmark.pedantic(
        ball_query, (centres, x, 0.05, 32), {"impl": impl}, rounds=3, iterations=1
    )
    assert idx.shape == (1, 1024, 32)


def voter_batch(b: int = 16, m: int = 128) -> torch.Tensor:
    """(b, m, 3): ED_M's input, M voters of one object in object radii (a unit ball)."""
    g = torch.Generator().manual_seed(1)
    v = torch.randn(b, m, 3, generator=g)
    return v / v.norm(dim=-1, keepdim=True).clamp(min=1) * torch.rand(b, m, 1, generator=g)


@pytest.mark.benchmark(group="ED_M searches: batch 16 of M=128 voters (ball r=0.3 k=16, 3-NN)")
@pytest.mark.parametrize("op", ["ball_query", "knn"])
@pytest.mark.parametrize("impl", ["auto", "kdtree", "torch"])
def test_small_searches(benchmark, op, impl):
    """What TORCH_BELOW chooses for ED_M's clouds ("auto") against both paths."""
    v = voter_batch()
    centres = gather(v, fps(v, 32))
    if op == "ball_query":
        call = lambda: ball_query(centres, v, 0.3, 16, impl=impl)  # noqa: E731
    else:
        call = lambda: knn(v, centres, 3, impl=impl)[1]  # noqa: E731
    idx = benchmark.pedantic(call, rounds=20, iterations=1, warmup_rounds=2)
    assert idx.shape[:2] == (16, 32 if op == "ball_query" else 128)


@pytest.mark.benchmark(group="normals k=16 N=2^15")
@pytest.mark.parametrize("impl", ["open3d", "kdtree", "torch"])
def test_normals(benchmark, clouds, impl):
    x = clouds[2**15]
    rounds = _rounds(impl, 2**15)
    n = benchmark.pedantic(estimate_normals, (x, 16), {"impl": impl}, rounds=rounds, iterations=1)
    assert n.shape == x.shape


@pytest.mark.benchmark(group="fpfh N=4096 r=5cm max_nn=100")
@pytest.mark.parametrize("impl", ["open3d", "kdtree", "torch"])
def test_fpfh(benchmark, clouds, impl):
    x = clouds[4096]
    n = estimate_normals(x, 16)
    f = benchmark.pedantic(fpfh, (x, n, 0.05, 100), {"impl": impl}, rounds=3, iterations=1)
    assert f.shape == (1, 4096, 33)


def _smoke_batch() -> tuple[torch.Tensor, torch.Tensor]:
    """(8, 2048, 3) surfaces normalised to [-1, 1] and their (8, 512, 3) FPS centres."""
    x = torch.cat([surface(2048, seed=s) for s in range(8)])
    x = (x - x.mean(1, keepdim=True)) / 0.3
    return x, gather(x, fps(x, 512))


CACHED_OPS = {
    "fps": lambda x, c: fps(x, 512),
    "ball_query": lambda x, c: ball_query(c, x, 0.2, 32),
    "knn": lambda x, c: knn(x, c, 3),
    "normals": lambda x, c: estimate_normals(x, 16),
}


@pytest.mark.parametrize("op", list(CACHED_OPS))
@pytest.mark.parametrize("mode", ["computed", "cached"])
def test_cache(benchmark, op, mode):
    benchmark.group = f"cache: {op}, batch 8, N=2048"
    x, centres = _smoke_batch()
    call = CACHED_OPS[op]
    with cache.switch(mode == "cached"):
        cache.clear()
        want = call(x, centres)
        got = benchmark.pedantic(call, (x, centres), rounds=5, iterations=1)
        hits = cache.stats()["hits"]
    assert hits == (5 * 8 if mode == "cached" else 0)
    for a, b in zip(
        want if isinstance(want, tuple) else (want,), got if isinstance(got, tuple) else (got,)
    ):
        assert torch.equal(a, b)


def _first_level_batch() -> tuple[torch.Tensor, torch.Tensor]:
    """(8, 4096, 3) surfaces normalised to [-1, 1] (the easy preset's ED_S input) and their
    (8, 1024, 3) FPS centres: PointNet++'s first level, what a cold training step computes."""
    x = torch.cat([surface(4096, seed=s) for s in range(8)])
    x = (x - x.mean(1, keepdim=True)) / 0.3
    return x, gather(x, fps(x, 1024))


FIRST_LEVEL_OPS = {
    "fps 4096 -> 1024": lambda x, c, impl: fps(x, 1024, impl=impl),
    "ball_query r=0.1 k=16": lambda x, c, impl: ball_query(c, x, 0.1, 16, impl=impl),
    "ball_query r=0.2 k=32": lambda x, c, impl: ball_query(c, x, 0.2, 32, impl=impl),
}


@pytest.mark.parametrize("op", list(FIRST_LEVEL_OPS))
@pytest.mark.parametrize("impl", ["compiled", "tree-or-numpy"])
def test_first_level(benchmark, op, impl):
    """The compiled kernels against the paths "auto" took before them (same results)."""
    benchmark.group = f"first level, batch 8, N=4096: {op}"
    x, centres = _first_level_batch()
    if impl != "compiled":
        impl = "numpy" if op.startswith("fps") else "kdtree"
    call = FIRST_LEVEL_OPS[op]
    want = call(x, centres, "compiled")
    got = benchmark.pedantic(call, (x, centres, impl), rounds=5, iterations=1, warmup_rounds=1)
    assert torch.equal(want, got)
