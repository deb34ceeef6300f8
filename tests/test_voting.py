"""Radial voting: the fast paths give the oracle's counts, keypoints come back, bad input fails."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from voting_cases import CASES, one_sided_case  # tests/ is on sys.path (rootdir conftest)

from rcvbench import voting
from rcvbench.errors import InputError
from rcvbench.voting import accumulators, api, search
from rcvbench.voting import grid as grid_module

SEARCHES = ("torch", "compiled")


def _pin_search(monkeypatch, kind: str) -> None:
    """Make vote() use one peak search (the compiled one needs numba: skip without it)."""
    if kind == "compiled" and not api.HAS_NUMBA:
        pytest.skip("the compiled search needs numba (a dependency of rcvbench)")
    monkeypatch.setattr(api, "_SEARCH", kind)


@pytest.fixture(params=SEARCHES)
def each_search(request, monkeypatch):
    """Run the test once with each peak search."""
    _pin_search(monkeypatch, request.param)
    return request.param


@pytest.fixture
def torch_search(monkeypatch):
    """The test checks the torch search's own internals."""
    _pin_search(monkeypatch, "torch")


def _random_case(seed: int, m_max: int = 30, k: int = 2):
    """Small random voter sets: grids of ~30^3 voxels at rho = 4 mm keep the oracle quick."""
    g = torch.Generator().manual_seed(seed)
    m = int(torch.randint(1, m_max, (1,), generator=g))
    voters = torch.rand(m, 3, generator=g) * 0.04 - 0.02
    radii = torch.rand(m, k, generator=g) * 0.03
    return voters, radii


def _sphere_voters(m: int, seed: int, noise: float, centre=(0.0, 0.0, 0.5), keypoint_offset=0.06):
    """Voters on a sphere of radius 3 cm; radii to a keypoint 6 cm from its centre (+ noise)."""
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(m, 3, generator=g)
    voters = torch.tensor(centre) + 0.03 * d / d.norm(dim=1, keepdim=True)
    keypoint = torch.tensor(centre) + torch.tensor([keypoint_offset, 0.01, -0.02])
    radii = (voters - keypoint).norm(dim=1) + noise * torch.randn(m, generator=g)
    return voters, radii.clamp(min=0)[:, None], keypoint


@pytest.mark.parametrize("shell", voting.SHELLS)
@pytest.mark.parametrize("seed", range(3))
def test_fast_accumulator_matches_oracle(shell, seed):
    voters, radii = _random_case(seed)
    fast = voting.vote(voters, radii, 0.004, shell=shell, return_accumulators=True)
    oracle = voting.vote_bruteforce(voters, radii, 0.004, shell=shell, return_accumulators=True)
    assert fast.shape == oracle.shape
    for a, b in zip(fast.accumulators, oracle.accumulators):
        assert a.dtype == torch.int32 and a.shape == fast.shape
        assert torch.equal(a, b)
    assert int(oracle.accumulators[0].sum()) > 0  # the comparison is not vacuous
    assert torch.equal(fast.counts, oracle.counts)
    assert torch.equal(fast.keypoints, oracle.keypoints)


@pytest.mark.parametrize("shell", voting.SHELLS)
@pytest.mark.parametrize("seed", range(4, 8))
def test_peak_search_matches_oracle(each_search, shell, seed):
    voters, radii = _random_case(seed, m_max=60, k=2)
    fast = voting.vote(voters, radii, 0.004, shell=shell)
    oracle = voting.vote_bruteforce(voters, radii, 0.004, shell=shell, return_accumulators=True)
    assert fast.accumulators is None
    assert torch.equal(fast.counts, oracle.counts)
    assert torch.equal(fast.peaks, oracle.peaks)
    assert torch.equal(fast.keypoints, oracle.keypoints)
    for acc, count in zip(oracle.accumulators, oracle.counts):
        assert int(acc.max()) == int(count)


@pytest.mark.parametrize("bound", ["no-probe", "dive"])
def test_peak_search_exact_from_any_first_bound(monkeypatch, torch_search, bound):
    # The search must stay exact whatever its first lower bound: none at all, or the
    # greedy dives forced at the first level.
    if bound == "no-probe":
        monkeypatch.setattr(search, "_probe", lambda grid, k: (0, 0))
    else:
        monkeypatch.setattr(search, "_DIVE_ABOVE", 0)
    for seed in (20, 21):
        voters, radii = _random_case(seed, m_max=50, k=2)
        fast = voting.vote(voters, radii, 0.004, shell="default" if seed % 2 else "reference")
        oracle = voting.vote_bruteforce(
            voters, radii, 0.004, shell="default" if seed % 2 else "reference"
        )
        assert torch.equal(fast.counts, oracle.counts)
        assert torch.equal(fast.peaks, oracle.peaks)


