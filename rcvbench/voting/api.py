"""The public entry points: :func:`vote`, :func:`vote_bruteforce` (the oracle) and
:func:`accumulator_windows`, run on one intra-op thread on CPU."""

from __future__ import annotations

import contextlib
import importlib.util
import os

import torch

from rcvbench.errors import InputError
from rcvbench.voting.accumulators import _accumulate_bruteforce, _accumulate_shells, _window
from rcvbench.voting.grid import (
    VoteResult,
    _as_tensor,
    _counts_at,
    _from_accumulators,
    _Grid,
    _neighbourhood,
    _prepare,
    _refine,
    _result,
)
from rcvbench.voting.search import _peaks

# --- the public entry point ----------------------------------------------------------------------


@contextlib.contextmanager
def _one_intra_op_thread(device: torch.device):
    """Run voting's torch ops on one intra-op thread (CPU), restoring the caller's setting.

    Voting is thousands of small ops (blocks of ~32k elements). Each one torch runs in
    parallel is an OpenMP region whose threads must wake up and meet; with threads spinning
    (no OMP_WAIT_POLICY=PASSIVE) or the other cores busy, meeting costs far more than the op
    (a frame measured 27x slower). One thread never enters a parallel region."""
    before = torch.get_num_threads()
    if device.type != "cpu" or before == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def vote(
    voters,
    radii,
    rho: float,
    shell: str = "default",
    valid=None,
    margin_voxels: int = 2,
    voxel_budget: int = 64_000_000,
    return_accumulators: bool = False,
    refine_radius: int = 1,
) -> VoteResult:
    """Radial voting for K keypoints in one call.

    voters: (M, 3) foreground points p_m, metres (torch or numpy; CPU or CUDA).
    radii: (M, K) predicted radii r_mi, metres, finite and >= 0.
    rho: voxel edge, metres (paper: 0.005).
    shell: "default" (| d - r | <= sqrt(3)/4 rho) or "reference" (RCVPose's rule).
    valid: (M,) bool, voters that vote (None: all).
    margin_voxels: extra voxels around the grown bounding box.
    voxel_budget: refuse (InputError) accumulators with more voxels than this.
    return_accumulators: also return the K full accumulators (int32 (X, Y, Z)).
    refine_radius: neighbourhood half-size of the centroid refinement (1 -> 3x3x3).

    Returns a :class:`VoteResult`; tensors on the voters' device. Raises InputError on an
    empty voter set, NaN/negative radii, mismatched shapes or a grid over budget.
    """
    grid = _prepare(voters, radii, rho, shell, valid, margin_voxels, voxel_budget)
    with _one_intra_op_thread(grid.q.device):
        return _vote(grid, refine_radius, return_accumulators)


SEARCHES = ("auto", "compiled", "torch")
# which peak search vote() takes: "auto" is the compiled one on CPU where numba is installed,
# else the torch one (the same answer; timings are what differ)
_SEARCH = os.environ.get("RCVBENCH_VOTING_SEARCH", "auto")
HAS_NUMBA = importlib.util.find_spec("numba") is not None


def _find_peaks(grid: _Grid) -> list[tuple[torch.Tensor, int]]:
    """Every keypoint's peak voxel and count, by the search ``RCVBENCH_VOTING_SEARCH`` names:
    the compiled one (:mod:`~rcvbench.voting.compiled`) or the torch one."""
    if _SEARCH not in SEARCHES:
        raise InputError(
            f"RCVBENCH_VOTING_SEARCH={_SEARCH!r}: expected one of {', '.join(SEARCHES)}"
        )
    if _SEARCH == "compiled" and not HAS_NUMBA:
        raise InputError("RCVBENCH_VOTING_SEARCH=compiled: numba is not installed")
    if _SEARCH == "compiled" or (_SEARCH == "auto" and HAS_NUMBA and grid.q.device.type == "cpu"):
        from rcvbench.voting import compiled  # numba's import (~0.3 s): on the first vote

        return compiled.peaks(grid)
    return _peaks(grid)


def _vote(grid: _Grid, refine_radius: int, return_accumulators: bool) -> VoteResult:
    n_keypoints = grid.lo2.shape[1]
    if return_accumulators:
        accs = [_accumulate_shells(grid, k) for k in range(n_keypoints)]
        return _from_accumulators(grid, accs, refine_radius, True)
    peaks, counts, keypoints = [], [], []
    for k, (peak, count) in enumerate(_find_peaks(grid)):
        idx, inside = _neighbourhood(peak, refine_radius, grid.shape)
        w = torch.zeros(idx.shape[0], dtype=torch.int64, device=idx.device)
        w[inside] = _counts_at(grid, k, idx[inside])
        peaks.append(peak)
        counts.append(torch.tensor(count, device=idx.device))
        keypoints.append(_refine(grid, peak, count, idx, w))
    return _result(grid, peaks, counts, keypoints)


def vote_bruteforce(
    voters,
    radii,
    rho: float,
    shell: str = "default",
    valid=None,
    margin_voxels: int = 2,
    voxel_budget: int = 64_000_000,
    return_accumulators: bool = False,
    refine_radius: int = 1,
) -> VoteResult:
    """The oracle: :func:`vote` computed by testing every voxel against every voter.

    voters: (M, 3) metres; radii: (M, K) metres; valid: (M,) bool or None. Same result
    as :func:`vote` (see there); cost O(X * Y * Z * M). For tests and benchmarks.
    """
    grid = _prepare(voters, radii, rho, shell, valid, margin_voxels, voxel_budget)
    accs = [_accumulate_bruteforce(grid, k) for k in range(grid.lo2.shape[1])]
    return _from_accumulators(grid, accs, refine_radius, return_accumulators)


def accumulator_windows(
    voters,
    radii,
    rho: float,
    centres,
    half_voxels: int = 24,
    shell: str = "default",
    valid=None,
    margin_voxels: int = 2,
    voxel_budget: int = 64_000_000,
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Each keypoint's accumulator in a window of the full grid around a centre.

    centres: (K, 3) metres, e.g. the voted keypoints. The window is the (2h + 1)^3 voxels
    of :func:`vote`'s grid around the voxel nearest each centre (h = half_voxels, clipped
    at the grid's edges), with the same counts as the full accumulator there. Filling a
    window costs about voters x window^2 columns instead of voters x shell^2, which is what
    a recording of the peak's neighbourhood needs.
    Returns K pairs (counts (X, Y, Z) int32, origin (3,) metres = centre of voxel [0, 0, 0]).
    """
    grid = _prepare(voters, radii, rho, shell, valid, margin_voxels, voxel_budget)
    centres = _as_tensor(centres, "centres", grid.q.device).to(torch.float64).reshape(-1, 3)
    if centres.shape[0] != grid.lo2.shape[1] or not bool(torch.isfinite(centres).all()):
        raise InputError(
            f"centres: expected ({grid.lo2.shape[1]}, 3) finite, got {tuple(centres.shape)}"
        )
    shape = torch.tensor(grid.shape, device=grid.q.device)
    out = []
    for k, centre in enumerate(centres):
        nearest = torch.round((centre - grid.origin.double()) / grid.rho).long()
        start = (nearest - half_voxels).clamp(min=0).minimum(shape - 1)
        size = torch.minimum(nearest + half_voxels + 1, shape) - start
        size = size.clamp(min=1)
        window = _window(grid, start, size)
        with _one_intra_op_thread(grid.q.device):
            out.append((_accumulate_shells(window, k), window.origin))
    return out
