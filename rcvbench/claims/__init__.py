"""The paper's claims, checked against our own runs: each one supported, contradicted or
inconclusive, with the effect size and its 95 % interval.

A claim is data (:data:`CLAIMS`): the paper's sentence or table, the matrix whose results
test it, the cells compared (by axis values of that matrix), the metric column of the
results (``reports/<matrix>_results.csv``: one row per cell and object), which direction
is better, and the paper's own numbers (from :mod:`rcvbench.paper`).

Two kinds:

- :class:`PairedClaim`: cell ``better`` beats cell ``worse`` (or the mean of several
  ``worse`` cells). Rows are paired when they agree on every other axis of the matrix, on
  ``obj_id`` and on ``seed``, so an object or setting one side lacks cannot tilt the
  comparison; the effect is the mean over pairs of ``better - worse`` in the metric's own
  units.
- :class:`RankingClaim`: a level of one axis is among the top ``top`` of its levels
  (``best``), or the levels are in the claimed order (``best`` None). Each level is
  compared with the others by the same pairing.

The rules (module constants, so a report can print them):

- Interval of a mean paired difference: with ``n >= BOOTSTRAP_MIN_N`` pairs, the
  percentile interval of ``BOOTSTRAP_RESAMPLES`` bootstrap resamples of the pairs drawn
  with a generator seeded ``BOOTSTRAP_SEED`` (the same numbers on every run); with
  ``2 <= n < BOOTSTRAP_MIN_N``, the paired Student-t interval (a bootstrap of a handful
  of pairs under-covers); one pair has no interval. The units are trainings: pairs that
  differ only in ``eval``-scope axes (ICP, rho) share their networks and are averaged into
  one; objects, seeds and training settings are resampled as independent units (rows of
  one object under several training settings are not quite; a cluster bootstrap would be
  the refinement).
- Paired verdict: ``supported`` if the interval lies wholly on the claimed side of 0,
  ``contradicted`` if wholly on the other, else ``inconclusive`` (an interval of exactly
  [0, 0], every pair tied, is inconclusive).
- Ranking verdict, over the ``m`` pairwise comparisons it needs, each at confidence
  ``1 - 0.05 / m`` (Bonferroni: m = L - 1 for a top-k claim among L levels, L (L - 1) / 2
  for an order). Top k: ``contradicted`` when k or more levels beat the claimed one
  significantly, ``supported`` when it beats at least L - k of them significantly, else
  ``inconclusive``. Order: ``contradicted`` when any pair is significantly reversed,
  ``supported`` when every adjacent pair is significantly in the claimed order. Beside
  the verdict: the share of bootstrap resamples of the units having every level in which
  the claim holds on the means (ties count against it).
- A metric ICP does not change (:data:`ICP_FREE`: segmentation, radii, training facts) is
  the same in a cell with ICP on and its twin with ICP off (one network, the same frames):
  when ``eval.icp`` is an axis the claim does not name, such a metric is compared on the
  ICP-off cells only, so each pair counts once.

A claim naming an axis, a level or a metric its matrix lacks is a bug in the claim and
raises :class:`ClaimError`; a claim whose matrix has no results, or whose cells have not
run yet, is reported ``not run``.

Entry points: :func:`evaluate_claims` (results per matrix -> verdicts),
:func:`claims_markdown` (verdicts -> ``reports/claims.md``), :func:`main` /
:func:`add_arguments` + :func:`run` for the ``rcvbench claims`` verb.

Modules: :mod:`~rcvbench.claims.claim` (the statuses, the rule constants, the claim
classes), :mod:`~rcvbench.claims.catalogue` (:data:`CLAIMS` and the paper's numbers beside
each), :mod:`~rcvbench.claims.results` (a matrix's results, found and read),
:mod:`~rcvbench.claims.intervals` (the interval of a mean paired difference),
:mod:`~rcvbench.claims.verdicts` (pairing and the verdict rules),
:mod:`~rcvbench.claims.markdown` (``reports/claims.md``) and
:mod:`~rcvbench.claims.command` (the ``rcvbench claims`` verb).
"""

from rcvbench.claims.catalogue import CLAIMS
from rcvbench.claims.claim import (
    BOOTSTRAP_MIN_N,
    BOOTSTRAP_RESAMPLES,
    BOOTSTRAP_SEED,
    CONFIDENCE,
    CONTRADICTED,
    ICP_AXIS,
    ICP_FREE,
    INCONCLUSIVE,
    NOT_RUN,
    PAIR_KEYS,
    SUPPORTED,
    Claim,
    ClaimError,
    PairedClaim,
    RankingClaim,
)
from rcvbench.claims.command import add_arguments, main, run
from rcvbench.claims.intervals import Interval, mean_interval, side
from rcvbench.claims.markdown import RULES, claims_markdown, verdict_line
from rcvbench.claims.results import MatrixResults, from_frame, load_results, results_file
from rcvbench.claims.verdicts import (
    Comparison,
    Verdict,
    evaluate_claim,
    evaluate_claims,
    same_level,
)
from rcvbench.claims.verdicts import _norm as _norm  # tests build results rows with it

__all__ = [
    "BOOTSTRAP_MIN_N",
    "BOOTSTRAP_RESAMPLES",
    "BOOTSTRAP_SEED",
    "CLAIMS",
    "CONFIDENCE",
    "CONTRADICTED",
    "ICP_AXIS",
    "ICP_FREE",
    "INCONCLUSIVE",
    "NOT_RUN",
    "PAIR_KEYS",
    "RULES",
    "SUPPORTED",
    "Claim",
    "ClaimError",
    "Comparison",
    "Interval",
    "MatrixResults",
    "PairedClaim",
    "RankingClaim",
    "Verdict",
    "add_arguments",
    "claims_markdown",
    "evaluate_claim",
    "evaluate_claims",
    "from_frame",
    "load_results",
    "main",
    "mean_interval",
    "results_file",
    "run",
    "same_level",
    "side",
    "verdict_line",
]