def _small_one_sided(name: str, seed: int = 0, rho: float = 0.005):
    """The benchmark's variant `name` at a size the oracle handles: 60 voters on a 6 cm
    object, keypoints 4-8 cm away, noise in voxels as in the benchmark (20 mm = 4 rho)."""
    sigma, outliers = CASES[name]
    voters, radii, _ = one_sided_case(
        m=60,
        k=2,
        sigma=sigma,
        outliers=outliers,
        seed=seed,
        size=0.06,
        keypoint_range=(0.04, 0.08),
    )
    return voters, radii


@pytest.mark.parametrize("name", list(CASES))
def test_peak_search_matches_oracle_on_noisy_one_sided_voters(monkeypatch, torch_search, name):
    # Voters on one side (what a depth camera sees) with noisy radii and outliers: weak
    # peaks. Once as the search runs at this size, once with slab bounds at every level.
    voters, radii = _small_one_sided(name, seed=len(name))
    oracle = voting.vote_bruteforce(voters, radii, 0.005)
    slabs = []
    real_slab = search._slab_prune
    monkeypatch.setattr(search, "_slab_prune", lambda *a: slabs.append(1) or real_slab(*a))
    for forced in (False, True):
        if forced:
            monkeypatch.setattr(search, "_SLAB_ABOVE", 0)
            monkeypatch.setattr(search, "_SLAB_UP_TO", 1 << 20)
        fast = voting.vote(voters, radii, 0.005)
        assert torch.equal(fast.counts, oracle.counts)
        assert torch.equal(fast.peaks, oracle.peaks)
        assert torch.equal(fast.keypoints, oracle.keypoints)
    assert slabs  # the forced run did use slab bounds


@pytest.mark.parametrize("budget", ["nothing", "a few levels"])
@pytest.mark.parametrize("name", ["sigma20mm+out10", "exact+out10"])
def test_search_over_its_budget_falls_back_to_the_exact_accumulator(
    monkeypatch, torch_search, budget, name
):
    voters, radii = _small_one_sided(name, seed=3)
    oracle = voting.vote_bruteforce(voters, radii, 0.005)
    fallbacks = []
    real_peak = search._shell_peak
    monkeypatch.setattr(search, "_shell_peak", lambda *a: fallbacks.append(1) or real_peak(*a))
    allowed = 0.0 if budget == "nothing" else 5.0 * voters.shape[0]
    monkeypatch.setattr(search, "_search_budget", lambda grid: allowed)
    monkeypatch.setattr(accumulators, "_SLAB_VOXELS", 50_000)  # the fallback works slab by slab
    fast = voting.vote(voters, radii, 0.005)
    assert len(fallbacks) == 2  # both keypoints
    assert torch.equal(fast.counts, oracle.counts)
    assert torch.equal(fast.peaks, oracle.peaks)
    assert torch.equal(fast.keypoints, oracle.keypoints)


def test_search_work_stays_within_its_budget(monkeypatch):
    # Pair visits (every split and slab bound, dives included) stop at the budget, give
    # or take the last dive; a budget below what the search needs ends it early.
    voters, radii = _small_one_sided("sigma50mm+out10", seed=4)
    visits, dives = [], []
    real_split, real_slab, real_dive = search._split, search._slab_prune, search._dive_from

    def split(grid, boxes, kp, size, pairs):
        visits.append(pairs.box.shape[0] + 8 * boxes.shape[0])
        return real_split(grid, boxes, kp, size, pairs)

    def slab(boxes, size, pairs, centroid, best):
        visits.append(pairs.box.shape[0])
        return real_slab(boxes, size, pairs, centroid, best)

    def dive(*args):
        before = sum(visits)
        found = real_dive(*args)
        dives.append(sum(visits) - before)
        return found

    monkeypatch.setattr(search, "_split", split)
    monkeypatch.setattr(search, "_slab_prune", slab)
    monkeypatch.setattr(search, "_dive_from", dive)
    monkeypatch.setattr(search, "_SLAB_ABOVE", 0)
    monkeypatch.setattr(search, "_DIVE_ABOVE", 0)
    grid = grid_module._prepare(voters, radii, 0.005, "default", None, 2, 10**8)
    full, _ = search._search_peaks(grid, float("inf"))
    needed = sum(visits)
    assert full is not None and dives
    for budget in (needed / 2, needed / 5):
        visits.clear()
        dives.clear()
        found, left = search._search_peaks(grid, budget)
        assert found is None and left is not None
        assert sum(visits) <= budget + (dives[-1] if dives else 0)


