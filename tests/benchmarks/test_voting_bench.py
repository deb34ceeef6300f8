"""Radial voting on realistic inputs (issue 19): one-sided voters, noisy radii, outliers.

Run with ``pytest tests/benchmarks/test_voting_bench.py --benchmark-only``. A depth camera
sees one side of an object, so the voters are the camera-facing half of a ~0.2 m object at
0.85 m (M = 1024), K = 3 keypoints 0.15-0.3 m from its centre, rho = 5 mm; the radii are
exact, or carry Gaussian noise (sigma 5, 20, 50 mm), each also with 10 % outlier voters
(tests/voting_cases.py). Each case runs with each peak search (``compiled``: numba, what
``vote`` takes on CPU; ``torch``: what it takes on CUDA or without numba) at 1 and 2 torch
threads (the caller's setting; voting itself runs on one, see rcvbench.voting).
``extra_info`` holds the peak counts and each case's time over the exact case's with the
same search and thread count, measured in this session.
"""

from __future__ import annotations

import pytest
import torch
from voting_cases import CASES, one_sided_case

from rcvbench import voting
from rcvbench.voting import api

_EXACT: dict[tuple[str, int], float] = {}  # (search, threads) -> min seconds of the exact case


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("search", ["compiled", "torch"])
def test_bench_vote_one_sided(benchmark, monkeypatch, search, name, threads):
    if search == "compiled" and not api.HAS_NUMBA:
        pytest.skip("the compiled search needs numba (a dependency of rcvbench)")
    monkeypatch.setattr(api, "_SEARCH", search)
    sigma, outliers = CASES[name]
    voters, radii, keypoints = one_sided_case(sigma=sigma, outliers=outliers)
    voting.vote(voters, radii, 0.005)  # the compiled kernels load once per process
    rounds = 5 if sigma <= 0.005 or search == "compiled" else 2
    res = benchmark.pedantic(voting.vote, (voters, radii, 0.005), rounds=rounds, iterations=1)
    assert res.keypoints.shape == (3, 3) and bool(torch.isfinite(res.keypoints).all())
    if name == "exact":
        assert float((res.keypoints - keypoints).norm(dim=1).max()) < 0.005
    benchmark.extra_info["peak_counts"] = res.counts.tolist()
    if benchmark.stats is None:  # --benchmark-disable: ran once, nothing timed
        return
    if name == "exact":
        _EXACT[search, threads] = benchmark.stats.stats.min
    if (search, threads) in _EXACT:
        benchmark.extra_info["vs_exact"] = benchmark.stats.stats.min / _EXACT[search, threads]
