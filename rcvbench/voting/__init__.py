"""Radial voting: per-voter predicted radii -> one accumulator per keypoint -> keypoints.

DESIGN.md, "Radial voting, precisely". For keypoint i each voter p_m (camera frame,
metres) with predicted radius r_mi votes for every voxel centre c of the accumulator
whose distance d = |c - p_m| lies in a thin shell around r_mi:

- ``shell="default"``:   | d - r | <= h * rho,  h = sqrt(3)/4 (closed shell);
- ``shell="reference"``: RCVPose's rule, in voxel units: R = round(r / rho) (half to
  even, like ``np.around``) and a vote where 0 < R - d < sqrt(3)/4 (open shell).

The accumulator (shared by all K keypoints, so one ``origin``) spans the valid voters'
bounding box grown by max(r) + ``margin_voxels`` * rho on every side, edge ``rho``; voxel
[i, j, k] has its centre at ``origin + rho * (i, j, k)``. The peak is the argmax (ties ->
lowest flat index of the C-ordered (X, Y, Z) grid), refined to sub-voxel precision by the
vote-weighted centroid of its (2 * refine_radius + 1)^3 neighbourhood.

Every shell test is the same float64 expression, in voxel units:
``d2 = ((i - qx)^2 + (j - qy)^2) + (k - qz)^2`` against per-voter bounds
``lo2 <=(<) d2 <=(<) hi2`` (squared shell radii), where q = (p - origin) / rho is the
voter's exact continuous position (not snapped to a voxel).

Four implementations, one answer:

- :func:`vote_bruteforce`, the oracle: the test at every voxel of the grid.
- :func:`vote` with ``return_accumulators=True``: the full accumulator, visiting only each
  voter's shell: for every (x, y) column the sphere crosses, the shell's z-interval(s)
  are solved analytically and written as +1/-1 into a difference array; a cumulative sum
  along z gives the counts (cost ~ (2r/rho)^2 columns per voter, not the shell volume).
  Where a square-root interval end lies within 1e-3 voxel of an integer, the end is moved
  onto the oracle's own test, so the counts are the oracle's exactly.
- :func:`vote` without accumulators (the fast path) finds each peak by an exact
  branch-and-bound search over an octree of boxes, each box carrying its *pairs*: the
  voters whose shell meets it, all that can vote inside it. A box's bound on any count
  inside it is its number of pairs, tightened for small boxes by a *slab bound* (each
  voter's possible distances across the box become an interval along a direction, binned;
  the bins bound the counts, and voters whose bins cannot reach the best count so far
  leave the box). Boxes whose bound is below a count some voxel really has (first from the
  voxels around a trimmed least-squares intersection of the spheres) are dropped, the
  rest split in 8, down to single voxels, where the oracle's test gives the exact count.
  The answer (peak, count, refined keypoint) is the argmax of the full accumulator. Two
  searches do this:

  - *compiled* (:mod:`~rcvbench.voting.compiled`, numba; what :func:`vote` takes on CPU):
    depth first, one keypoint at a time, a voter-box pair at a few ns, so it affords a
    slab bound with four direction groups evaluated at every voxel of boxes of edge 4 and
    8. Its pair work stays below the shell accumulator's votes whatever the radii.
  - *torch* (:mod:`~rcvbench.voting.search`; on CUDA, or where numba is missing):
    breadth first, all K keypoints together (so each of its many small torch ops serves
    every keypoint), one slab direction per box, greedy dives for early counts. It counts
    its work as it goes; when the next level would cost more than the shell accumulator
    would, it runs the accumulator over the boxes left (slab by slab along x, so memory
    stays bounded): a weak peak costs at most about twice the accumulator.

  ``RCVBENCH_VOTING_SEARCH`` (``auto``, ``compiled``, ``torch``) picks one by name, to
  compare their timings; ``auto`` is the rule above.

The torch paths run unchanged on CPU and CUDA tensors (the search's index gathers and
``nonzero`` go through numpy on CPU, where it is faster: :mod:`~rcvbench.voting.kernels`);
outputs live on the voters' device (tests/test_voting.py checks CUDA against CPU where a
GPU exists). On CPU :func:`vote` and :func:`accumulator_windows` run on one intra-op thread
(the caller's setting is restored): they are thousands of small ops, each of which an
OpenMP thread team would have to wake up for.

Modules: :mod:`~rcvbench.voting.grid` (:class:`VoteResult`, input checks, the grid, the
shell test, exact counts at voxels, peak refinement), :mod:`~rcvbench.voting.accumulators`
(the exact accumulators: the oracle's every-voxel test, the shell-column accumulator,
windows of the grid and the search's fallback over a box), :mod:`~rcvbench.voting.search`
(the torch branch-and-bound peak search, its tuning constants and budget, and the probe),
:mod:`~rcvbench.voting.kernels` (its index gathers and ``nonzero``),
:mod:`~rcvbench.voting.compiled` (the compiled search, imported on the first vote) and
:mod:`~rcvbench.voting.api` (the entry points :func:`vote`, :func:`vote_bruteforce` and
:func:`accumulator_windows`, on one intra-op thread, and which search :func:`vote` takes).
"""

from rcvbench.voting.api import accumulator_windows, vote, vote_bruteforce
from rcvbench.voting.grid import SHELLS, H, VoteResult

__all__ = ["VoteResult", "vote", "vote_bruteforce", "accumulator_windows", "H", "SHELLS"]