@pytest.fixture
def compiled():
    """The compiled search's module (imports numba)."""
    if not api.HAS_NUMBA:
        pytest.skip("the compiled search needs numba (a dependency of rcvbench)")
    from rcvbench.voting import compiled

    return compiled


def _compiled_search(compiled, grid, k: int, first, slab):
    """compiled._search on keypoint k: (peak (3,) int64, count, pair visits + slab pairs)."""
    q = grid.q.numpy()
    flat, count, visits, slab_pairs = compiled._search(
        *(np.ascontiguousarray(q[:, a]) for a in range(3)),
        np.ascontiguousarray(grid.lo2[:, k].numpy()),
        np.ascontiguousarray(grid.hi2[:, k].numpy()),
        grid.open,
        grid.shape,
        *first,
        slab,
    )
    return torch.tensor(np.unravel_index(flat, grid.shape)), count, visits + slab_pairs


_SLABS = {"default": (4, 8, 16), "none": (1 << 20, 1 << 20, 0), "every box": (2, 1 << 20, 0)}


@pytest.mark.parametrize("shell", voting.SHELLS)
@pytest.mark.parametrize("name", list(CASES))
def test_compiled_search_matches_oracle_with_any_slab_bounds(compiled, shell, name):
    # Weak and strong peaks; slab bounds as the search uses them, nowhere, and at every box
    # (edge 2 included), from the probe's first bound and from none at all.
    voters, radii = _small_one_sided(name, seed=len(name) + 1)
    oracle = voting.vote_bruteforce(voters, radii, 0.005, shell=shell, return_accumulators=True)
    grid = grid_module._prepare(voters, radii, 0.005, shell, None, 2, 10**8)
    for k in range(radii.shape[1]):
        assert int(oracle.accumulators[k].max()) == int(oracle.counts[k]) > 0
        for slab in _SLABS.values():
            for first in (search._probe(grid, k), (0, 0)):
                peak, count, _ = _compiled_search(compiled, grid, k, first, slab)
                assert count == int(oracle.counts[k])
                assert torch.equal(peak, oracle.peaks[k])


@pytest.mark.parametrize("case", ["sigma50mm+out10", "sigma20mm", "uniform radii"])
def test_compiled_search_work_stays_below_the_shell_accumulators(compiled, case):
    # Whatever the radii, the search visits fewer voter-box pairs (slab bounds included)
    # than the exact accumulator writes shell votes (measured: 0.03-0.31 of them).
    if case == "uniform radii":
        g = torch.Generator().manual_seed(2)
        voters = torch.rand(300, 3, generator=g) * 0.1
        radii = torch.rand(300, 2, generator=g) * 0.1
    else:
        voters, radii = _small_one_sided(case, seed=4)
    grid = grid_module._prepare(voters, radii, 0.005, "default", None, 2, 10**8)
    for k in range(radii.shape[1]):
        shell_votes = int(accumulators._accumulate_shells(grid, k).sum())
        for first in (search._probe(grid, k), (0, 0)):
            _, _, work = _compiled_search(compiled, grid, k, first, _SLABS["default"])
            assert 0 < work < shell_votes


def test_vote_takes_the_torch_search_without_numba(monkeypatch):
    calls = []
    real_peaks = api._peaks
    monkeypatch.setattr(api, "_peaks", lambda grid: calls.append(1) or real_peaks(grid))
    voters, radii = _random_case(12, m_max=40)
    has_numba = api.HAS_NUMBA
    monkeypatch.setattr(api, "HAS_NUMBA", False)
    without = voting.vote(voters, radii, 0.004)
    assert calls == [1]
    if has_numba:
        monkeypatch.setattr(api, "HAS_NUMBA", True)
        with_numba = voting.vote(voters, radii, 0.004)
        assert calls == [1]  # compiled on CPU
        assert torch.equal(with_numba.peaks, without.peaks)
        assert torch.equal(with_numba.counts, without.counts)


