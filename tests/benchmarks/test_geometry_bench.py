"""Geometry core timings (issue 3): voting fast vs oracle, Horn fit, ICP, ADD-S.

Run with ``nox -s bench`` (or ``pytest tests/benchmarks/test_geometry_bench.py
--benchmark-only``). Voting at the issue's sizes: M = 1024 voters, radii 50-250 mm,
rho = 5 mm, one keypoint; the oracle runs one round (it takes many seconds) and records
the speed-up of the fast path measured in the same session in ``extra_info``.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from rcvbench import metrics, pose, voting

_TIMES: dict[str, float] = {}


def _voting_case(noise: float = 0.002, m: int = 1024, seed: int = 0):
    """Voters on a 10 cm sphere, keypoint 15 cm from its centre: radii span 50-250 mm."""
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(m, 3, generator=g)
    centre = torch.tensor([0.0, 0.0, 0.8])
    voters = centre + 0.1 * d / d.norm(dim=1, keepdim=True)
    keypoint = centre + torch.tensor([0.15, 0.0, 0.0])
    radii = (voters - keypoint).norm(dim=1) + noise * torch.randn(m, generator=g)
    return voters, radii.clamp(min=0)[:, None], keypoint


@pytest.mark.parametrize("noise", [0.0, 0.002, 0.005], ids=["noise0mm", "noise2mm", "noise5mm"])
@pytest.mark.parametrize("shell", voting.SHELLS)
def test_bench_vote_fast(benchmark, shell, noise, threads):
    voters, radii, keypoint = _voting_case(noise)
    res = benchmark(voting.vote, voters, radii, 0.005, shell=shell)
    assert float((res.keypoints[0] - keypoint).norm()) < 0.005
    if benchmark.stats is not None:  # None under --benchmark-disable
        _TIMES[f"fast-{shell}-{noise}-{threads}"] = benchmark.stats.stats.min
    benchmark.extra_info["peak_count"] = int(res.counts[0])


def test_bench_vote_accumulators(benchmark, threads):
    voters, radii, _ = _voting_case()
    res = benchmark.pedantic(
        voting.vote, (voters, radii, 0.005), {"return_accumulators": True}, rounds=3
    )
    benchmark.extra_info["voxels"] = int(np.prod(res.shape))


def test_bench_vote_oracle(benchmark):
    """One round (tens of seconds); speed-ups against the fast runs of this session."""
    voters, radii, _ = _voting_case(0.002)
    res = benchmark.pedantic(voting.vote_bruteforce, (voters, radii, 0.005), rounds=1)
    fast = voting.vote(voters, radii, 0.005)
    assert torch.equal(res.counts, fast.counts) and torch.equal(res.peaks, fast.peaks)
    for key, t in _TIMES.items():
        if key.startswith("fast-default-0.002"):
            benchmark.extra_info[f"speedup_vs_{key}"] = benchmark.stats.stats.min / t


def test_bench_fit_rigid(benchmark):
    rng = np.random.default_rng(0)
    R = Rotation.random(random_state=rng).as_matrix()
    src = rng.normal(0, 0.1, (3, 3))
    dst = src @ R.T + np.array([0.0, 0.0, 0.8])
    R_fit, _ = benchmark(pose.fit_rigid, src, dst)
    np.testing.assert_allclose(R_fit, R, atol=1e-9)


@pytest.mark.parametrize("mode", pose.ICP_MODES)
def test_bench_icp(benchmark, mode):
    rng = np.random.default_rng(1)
    model = rng.normal(0, 1, (2000, 3)) * np.array([0.05, 0.03, 0.02])
    R_gt = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix()
    t_gt = np.array([0.0, 0.0, 0.8])
    scene = np.concatenate([model, model]) @ R_gt.T + t_gt + rng.normal(0, 0.001, (4000, 3))
    R0 = Rotation.from_euler("z", 3, degrees=True).as_matrix() @ R_gt
    res = benchmark(pose.icp, model, scene, R0, t_gt + 0.003, 0.15, mode=mode)
    assert res.fitness > 0.5


def test_bench_adds(benchmark):
    rng = np.random.default_rng(2)
    pts = rng.normal(0, 0.05, (2000, 3))
    R = Rotation.random(random_state=rng).as_matrix()
    err = benchmark(metrics.adds, R, np.zeros(3), np.eye(3), np.zeros(3), pts)
    assert err >= 0.0