def test_an_unknown_search_or_a_missing_numba_is_a_clear_error(monkeypatch):
    voters, radii = _random_case(13)
    monkeypatch.setattr(api, "_SEARCH", "fast")
    with pytest.raises(InputError, match="RCVBENCH_VOTING_SEARCH='fast': expected one of auto"):
        voting.vote(voters, radii, 0.004)
    monkeypatch.setattr(api, "_SEARCH", "compiled")
    monkeypatch.setattr(api, "HAS_NUMBA", False)
    with pytest.raises(InputError, match="numba is not installed"):
        voting.vote(voters, radii, 0.004)


@pytest.mark.parametrize("shell", voting.SHELLS)
def test_shell_accumulator_is_exact_on_shell_edges(shell):
    # Shell radii equal to the oracle's own d2 at voxel centres: the square-root interval
    # ends round either way there, and must still give the oracle's counts.
    g = torch.Generator().manual_seed(5)
    voters = torch.rand(30, 3, generator=g, dtype=torch.float64) * 0.02
    radii = 0.01 + torch.rand(30, 1, generator=g, dtype=torch.float64) * 0.01
    grid = grid_module._prepare(voters, radii, 0.001, shell, None, 2, 10**8)
    q = grid.q

    def d2_at(offset):
        d = torch.floor(q + torch.tensor(offset, dtype=torch.float64)) - q
        return (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2]

    a, b = d2_at([3.0, 5.0, 7.0]), d2_at([-4.0, 2.0, 1.0])
    grid = replace(grid, lo2=torch.minimum(a, b)[:, None], hi2=torch.maximum(a, b)[:, None])
    shells = accumulators._accumulate_shells(grid, 0)
    oracle = accumulators._accumulate_bruteforce(grid, 0)
    assert int(oracle.sum()) > 0
    assert torch.equal(shells, oracle)


def test_vote_runs_on_one_thread_and_restores_the_callers_setting(monkeypatch):
    seen = []
    real_vote = api._vote
    monkeypatch.setattr(
        api, "_vote", lambda *a: seen.append(torch.get_num_threads()) or real_vote(*a)
    )
    voters, radii = _random_case(9)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        voting.vote(voters, radii, 0.004)
        assert seen == [1] and torch.get_num_threads() == 2
        monkeypatch.setattr(api, "_vote", lambda *a: 1 / 0)
        with pytest.raises(ZeroDivisionError):
            voting.vote(voters, radii, 0.004)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_chunked_evaluation_gives_the_same_answer(monkeypatch, torch_search):
    # Tiny blocks force every chunked loop (pairs, slab bounds, counts, oracle) through many
    # chunks, with boxes whose pairs straddle block ends.
    voters, radii = _random_case(30, m_max=40, k=2)
    whole = voting.vote(voters, radii, 0.004, return_accumulators=True)
    for module in (grid_module, accumulators):  # counts at voxels; the oracle
        monkeypatch.setattr(module, "_CHUNK", 64)
    monkeypatch.setattr(search, "_BLOCK", 7)
    monkeypatch.setattr(search, "_SLAB_ABOVE", 0)
    chunked = voting.vote(voters, radii, 0.004)
    oracle = voting.vote_bruteforce(voters, radii, 0.004, return_accumulators=True)
    assert torch.equal(chunked.peaks, whole.peaks) and torch.equal(chunked.counts, whole.counts)
    for a, b in zip(oracle.accumulators, whole.accumulators):
        assert torch.equal(a, b)


def test_ties_go_to_the_lowest_flat_index(each_search):
    # One voter at a voxel centre: every shell voxel has count 1, a maximal tie.
    voters = torch.zeros(1, 3, dtype=torch.float64)
    radii = torch.full((1, 1), 0.02, dtype=torch.float64)
    res = voting.vote(voters, radii, 0.005, margin_voxels=1)
    acc = voting.vote_bruteforce(voters, radii, 0.005, margin_voxels=1, return_accumulators=True)
    first = int(torch.nonzero(acc.accumulators[0].reshape(-1) == 1)[0])
    assert int(res.counts[0]) == 1
    assert np.ravel_multi_index(tuple(res.peaks[0].tolist()), res.shape) == first
    assert torch.equal(res.peaks, acc.peaks)


def test_shell_rules_on_a_worked_voxel(each_search):
    # A voter at the centre of voxel [5, 5, 5] with radius 3 rho votes for [8, 5, 5]
    # (d = r exactly) under the default rule; the reference rule needs R - d > 0.
    rho = 0.25  # exact in binary
    voters = torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64)
    radii = torch.tensor([[0.75]], dtype=torch.float64)  # 3 voxels
    for shell, expected in (("default", 1), ("reference", 0)):
        res = voting.vote_bruteforce(
            voters, radii, rho, shell=shell, margin_voxels=2, return_accumulators=True
        )
        acc = res.accumulators[0]
        centre = torch.round(-res.origin / rho).long()  # the voter's voxel
        assert int(acc[centre[0] + 3, centre[1], centre[2]]) == expected
        assert int(acc[tuple(centre.tolist())]) == 0
        assert torch.equal(voting.vote(voters, radii, rho, shell=shell).counts, res.counts)


def test_no_votes_gives_nan_keypoint_and_zero_count(each_search):
    # reference rule: radii of 1 mm round to 0 voxels at rho = 5 mm, and 0 < 0 - d never holds
    voters = torch.tensor([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]])
    radii = torch.full((2, 1), 0.001)
    for fn in (voting.vote, voting.vote_bruteforce):
        res = fn(voters, radii, 0.005, shell="reference")
        assert int(res.counts[0]) == 0
        assert torch.isnan(res.keypoints).all()


@pytest.mark.parametrize("shell", voting.SHELLS)
def test_keypoint_recovered_within_rho_from_noisy_voters(each_search, shell):
    rho = 0.005
    voters, radii, keypoint = _sphere_voters(400, seed=1, noise=0.001)
    res = voting.vote(voters, radii, rho, shell=shell)
    assert res.keypoints.shape == (1, 3) and res.keypoints.dtype == torch.float32
    assert float((res.keypoints[0] - keypoint).norm()) < rho
    assert int(res.counts[0]) > 0.2 * 400


def test_all_keypoints_in_one_call_match_separate_calls(each_search):
    voters, radii = _random_case(11, m_max=40, k=3)
    together = voting.vote(voters, radii, 0.004)
    assert together.keypoints.shape == (3, 3) and together.counts.shape == (3,)
    for k in range(3):
        # the shared grid is sized by the largest radius of all keypoints: pass it along
        radii_k = torch.stack([radii[:, k], radii.max().expand(radii.shape[0])], 1)
        alone = voting.vote(voters, radii_k, 0.004)
        assert torch.equal(alone.counts[0], together.counts[k])
        assert torch.equal(alone.keypoints[0], together.keypoints[k])


def test_grid_geometry_and_valid_mask():
    voters, radii = _random_case(3, m_max=40)
    valid = torch.arange(voters.shape[0]) % 2 == 0
    res = voting.vote(voters, radii, 0.004, valid=valid, margin_voxels=3)
    sub = voting.vote(voters[valid], radii[valid], 0.004, margin_voxels=3)
    assert torch.equal(res.counts, sub.counts) and torch.equal(res.keypoints, sub.keypoints)
    grow = float(radii[valid].max()) + 3 * 0.004
    expected_origin = voters[valid].double().min(0).values - grow
    assert torch.allclose(res.origin, expected_origin)
    span = voters[valid].double().max(0).values - voters[valid].double().min(0).values
    assert res.shape == tuple(int(math.floor((s + 2 * grow) / 0.004)) + 1 for s in span.tolist())


def test_numpy_input_gives_torch_output():
    voters, radii = _random_case(5)
    a = voting.vote(voters.numpy(), radii.numpy(), 0.004)
    b = voting.vote(voters, radii, 0.004)
    assert isinstance(a.keypoints, torch.Tensor)
    assert torch.equal(a.keypoints, b.keypoints) and torch.equal(a.counts, b.counts)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu():
    voters, radii = _random_case(7, m_max=50, k=3)
    cpu = voting.vote(voters, radii, 0.003, return_accumulators=True)
    for accs in (True, False):
        gpu = voting.vote(voters.cuda(), radii.cuda(), 0.003, return_accumulators=accs)
        assert gpu.keypoints.device.type == "cuda"
        assert torch.equal(gpu.counts.cpu(), cpu.counts)
        assert torch.equal(gpu.peaks.cpu(), cpu.peaks)
        if accs:
            for a, b in zip(gpu.accumulators, cpu.accumulators):
                assert torch.equal(a.cpu(), b)


@pytest.mark.parametrize(
    "voters, radii, kwargs, match",
    [
        (torch.zeros(0, 3), torch.zeros(0, 1), {}, "empty voter set"),
        (torch.zeros(2, 3), torch.tensor([[0.1], [float("nan")]]), {}, "NaN"),
        (torch.zeros(2, 3), torch.tensor([[0.1], [-0.01]]), {}, "negative radius"),
        (torch.zeros(2, 3), torch.zeros(3, 1), {}, "one row per voter"),
        (torch.zeros(2, 2), torch.zeros(2, 1), {}, r"\(M, 3\)"),
        (torch.zeros(2, 3), torch.zeros(2), {}, r"\(M, K\)"),
        (torch.zeros(2, 3), torch.full((2, 1), 0.1), {"voxel_budget": 1000}, "voxel_budget"),
        (torch.zeros(2, 3), torch.full((2, 1), 0.1), {"shell": "fancy"}, "shell"),
        (
            torch.zeros(2, 3),
            torch.full((2, 1), 0.1),
            {"valid": torch.zeros(2, dtype=torch.bool)},
            "empty voter set",
        ),
        (
            torch.zeros(2, 3),
            torch.full((2, 1), 0.1),
            {"valid": torch.ones(3, dtype=torch.bool)},
            "valid",
        ),
        (torch.zeros(2, 3), torch.full((2, 1), 0.1), {"rho": 0.0}, "rho"),
    ],
)
def test_bad_input_raises(voters, radii, kwargs, match):
    kwargs = {"rho": 0.005, **kwargs}
    for fn in (voting.vote, voting.vote_bruteforce):
        with pytest.raises(InputError, match=match):
            fn(voters, radii, **kwargs)


def test_accumulator_windows_equal_the_full_accumulators_there():
    from rcvbench.voting import accumulator_windows, vote

    gen = torch.Generator().manual_seed(3)
    voters = torch.rand(60, 3, generator=gen, dtype=torch.float64).float() * 0.2
    radii = 0.05 + torch.rand(60, 3, generator=gen, dtype=torch.float64).float() * 0.1
    full = vote(voters, radii, 0.01, return_accumulators=True)
    centres = torch.stack([voters[0], voters[1] + 0.3, voters[2] - 1.0])  # inside, edge, out
    windows = accumulator_windows(voters, radii, 0.01, centres, half_voxels=4)
    for k, (counts, origin) in enumerate(windows):
        start = torch.round((origin - full.origin) / 0.01).long()
        x, y, z = (int(v) for v in start)
        sx, sy, sz = counts.shape
        assert counts.shape[0] <= 9 and counts.numel() > 0
        assert torch.equal(counts, full.accumulators[k][x : x + sx, y : y + sy, z : z + sz])


def test_group_ids_label_every_element_with_its_group_empty_groups_included():
    lengths = torch.tensor([0, 3, 0, 0, 2, 1, 0])
    start = torch.cat([torch.zeros(1, dtype=torch.int64), lengths.cumsum(0)])
    expected = torch.repeat_interleave(torch.arange(7), lengths)
    assert torch.equal(search._group_ids(start), expected)
    assert search._group_ids(torch.zeros(3, dtype=torch.int64)).shape == (0,)


@pytest.mark.parametrize("dtype", [torch.bool, torch.int64, torch.float32, torch.float64])
def test_the_search_index_kernels_equal_torch_on_views_and_every_dtype(dtype):
    from rcvbench.voting import kernels

    g = torch.Generator().manual_seed(3)
    t = (torch.rand(7, 50, generator=g) * 10).to(dtype)
    idx = torch.randint(0, 50, (40,), generator=g)
    for view in (t, t.T.contiguous().T, t[:, ::2]):  # contiguous, column-major, strided
        for dim in (0, 1):
            i = idx % view.shape[dim]
            got = kernels.index_select(view, dim, i)
            assert got.dtype == view.dtype and torch.equal(got, view.index_select(dim, i))
    mask = torch.rand(6, 9, generator=g) > 0.5
    for m in (mask, mask.T, mask[:, ::2], torch.zeros(0, dtype=torch.bool)):
        assert torch.equal(kernels.flatnonzero(m), m.reshape(-1).nonzero().squeeze(1))
