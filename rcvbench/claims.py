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
  of pairs under-covers); one pair has no interval. Pairs are resampled as independent
  units: objects and seeds are, but rows of one object under several settings are not
  quite (a first version; a cluster bootstrap would be the refinement).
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
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rcvbench import columns as C
from rcvbench import paper
from rcvbench.errors import AblationError, RcvbenchError

BOOTSTRAP_MIN_N = 10
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
CONFIDENCE = 0.95

SUPPORTED, CONTRADICTED, INCONCLUSIVE, NOT_RUN = (
    "supported",
    "contradicted",
    "inconclusive",
    "not run",
)

# Result columns that ICP leaves alone: computed before the pose is refined, or facts of the
# training. Everything else (score_*, *_icp, fps, t_icp_ms) may differ between ICP off and on.
ICP_FREE = frozenset(
    {
        "miou",
        "vcs",
        "kp_err_mm",
        "failed",
        *C.ACCURACY,  # acc_add_or_adds, auc_adds, auc_add_or_adds: before ICP in every cell
        "train_miou",
        "train_vcs",
        "train_radius_err_mm",
        "train_vcs_const",
        "train_vcs_frame_mean",
        "train_seconds",
        "converge_seconds",
        "params",
        "params_ed_s",
        "params_ed_m",
        "params_ed_sm",
        "memory_mb",
    }
)
ICP_AXIS = "eval.icp"
PAIR_KEYS = ("obj_id", "seed")


class ClaimError(AblationError):
    """A claim names an axis, a level or a metric that its matrix's results lack."""


# --- claims as data ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Claim:
    """What every claim has: where it is tested and what the paper says."""

    id: str  # stable short name, e.g. "cascade-miou"
    title: str  # the claim in our words, one line
    matrix: str  # the matrix's name (its file's stem), e.g. "cascade_vs_parallel"
    quote: str  # the paper's sentence, or the table rows it rests on
    where_in_paper: str  # section and table/figure label
    metric: str  # a results column (rcvbench.columns, ablation.METRICS)
    higher_is_better: bool = True
    minus: str | None = None  # compare ``metric - minus`` per row (e.g. test - train VCS)
    where: Mapping[str, Any] = field(default_factory=dict)  # axis values held fixed
    paper: tuple[tuple[str, str], ...] = ()  # the paper's numbers: (label, value text)
    paper_effect: str = ""  # the paper's own comparison, e.g. "91.7 vs 76.3 (+15.4)"
    note: str = ""

    @property
    def matrix_file(self) -> str:
        return f"ablations/{self.matrix}.toml"

    @property
    def quantity(self) -> str:
        return f"{self.metric} - {self.minus}" if self.minus else self.metric

    def axes_named(self) -> dict[str, list[Any]]:
        """{axis: [values]} of every axis value the claim names."""
        raise NotImplementedError


@dataclass(frozen=True)
class PairedClaim(Claim):
    """``better`` beats ``worse`` (each of several ``worse`` cells averaged within a pair)."""

    better: Mapping[str, Any] = field(default_factory=dict)
    worse: tuple[Mapping[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if isinstance(self.worse, Mapping):
            object.__setattr__(self, "worse", (self.worse,))
        keys = set(self.better)
        if not keys or any(set(w) != keys for w in self.worse) or not self.worse:
            raise ValueError(f"claim {self.id}: better and worse must name the same axes")

    def axes_named(self) -> dict[str, list[Any]]:
        out: dict[str, list[Any]] = {}
        for cell in (self.where, self.better, *self.worse):
            for k, v in cell.items():
                out.setdefault(k, []).append(v)
        return out


@dataclass(frozen=True)
class RankingClaim(Claim):
    """``best`` is among the top ``top`` of ``levels`` of ``axis``; or, with ``best`` None,
    ``levels`` are in the claimed order (best first)."""

    axis: str = ""
    levels: tuple[Any, ...] = ()
    best: Any = None
    top: int = 1

    def __post_init__(self) -> None:
        if len(self.levels) < 2 or (self.best is not None and self.best not in self.levels):
            raise ValueError(f"claim {self.id}: levels must hold best and at least two values")
        if self.best is not None and not 1 <= self.top < len(self.levels):
            raise ValueError(f"claim {self.id}: top must be in 1..{len(self.levels) - 1}")

    def axes_named(self) -> dict[str, list[Any]]:
        out = {k: [v] for k, v in self.where.items()}
        out.setdefault(self.axis, []).extend(self.levels)
        return out


# --- the paper's numbers beside each claim ------------------------------------------------------


def _t(table: paper.PaperTable, row: Any, col: str) -> str:
    return table.rows[row][col].text


def _off_on(table: paper.PaperTable, row: tuple[Any, ...], col: str) -> str:
    """``"73.7 / 74.5"``: a table's ICP-off and ICP-on values of ``row`` (icp last)."""
    return f"{_t(table, (*row, False), col)} / {_t(table, (*row, True), col)}"


E2E = paper.E2E_VS_S2S_COMBINED
E2E_LMO = paper.E2E_VS_S2S_LMO
GEO = paper.GEO_LOSS
DESC = paper.DESCRIPTORS_COMBINED
CONV = paper.CONVERGENCE_PARAMS
BACKENDS = tuple(paper.CONVERGENCE_PARAMS.rows)  # the paper's order
NAMES = paper.BACKEND_NAMES


def _vs(table: paper.PaperTable, better: Any, worse: Any, col: str, unit: str = "") -> str:
    """``"91.7 vs 76.3 (+15.4)"``: a table's ``better`` row against its ``worse`` row."""
    a, b = table.value(better, col), table.value(worse, col)
    assert a is not None and b is not None, (table.name, better, worse, col)
    return f"{_t(table, better, col)}{unit} vs {_t(table, worse, col)}{unit} ({a - b:+.3g}{unit})"


def _vs_each(
    table: paper.PaperTable, pairs: Sequence[tuple[str, Any, Any]], col: str, unit: str = ""
) -> str:
    """``"label: a vs b (+d); ..."`` for several (label, better row, worse row)."""
    return "; ".join(f"{label}: {_vs(table, a, b, col, unit)}" for label, a, b in pairs)


def _e2e(col: str) -> tuple[tuple[str, str], ...]:
    return (
        ("cascade (L_r, L_bce)", _t(E2E, ("cascade", "Lr+Lbce"), col)),
        ("parallel, L_r + L_bce", _t(E2E, ("parallel", "Lr+Lbce"), col)),
        ("parallel, L_s", _t(E2E, ("parallel", "Ls"), col)),
    )


ARCH_NAMES = {
    "cascade": "Cascade",
    "parallel_4sa": "Parallel (4SA)",
    "parallel_6sa": "Parallel (6SA)",
}


def _e2e_lmo(col: str, rows: Sequence[tuple[str, str]]) -> tuple[tuple[str, str], ...]:
    """(label, value) of Tab. e2evs2s_occLINEMOD rows; ICP off / on where they differ."""
    out = []
    for arch, loss in rows:
        off, on = (_t(E2E_LMO, (arch, loss, icp), col) for icp in (False, True))
        label = f"{ARCH_NAMES[arch]} {paper.LOSS_NAMES[loss]}"
        out.append((f"{label}, ICP off / on", f"{off} / {on}") if off != on else (label, off))
    return tuple(out)


def _lr(lr: float) -> str:
    """``1e-3`` (not ``0.001``), as the paper prints a learning rate."""
    mantissa, exp = f"{lr:.0e}".split("e")
    return f"{mantissa}e{int(exp)}"


def _geo(col: str) -> tuple[tuple[str, str], ...]:
    unit = {"convergence_h": "h", "vcs": "%"}.get(col, "")
    return tuple(
        (f"{paper.LOSS_NAMES[loss]}, lr {_lr(lr)}", _t(GEO, (loss, lr), col) + unit)
        for loss, lr in GEO.rows
    )


def _desc(col: str) -> tuple[tuple[str, str], ...]:
    return tuple((f"{NAMES[b]}, ICP off / on", _off_on(DESC, (b,), col)) for b in BACKENDS)


def _conv(col: str, unit: str) -> tuple[tuple[str, str], ...]:
    return tuple((NAMES[b], _t(CONV, b, col) + unit) for b in BACKENDS)


CASCADE = {"model.architecture": "cascade"}
PARALLEL = {"model.architecture": "parallel"}
LR, LEPS, LS = {"loss.name": "Lr+Lbce"}, {"loss.name": "Leps+Lbce"}, {"loss.name": "Ls"}
ICP_ON, ICP_OFF = {ICP_AXIS: True}, {ICP_AXIS: False}

_SEC61 = "Sec. 6.1 Parallel vs. Cascade, and Radial Pair Loss"
_CASCADE_VCS = (
    "The results in Tab. e2evs2scombined once again confirm that cascade outperforms "
    "parallel by +37%, and Radial Pair Loss boosts parallel performance by +9.6%."
)
_CASCADE_ADDS = (
    "The overall ADD(S) is boosted for cascade by +13% on average compared to parallel, "
    "with a small runtime sacrifice of 1 fps and a GPU memory cost of 4.7GB."
)
_PAIRED_AT_EQUAL_LOSS = (
    "Paired at equal loss: our cascade has only L_r + L_bce (the matrix excludes cascade + "
    "L_s), so its partner is parallel L_r + L_bce, the row the paper's difference is taken "
    "from."
)
_GEO_QUOTE = (
    "As shown in Tab. geoloss, the network supervised by L_P is not only more accurate, but "
    "it also converges faster."
)
_SEC64 = "Sec. 6.4 Impact of Radial Pair Loss; Tab. geoLoss"
_SMOKE_LR = (
    "The smoke preset starts 10x higher than the paper (its 30 epochs): the paper's 1e-4 is "
    "there a rate at which little is learnt (reports/README.md)."
)
_VOTES_QUOTE = (
    "Both VCS and ADD(S) slightly decrease when the number of votes is larger than 2^10. "
    "[...] We ended up using M=2^10 votes for optimal performance. (Caption: The best is "
    "1024 points.)"
)
_SEC63 = "Sec. 6.3 Impact of Number of Votes; Fig. NoofVotes"
_VOTES_PAPER = (
    ("best M", str(paper.NUM_VOTES.best_m)),
    ("curve", "an image only: no numbers in the source"),
)
_M = paper.NUM_VOTES.m_values
_NFG = "data.n_foreground"
_DESC_QUOTE = (
    "The result in Tab. descriptors_combined show that PointNet++ is the most accurate "
    "feature extractor, with Point Transformer as a close second."
)
_SEC62 = "Sec. 6.2 Comparison of Backend Feature Descriptors; Tab. descriptors_combined"
_PARAMS_QUOTE = (
    "PointNet was also more efficient, requiring only 1.8M parameters, with the next "
    "smallest being Point Transformers with 4.7M."
)
_ICP_NOTE = (
    "The paper states no sentence on ICP; its tables print every RCVPose3D row with ICP "
    "off and on, and ICP adds 0.3-2.9 ADD(S) points to each."
)
_YCB_AUC_NOTE = (
    "The paper's ADD-S AUC numbers are YCB-V's; ours are the synthetic LM-O-like "
    "objects', where ADD(S) is near 0 at the smoke budget and the AUC separates more."
)


def _icp_range(col: str) -> str:
    """The range of what ICP adds to each backend in Tab. descriptors_combined."""
    gains = [DESC.value((b, True), col) - DESC.value((b, False), col) for b in BACKENDS]
    return f"ICP on - off: {min(gains):+.1f} to {max(gains):+.1f} over the six backends"


_BACKENDS_BY_PARAMS = tuple(sorted(BACKENDS, key=lambda b: CONV.value(b, "params_m")))

CLAIMS: tuple[Claim, ...] = (
    # --- 1. cascade beats parallel (tabs e2evs2s_combined, e2evs2s_occLINEMOD) -------------
    PairedClaim(
        id="cascade-miou",
        title="Cascade beats parallel in test mIoU",
        matrix="cascade_vs_parallel",
        quote="It can be seen that cascade significantly outperforms parallel, by over +15% "
        "in testing.",
        where_in_paper=f"{_SEC61} (Segmentation); Tab. e2evs2s_combined",
        metric="miou",
        better=CASCADE,
        worse=(PARALLEL,),
        paper=_e2e("miou_test"),
        paper_effect=_vs(E2E, ("cascade", "Lr+Lbce"), ("parallel", "Lr+Lbce"), "miou_test"),
        note=_PAIRED_AT_EQUAL_LOSS,
    ),
    PairedClaim(
        id="cascade-vcs",
        title="Cascade beats parallel in test VCS",
        matrix="cascade_vs_parallel",
        quote=_CASCADE_VCS,
        where_in_paper=f"{_SEC61} (Regression); Tab. e2evs2s_combined",
        metric="vcs",
        better=CASCADE,
        worse=(PARALLEL,),
        paper=_e2e("vcs_test"),
        paper_effect=_vs(E2E, ("cascade", "Lr+Lbce"), ("parallel", "Lr+Lbce"), "vcs_test"),
        note=_PAIRED_AT_EQUAL_LOSS,
    ),
    PairedClaim(
        id="cascade-adds",
        title="Cascade beats parallel in ADD(S)",
        matrix="cascade_vs_parallel",
        quote=_CASCADE_ADDS,
        where_in_paper=f"{_SEC61} (Pose Estimation); Tab. e2evs2s_occLINEMOD",
        metric=C.SCORE_ACC_ADD_OR_ADDS,
        better=CASCADE,
        worse=(PARALLEL,),
        paper=_e2e_lmo(
            "acc_add_or_adds",
            [("cascade", "Lr+Lbce"), ("parallel_4sa", "Lr+Lbce"), ("parallel_4sa", "Ls")],
        ),
        paper_effect=_vs_each(
            E2E_LMO,
            [
                (f"ICP {o}", ("cascade", "Lr+Lbce", i), ("parallel_4sa", "Lr+Lbce", i))
                for o, i in (("off", False), ("on", True))
            ],
            "acc_add_or_adds",
        ),
        note=_PAIRED_AT_EQUAL_LOSS + " Pairs also hold ICP equal.",
    ),
    PairedClaim(
        id="cascade-slower",
        title="Parallel runs faster than cascade (fps)",
        matrix="cascade_vs_parallel",
        quote=_CASCADE_ADDS,
        where_in_paper=f"{_SEC61} (Pose Estimation); Tab. e2evs2s_occLINEMOD",
        metric="fps",
        better=PARALLEL,
        worse=(CASCADE,),
        paper=_e2e_lmo("fps", [("cascade", "Lr+Lbce"), ("parallel_4sa", "Lr+Lbce")]),
        paper_effect=_vs(
            E2E_LMO,
            ("parallel_4sa", "Lr+Lbce", False),
            ("cascade", "Lr+Lbce", False),
            "fps",
            " fps",
        ),
        note="Our fps counts frames that stop before voting (more of the parallel ones at "
        "the smoke budget), so it is not a network speed comparison (reports/README.md). "
        + _PAIRED_AT_EQUAL_LOSS,
    ),
    PairedClaim(
        id="cascade-memory",
        title="Cascade needs more training memory than parallel",
        matrix="cascade_vs_parallel",
        quote=_CASCADE_ADDS,
        where_in_paper=f"{_SEC61} (Pose Estimation); Tab. e2evs2s_occLINEMOD",
        metric="memory_mb",
        higher_is_better=False,
        better=PARALLEL,
        worse=(CASCADE,),
        paper=_e2e_lmo("memory_gb", [("cascade", "Lr+Lbce"), ("parallel_4sa", "Lr+Lbce")]),
        paper_effect=_vs(
            E2E_LMO,
            ("parallel_4sa", "Lr+Lbce", False),
            ("cascade", "Lr+Lbce", False),
            "memory_gb",
            " GB",
        ),
        note="Ours: the training process's peak (CUDA max allocated on a GPU, else CPU peak "
        "RSS); the paper's: GPU memory in GB. " + _PAIRED_AT_EQUAL_LOSS,
    ),
    # --- 6. the radial pair loss inside the parallel architecture ----------------------------
    PairedClaim(
        id="parallel-lr-miou",
        title="L_r + L_bce beats L_s in the parallel architecture, test mIoU",
        matrix="cascade_vs_parallel",
        quote="Also, the Radial Pair Loss alone boosts performance of the parallel "
        "architecture by +13.1%.",
        where_in_paper=f"{_SEC61} (Segmentation); Tab. e2evs2s_combined",
        metric="miou",
        where=PARALLEL,
        better=LR,
        worse=(LS,),
        paper=_e2e("miou_test")[1:],
        paper_effect=_vs(E2E, ("parallel", "Lr+Lbce"), ("parallel", "Ls"), "miou_test"),
    ),
    PairedClaim(
        id="parallel-lr-vcs",
        title="L_r + L_bce beats L_s in the parallel architecture, test VCS",
        matrix="cascade_vs_parallel",
        quote=_CASCADE_VCS,
        where_in_paper=f"{_SEC61} (Regression); Tab. e2evs2s_combined",
        metric="vcs",
        where=PARALLEL,
        better=LR,
        worse=(LS,),
        paper=_e2e("vcs_test")[1:],
        paper_effect=_vs(E2E, ("parallel", "Lr+Lbce"), ("parallel", "Ls"), "vcs_test"),
    ),
    PairedClaim(
        id="parallel-lr-adds",
        title="L_r + L_bce beats L_s in the parallel architecture, ADD(S)",
        matrix="cascade_vs_parallel",
        quote="Tab. e2evs2s_occLINEMOD: Parallel (4SA) with L_r + L_bce 61.5 / 61.9 ADD(S), "
        "with L_s 49.9 / 50.3 (ICP off / on).",
        where_in_paper=f"{_SEC61} (Pose Estimation); Tab. e2evs2s_occLINEMOD",
        metric=C.SCORE_ACC_ADD_OR_ADDS,
        where=PARALLEL,
        better=LR,
        worse=(LS,),
        paper=_e2e_lmo("acc_add_or_adds", [("parallel_4sa", "Lr+Lbce"), ("parallel_4sa", "Ls")]),
        paper_effect=_vs_each(
            E2E_LMO,
            [
                (f"ICP {o}", ("parallel_4sa", "Lr+Lbce", i), ("parallel_4sa", "Ls", i))
                for o, i in (("off", False), ("on", True))
            ],
            "acc_add_or_adds",
        ),
    ),
    # --- 2. L_r = alpha L_eps + beta L_P beats L_eps (tab geoLoss) ---------------------------
    PairedClaim(
        id="lr-vcs",
        title="L_r beats L_eps alone in VCS",
        matrix="radial_pair_loss",
        quote=_GEO_QUOTE,
        where_in_paper=_SEC64,
        metric="vcs",
        better=LR,
        worse=(LEPS,),
        paper=_geo("vcs"),
        paper_effect=_vs_each(
            GEO,
            [(f"lr {_lr(lr)}", ("Lr+Lbce", lr), ("Leps+Lbce", lr)) for lr in (1e-3, 1e-4)],
            "vcs",
            "%",
        ),
        note="Pairs hold the initial learning rate equal.",
    ),
    PairedClaim(
        id="lr-adds",
        title="L_r beats L_eps alone in ADD(S)",
        matrix="radial_pair_loss",
        quote=_GEO_QUOTE,
        where_in_paper=_SEC64,
        metric=C.SCORE_ACC_ADD_OR_ADDS,
        better=LR,
        worse=(LEPS,),
        paper=_geo("acc_add_or_adds"),
        paper_effect=_vs_each(
            GEO,
            [(f"lr {_lr(lr)}", ("Lr+Lbce", lr), ("Leps+Lbce", lr)) for lr in (1e-3, 1e-4)],
            "acc_add_or_adds",
        ),
        note="Pairs hold the initial learning rate equal.",
    ),
    PairedClaim(
        id="lr-converges-faster",
        title="L_r converges faster than L_eps alone",
        matrix="radial_pair_loss",
        quote=_GEO_QUOTE,
        where_in_paper=_SEC64,
        metric="converge_seconds",
        higher_is_better=False,
        better=LR,
        worse=(LEPS,),
        paper=_geo("convergence_h"),
        paper_effect=_vs_each(
            GEO,
            [(f"lr {_lr(lr)}", ("Lr+Lbce", lr), ("Leps+Lbce", lr)) for lr in (1e-3, 1e-4)],
            "convergence_h",
            "h",
        ),
        note="Ours: seconds until the best validation epoch, summed over the networks; a "
        "network that barely improves has an early best epoch and reads as fast.",
    ),
    PairedClaim(
        id="lr-vcs-at-1e-3",
        title="At initial lr 1e-3, L_r beats L_eps alone in VCS (the paper: doubles it)",
        matrix="radial_pair_loss",
        quote="Performance actually doubles for learning rate 1e-3 in which the network does "
        "not perform well using L_eps.",
        where_in_paper=_SEC64,
        metric="vcs",
        where={"train.lr": 1e-3},
        better=LR,
        worse=(LEPS,),
        paper=_geo("vcs")[::2],
        paper_effect=_vs(GEO, ("Lr+Lbce", 1e-3), ("Leps+Lbce", 1e-3), "vcs", "%"),
        note="The direction is checked, not the factor of 2.",
    ),
    PairedClaim(
        id="lr-1e-4-vcs",
        title="The lower initial lr (1e-4) gives the better VCS, either loss",
        matrix="radial_pair_loss",
        quote="Tab. geoLoss: VCS 87 % at 1e-4 against 45 % at 1e-3 with L_eps, 94 % against "
        "90 % with L_r (best and second marked).",
        where_in_paper=_SEC64,
        metric="vcs",
        better={"train.lr": 1e-4},
        worse=({"train.lr": 1e-3},),
        paper=_geo("vcs"),
        paper_effect=_vs_each(
            GEO,
            [
                (paper.LOSS_NAMES[loss], (loss, 1e-4), (loss, 1e-3))
                for loss in ("Leps+Lbce", "Lr+Lbce")
            ],
            "vcs",
            "%",
        ),
        note="Pairs hold the loss equal. " + _SMOKE_LR,
    ),
    PairedClaim(
        id="lr-1e-4-adds",
        title="The lower initial lr (1e-4) gives the better ADD(S), either loss",
        matrix="radial_pair_loss",
        quote="Tab. geoLoss: ADD(S) 68.2 at 1e-4 against 47.5 at 1e-3 with L_eps, 74.5 "
        "against 73.2 with L_r (best and second marked).",
        where_in_paper=_SEC64,
        metric=C.SCORE_ACC_ADD_OR_ADDS,
        better={"train.lr": 1e-4},
        worse=({"train.lr": 1e-3},),
        paper=_geo("acc_add_or_adds"),
        paper_effect=_vs_each(
            GEO,
            [
                (paper.LOSS_NAMES[loss], (loss, 1e-4), (loss, 1e-3))
                for loss in ("Leps+Lbce", "Lr+Lbce")
            ],
            "acc_add_or_adds",
        ),
        note="Pairs hold the loss equal. " + _SMOKE_LR,
    ),
    PairedClaim(
        id="lr-1e-3-converges-faster",
        title="The higher initial lr (1e-3) converges faster, either loss",
        matrix="radial_pair_loss",
        quote="Tab. geoLoss: convergence 5h at 1e-3 against 8h at 1e-4 with L_eps, 3h "
        "against 4h with L_r (best and second marked).",
        where_in_paper=_SEC64,
        metric="converge_seconds",
        higher_is_better=False,
        better={"train.lr": 1e-3},
        worse=({"train.lr": 1e-4},),
        paper=_geo("convergence_h"),
        paper_effect=_vs_each(
            GEO,
            [
                (paper.LOSS_NAMES[loss], (loss, 1e-3), (loss, 1e-4))
                for loss in ("Leps+Lbce", "Lr+Lbce")
            ],
            "convergence_h",
            "h",
        ),
        note="Pairs hold the loss equal.",
    ),
    # --- 3. about 2^10 votes is best (fig NoofVotes) -----------------------------------------
    RankingClaim(
        id="votes-1024-best-vcs",
        title="M = 2^10 votes gives the best test VCS",
        matrix="num_votes",
        quote=_VOTES_QUOTE,
        where_in_paper=_SEC63,
        metric="vcs",
        axis=_NFG,
        levels=_M,
        best=2**10,
        paper=_VOTES_PAPER,
        paper_effect="best at M = 2^10 (a figure: no numbers)",
    ),
    RankingClaim(
        id="votes-1024-best-adds",
        title="M = 2^10 votes gives the best ADD(S)",
        matrix="num_votes",
        quote=_VOTES_QUOTE,
        where_in_paper=_SEC63,
        metric=C.SCORE_ACC_ADD_OR_ADDS,
        axis=_NFG,
        levels=_M,
        best=2**10,
        paper=_VOTES_PAPER,
        paper_effect="best at M = 2^10 (a figure: no numbers)",
    ),
    PairedClaim(
        id="votes-fewer-hurt-test",
        title="Fewer votes than 2^10 hurt test VCS more than train VCS",
        matrix="num_votes",
        quote="The training VCS is consistently accurate and only drops slightly for 2^11 "
        "votes. However, the testing VCS is significantly worse when there are fewer points.",
        where_in_paper=_SEC63,
        metric="vcs",
        minus="train_vcs",
        better={_NFG: 2**10},
        worse=tuple({_NFG: m} for m in _M if m < 2**10),
        paper=_VOTES_PAPER,
        paper_effect="test VCS much worse below 2^10, train VCS flat (a figure: no numbers)",
        note="Per object and seed: (test VCS - train VCS) at 2^10 minus its mean at 2^7, 2^8 "
        "and 2^9, i.e. the drop in test VCS from 2^10 to fewer votes less the drop in train "
        "VCS. Positive: fewer votes hurt test VCS more.",
    ),
    # --- 4. the backends (tabs descriptors_combined, convergenceTrainableParam) ---------------
    RankingClaim(
        id="pointnet2-top2-adds",
        title="PointNet++ is the best or second-best backend in ADD(S)",
        matrix="backends",
        quote=_DESC_QUOTE,
        where_in_paper=_SEC62,
        metric=C.SCORE_ACC_ADD_OR_ADDS,
        axis="model.backend",
        levels=BACKENDS,
        best="pointnet2",
        top=2,
        paper=_desc("lmo_acc_add_or_adds"),
        paper_effect="best: "
        + _vs(DESC, ("pointnet2", True), ("point_transformer", True), "lmo_acc_add_or_adds")
        + " over the second, ICP on",
        note="The paper says the best (bold in every column of descriptors_combined); per "
        "object (occlinemod_descriptors, ICP on) it is best or second on 8 of 9 columns, so "
        "the claim checked is the top 2. Pairs hold the object and ICP equal.",
    ),
    RankingClaim(
        id="pointnet2-top2-auc",
        title="PointNet++ is the best or second-best backend in ADD-S AUC",
        matrix="backends",
        quote=_DESC_QUOTE,
        where_in_paper=_SEC62,
        metric=C.SCORE_AUC_ADDS,
        axis="model.backend",
        levels=BACKENDS,
        best="pointnet2",
        top=2,
        paper=_desc("ycb_auc_adds"),
        paper_effect="best: "
        + _vs(DESC, ("pointnet2", True), ("point_transformer", True), "ycb_auc_adds")
        + " over the second, ICP on",
        note=_YCB_AUC_NOTE + " Pairs hold the object and ICP equal.",
    ),
    RankingClaim(
        id="point-transformer-top2-adds",
        title="Point Transformer is the best or second-best backend in ADD(S)",
        matrix="backends",
        quote=_DESC_QUOTE,
        where_in_paper=_SEC62,
        metric=C.SCORE_ACC_ADD_OR_ADDS,
        axis="model.backend",
        levels=BACKENDS,
        best="point_transformer",
        top=2,
        paper=_desc("lmo_acc_add_or_adds"),
        paper_effect="second: "
        + _vs(DESC, ("point_transformer", True), ("lppf", True), "lmo_acc_add_or_adds")
        + " over the third, ICP on",
        note="Pairs hold the object and ICP equal.",
    ),
    RankingClaim(
        id="pointnet2-fewest-params",
        title="PointNet++ has the fewest parameters of the backends",
        matrix="backends",
        quote=_PARAMS_QUOTE,
        where_in_paper="Sec. 6.2 Comparison of Backend Feature Descriptors; "
        "Tab. convergenceTrainableParam",
        metric="params",
        higher_is_better=False,
        axis="model.backend",
        levels=BACKENDS,
        best="pointnet2",
        paper=_conv("params_m", "M"),
        paper_effect="fewest: "
        + _vs(CONV, "pointnet2", "point_transformer", "params_m", "M")
        + " against the next",
        note="Ours: parameters of the object's networks at the matrix's preset (model.size); "
        "the paper's: at its own widths.",
    ),
    RankingClaim(
        id="backends-params-order",
        title="The backends rank by parameter count as in the paper",
        matrix="backends",
        quote="Tab. convergenceTrainableParam: PointNet++ 1.8M, Point Transformer 4.7M, "
        "SubdivNet 5.8M, PPF+knn 9.7M, FPFH+knn 9.8M, DGCNN 10.2M.",
        where_in_paper="Supp. Sec. 3 Best 3D Feature Extractor; Tab. convergenceTrainableParam",
        metric="params",
        higher_is_better=False,
        axis="model.backend",
        levels=_BACKENDS_BY_PARAMS,
        paper=_conv("params_m", "M"),
        paper_effect=" < ".join(
            f"{NAMES[b]} {_t(CONV, b, 'params_m')}M" for b in _BACKENDS_BY_PARAMS
        ),
        note="The order claimed: fewest first. Ours at the matrix's preset (model.size).",
    ),
    RankingClaim(
        id="pointnet2-fastest-training",
        title="PointNet++ trains fastest of the backends",
        matrix="backends",
        quote="PointNet++ is also the fastest (w.r.t. training) and the most memory "
        "efficient feature descriptor. It converges in 16h and requires only 1.8M "
        "parameters, compared to 22h convergence time and 4.7M parameters of the Point "
        "Transformers in the second place.",
        where_in_paper="Supp. Sec. 3 Best 3D Feature Extractor; Tab. convergenceTrainableParam",
        metric="train_seconds",
        higher_is_better=False,
        axis="model.backend",
        levels=BACKENDS,
        best="pointnet2",
        paper=_conv("time_h", "h"),
        paper_effect="fastest: "
        + _vs(CONV, "pointnet2", "point_transformer", "time_h", "h")
        + " against the next",
        note="Ours: training seconds of the object's networks (the report's Time column). "
        "Comparable only when the cells trained alike (one job at a time, the same "
        "threads): see reports/README.md for the backends store.",
    ),
    # --- 5. ICP adds a little ADD(S) (results tables) ----------------------------------------
    PairedClaim(
        id="icp-adds",
        title="ICP adds ADD(S) (RCVPose3D, every object)",
        matrix="main_results",
        quote="Tab. resultscombined: RCVPose3D 73.7 LMO ADD(S), with ICP 74.5; Tab. "
        "OccLinemod: ICP raises every object (ape 63 -> 65.7 ... holepuncher 80.7 -> 81.2).",
        where_in_paper="Sec. 5.3 Performance Evaluation; Tabs. resultscombined, OccLinemod",
        metric=C.SCORE_ACC_ADD_OR_ADDS,
        better=ICP_ON,
        worse=(ICP_OFF,),
        paper=(
            (
                "RCVPose3D, LMO ADD(S), ICP off / on",
                _off_on(paper.RESULTS_MEAN, ("RCVPose3D",), "lmo_acc_add_or_adds"),
            ),
        ),
        paper_effect=_vs(
            paper.RESULTS_MEAN, ("RCVPose3D", True), ("RCVPose3D", False), "lmo_acc_add_or_adds"
        ),
        note=_ICP_NOTE,
    ),
    PairedClaim(
        id="icp-auc",
        title="ICP adds ADD-S AUC (RCVPose3D, every object)",
        matrix="main_results",
        quote="Tab. resultscombined: RCVPose3D 96.3 YCB ADD-S AUC, with ICP 96.6.",
        where_in_paper="Sec. 5.3 Performance Evaluation; Tab. resultscombined",
        metric=C.SCORE_AUC_ADDS,
        better=ICP_ON,
        worse=(ICP_OFF,),
        paper=(
            (
                "RCVPose3D, YCB ADD-S AUC, ICP off / on",
                _off_on(paper.RESULTS_MEAN, ("RCVPose3D",), "ycb_auc_adds"),
            ),
        ),
        paper_effect=_vs(
            paper.RESULTS_MEAN, ("RCVPose3D", True), ("RCVPose3D", False), "ycb_auc_adds"
        ),
        note=_ICP_NOTE + " " + _YCB_AUC_NOTE,
    ),
    PairedClaim(
        id="icp-adds-backends",
        title="ICP adds ADD(S) with every backend",
        matrix="backends",
        quote="Tab. descriptors_combined: ICP adds 0.5-0.9 LMO ADD(S) to every backend "
        "(PointNet++ 73.7 -> 74.5 ... SubdivNet 65.4 -> 66.2).",
        where_in_paper=_SEC62,
        metric=C.SCORE_ACC_ADD_OR_ADDS,
        better=ICP_ON,
        worse=(ICP_OFF,),
        paper=_desc("lmo_acc_add_or_adds"),
        paper_effect=_icp_range("lmo_acc_add_or_adds"),
        note="Pairs hold the backend and the object equal.",
    ),
    PairedClaim(
        id="icp-auc-backends",
        title="ICP adds ADD-S AUC with every backend",
        matrix="backends",
        quote="Tab. descriptors_combined: ICP adds 0.2-0.3 YCB ADD-S AUC to every backend "
        "(PointNet++ 96.3 -> 96.6 ... SubdivNet 92.0 -> 92.2).",
        where_in_paper=_SEC62,
        metric=C.SCORE_AUC_ADDS,
        better=ICP_ON,
        worse=(ICP_OFF,),
        paper=_desc("ycb_auc_adds"),
        paper_effect=_icp_range("ycb_auc_adds"),
        note="Pairs hold the backend and the object equal. " + _YCB_AUC_NOTE,
    ),
)


# --- results of a matrix --------------------------------------------------------------------------


@dataclass(frozen=True)
class MatrixResults:
    """One matrix's results table and where it came from.

    ``frame``: one row per cell and object (axis columns by dotted config key, ``obj_id``,
    ``seed``, metric columns). ``axes``: the matrix's declared levels per axis (what a claim
    may name); :func:`from_frame` takes them from the frame itself.
    """

    name: str
    matrix_file: str
    frame: Any
    source: str
    axes: Mapping[str, tuple[Any, ...]]
    notes: tuple[str, ...] = ()


def from_frame(
    name: str, frame: Any, matrix_file: str | None = None, source: str = "(a DataFrame)"
) -> MatrixResults:
    """:class:`MatrixResults` of a bare results table: its axes are its dotted columns,
    their levels the values present."""
    axes = {c: tuple(frame[c].drop_duplicates()) for c in frame.columns if "." in c}
    return MatrixResults(name, matrix_file or f"ablations/{name}.toml", frame, source, axes)


def _read(path: Path) -> Any:
    try:  # the report's reader (old column names upgraded), wherever the report split puts it
        from rcvbench.report import read_results
    except ImportError:
        import pandas as pd

        frame = pd.read_csv(path) if path.suffix == ".csv" else pd.read_parquet(path)
        return C.upgrade_frame(frame)
    return read_results(path)


def results_file(name: str, runs: Path, reports: Path) -> Path | None:
    """Where a matrix's results are: the run store's ``results.parquet``, else the report's
    ``<name>_results.csv``, else one ``<reports>/*/<name>_results.csv`` (a report written
    with ``--out`` into a folder of its own); None when there are none."""
    for path in (runs / name / "results.parquet", reports / f"{name}_results.csv"):
        if path.is_file():
            return path
    found = sorted(reports.glob(f"*/{name}_results.csv"))
    if len(found) > 1:
        raise ClaimError(
            f"{name}: several results files ({', '.join(map(str, found))}): name one with "
            f"--results {name}=PATH"
        )
    return found[0] if found else None


def load_results(
    matrix_path: str | Path,
    runs: str | Path = "runs",
    reports: str | Path = "reports",
    overrides: Mapping[str, str | Path] | None = None,
) -> tuple[str, MatrixResults | None]:
    """(the matrix's name, its results), the results None when it has none yet.
    ``overrides``: matrix name -> results file, read instead of :func:`results_file`'s.

    Rows of cells the matrix no longer has (it was edited since the run) are left out when
    it has rows of current cells; when none of the rows is a current cell (a results file
    from an earlier version of the matrix or of rcvbench), every row is kept and a note
    says so.
    """
    from rcvbench.ablation import expand, load_matrix

    m = load_matrix(matrix_path)
    given = (overrides or {}).get(m.name)
    path = Path(given) if given else results_file(m.name, Path(runs), Path(reports))
    if path is None:
        return m.name, None
    if not path.is_file():
        raise ClaimError(f"{m.name}: results file {path} does not exist")
    frame = _read(path)
    notes: list[str] = []
    if len(frame) and "cell_id" in frame.columns:
        current = frame["cell_id"].isin({c.cell_id for c in expand(m)})
        if current.all():
            pass
        elif current.any():
            notes.append(
                f"left out {int((~current).sum())} of {len(frame)} rows: cells {m.path} no "
                "longer has"
            )
            frame = frame[current]
        else:
            notes.append(
                f"none of its {len(frame)} rows is a cell of the current {m.path} (the matrix "
                "or rcvbench's configs changed since they ran): these are an earlier "
                "version's numbers"
            )
    return m.name, MatrixResults(m.name, str(m.path), frame, str(path), dict(m.axes), tuple(notes))


# --- statistics ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Interval:
    """The mean of ``n`` paired differences and its interval (None without one)."""

    mean: float | None
    lo: float | None
    hi: float | None
    n: int
    method: str
    confidence: float


def mean_interval(diffs: Any, confidence: float = CONFIDENCE) -> Interval:
    """Mean of ``diffs`` ((n,) paired differences) with its ``confidence`` interval: paired
    bootstrap percentile (n >= BOOTSTRAP_MIN_N), paired Student-t (2 <= n < that), none
    (n < 2)."""
    import numpy as np

    d = np.asarray(diffs, dtype=np.float64)
    n = len(d)
    if n == 0:
        return Interval(None, None, None, 0, "no pairs", confidence)
    mean = float(d.mean())
    if n < 2:
        return Interval(mean, None, None, 1, "one pair: no interval", confidence)
    alpha = 1.0 - confidence
    if n < BOOTSTRAP_MIN_N:
        from scipy import stats

        half = float(stats.t.ppf(1 - alpha / 2, n - 1) * d.std(ddof=1) / math.sqrt(n))
        return Interval(mean, mean - half, mean + half, n, "paired t", confidence)
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    means = d[rng.integers(0, n, size=(BOOTSTRAP_RESAMPLES, n))].mean(axis=1)
    lo, hi = np.quantile(means, [alpha / 2, 1 - alpha / 2])
    method = f"paired bootstrap ({BOOTSTRAP_RESAMPLES} resamples, seed {BOOTSTRAP_SEED})"
    return Interval(mean, float(lo), float(hi), n, method, confidence)


def side(iv: Interval, higher_is_better: bool) -> int:
    """+1 when the interval lies wholly on the claimed side of 0, -1 wholly on the other,
    0 when it holds 0 (or there is none)."""
    if iv.lo is None or iv.hi is None:
        return 0
    sign = 1 if higher_is_better else -1
    lo, hi = sorted((sign * iv.lo, sign * iv.hi))
    return 1 if lo > 0 else -1 if hi < 0 else 0


# --- verdicts ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Comparison:
    """One paired comparison: ``better`` (claimed) minus ``worse`` over ``interval.n`` pairs."""

    better: str
    worse: str
    interval: Interval
    mean_better: float | None  # our means over the paired units
    mean_worse: float | None
    unpaired: int  # units on either side without a partner or without a value
    side: int  # +1 significant as claimed, -1 significantly reversed, 0 neither


@dataclass(frozen=True)
class Verdict:
    """A claim's verdict on one matrix's results."""

    claim: Claim
    status: str  # supported | contradicted | inconclusive | not run
    reason: str
    source: str | None = None  # the results file
    comparisons: tuple[Comparison, ...] = ()
    share: float | None = None  # ranking: share of bootstrap resamples where the claim holds
    units: int = 0  # ranking: units having every level
    means: tuple[tuple[str, float | None], ...] = ()  # ranking: our mean per level
    notes: tuple[str, ...] = ()


def _norm(v: Any) -> Any:
    """An axis value as results tables store it: lists as JSON text, numpy as Python."""
    if isinstance(v, list | tuple):
        return json.dumps(list(v))
    return v.item() if hasattr(v, "item") else v


def same_level(x: Any, y: Any) -> bool:
    """Whether two axis values are the same level (floats to rounding, bools only as bools)."""
    x, y = _norm(x), _norm(y)
    if isinstance(x, bool) or isinstance(y, bool):
        return isinstance(x, bool) and isinstance(y, bool) and x == y
    if isinstance(x, int | float) and isinstance(y, int | float):
        return math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-15)
    return x == y


def _label(cell: Mapping[str, Any]) -> str:
    return ", ".join(f"{k} = {_norm(v)}" for k, v in cell.items())


def _rows(frame: Any, cell: Mapping[str, Any]) -> Any:
    mask = None
    for key, value in cell.items():
        m = frame[key].map(lambda x, v=value: same_level(x, v)).astype(bool)
        mask = m if mask is None else mask & m
    return frame if mask is None else frame[mask]


def _check(claim: Claim, r: MatrixResults) -> str | None:
    """Raise ClaimError for what the claim names and the matrix lacks; the reason the claim
    cannot be evaluated yet (cells not run), or None."""
    where = f"claim {claim.id} ({r.matrix_file})"
    for key, values in claim.axes_named().items():
        if key not in r.axes:
            raise ClaimError(
                f"{where}: {key!r} is not an axis of the matrix (axes: {', '.join(r.axes)})"
            )
        for v in values:
            if not any(same_level(v, lv) for lv in r.axes[key]):
                levels = ", ".join(str(_norm(lv)) for lv in r.axes[key])
                raise ClaimError(
                    f"{where}: the matrix has no cell with {key} = {_norm(v)!r} (its levels: "
                    f"{levels})"
                )
    for metric in filter(None, (claim.metric, claim.minus)):
        if metric not in r.frame.columns:
            raise ClaimError(f"{where}: the results {r.source} have no column {metric!r}")
    missing = []
    for key, values in claim.axes_named().items():
        if key not in r.frame.columns:
            return f"the results {r.source} predate the axis {key}"
        missing += [f"{key} = {_norm(v)}" for v in values if not len(_rows(r.frame, {key: v}))]
    if missing:
        return f"cells not run yet: {'; '.join(dict.fromkeys(missing))}"
    return None


def _prepare(claim: Claim, r: MatrixResults, compared: set[str]) -> tuple[Any, list[str], list]:
    """(rows, pairing keys, notes): ``where`` applied, the ICP-free rule, the quantity."""
    notes: list[str] = []
    frame = _rows(r.frame, claim.where)
    named = set(claim.axes_named())
    metrics = {claim.metric, *filter(None, [claim.minus])}
    if ICP_AXIS in frame.columns and ICP_AXIS not in named and metrics <= ICP_FREE:
        levels = list(frame[ICP_AXIS].drop_duplicates())
        keep = False if any(same_level(lv, False) for lv in levels) else levels[0]
        frame = _rows(frame, {ICP_AXIS: keep})
        notes.append(
            f"ICP does not change {claim.quantity}: compared on the {ICP_AXIS} = {keep} cells "
            "only, each network and frame once"
        )
    frame = frame.assign(
        _q=frame[claim.metric] - frame[claim.minus] if claim.minus else frame[claim.metric]
    )
    keys = [c for c in frame.columns if "." in c and c not in compared]
    keys += [k for k in PAIR_KEYS if k in frame.columns and k not in keys]
    return frame, keys, notes


def _per_unit(frame: Any, cell: Mapping[str, Any], keys: list[str]) -> Any:
    """The quantity of ``cell``'s rows, one value per pairing unit (a Series on ``keys``)."""
    rows = _rows(frame, cell)
    return rows.groupby(keys, dropna=False, sort=True)["_q"].mean()


def _compare(
    frame: Any,
    keys: list[str],
    better: Mapping[str, Any],
    worse: Sequence[Mapping[str, Any]],
    higher_is_better: bool,
    confidence: float = CONFIDENCE,
    labels: tuple[str, str] | None = None,
) -> Comparison:
    import pandas as pd

    a = _per_unit(frame, better, keys)
    bs = [_per_unit(frame, w, keys) for w in worse]
    table = pd.concat([a.rename("a"), *(b.rename(f"b{i}") for i, b in enumerate(bs))], axis=1)
    paired = table.dropna()
    b_mean = paired[[f"b{i}" for i in range(len(bs))]].mean(axis=1)
    iv = mean_interval((paired["a"] - b_mean).to_numpy(), confidence)
    better_label, worse_label = labels or (
        _label(better),
        " | ".join(_label(w) for w in worse),
    )
    return Comparison(
        better=better_label,
        worse=worse_label,
        interval=iv,
        mean_better=float(paired["a"].mean()) if len(paired) else None,
        mean_worse=float(b_mean.mean()) if len(paired) else None,
        unpaired=len(table) - len(paired),
        side=side(iv, higher_is_better),
    )


def _fmt(x: float | None, signed: bool = False) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    sign = "+" if signed else ""
    return f"{x:{sign},.0f}" if abs(x) >= 1000 else f"{x:{sign}.2f}"


def _interval_text(iv: Interval) -> str:
    if iv.mean is None:
        return "no pairs"
    if iv.lo is None:
        return f"{_fmt(iv.mean, True)} (n = 1, no interval)"
    return (
        f"{_fmt(iv.mean, True)} [{_fmt(iv.lo, True)}, {_fmt(iv.hi, True)}] "
        f"({iv.method}, n = {iv.n})"
    )


def _evaluate_paired(claim: PairedClaim, r: MatrixResults) -> Verdict:
    frame, keys, notes = _prepare(claim, r, set(claim.better))
    cmp = _compare(frame, keys, claim.better, claim.worse, claim.higher_is_better)
    if cmp.unpaired:
        notes.append(f"{cmp.unpaired} units without a partner or a value left out")
    iv = cmp.interval
    status = {1: SUPPORTED, -1: CONTRADICTED, 0: INCONCLUSIVE}[cmp.side]
    better = "higher" if claim.higher_is_better else "lower"
    if iv.n == 0:
        reason = "no pair has a value on both sides"
    elif iv.n == 1:
        reason = f"one pair ({_fmt(iv.mean, True)}): no interval (more objects or seeds)"
    elif status == INCONCLUSIVE:
        reason = f"the interval holds 0: {_interval_text(iv)}"
    else:
        on = "the claimed" if status == SUPPORTED else "the other"
        reason = f"the interval excludes 0 on {on} side ({better} is better): {_interval_text(iv)}"
    return Verdict(claim, status, reason, r.source, (cmp,), notes=tuple([*r.notes, *notes]))


def _ranking_share(frame: Any, claim: RankingClaim, keys: list[str]) -> tuple[float | None, int]:
    """(share of bootstrap resamples of the complete units in which the claim holds on the
    means, ties against it; the number of complete units)."""
    import numpy as np
    import pandas as pd

    per = [_per_unit(frame, {claim.axis: lv}, keys).rename(i) for i, lv in enumerate(claim.levels)]
    units = pd.concat(per, axis=1).dropna().to_numpy(dtype=np.float64)
    n = len(units)
    if n < 2:
        return None, n
    sign = 1.0 if claim.higher_is_better else -1.0
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    means = sign * units[rng.integers(0, n, size=(BOOTSTRAP_RESAMPLES, n))].mean(axis=1)
    if claim.best is None:
        holds = np.all(means[:, :-1] > means[:, 1:], axis=1)
    else:
        c = claim.levels.index(claim.best)
        rivals = np.delete(means, c, axis=1) >= means[:, c : c + 1]
        holds = rivals.sum(axis=1) < claim.top
    return float(holds.mean()), n


def _evaluate_ranking(claim: RankingClaim, r: MatrixResults) -> Verdict:
    frame, keys, notes = _prepare(claim, r, {claim.axis})
    lv = claim.levels
    L = len(lv)
    if claim.best is None:
        pairs = [(i, j) for i in range(L) for j in range(i + 1, L)]
    else:
        c = lv.index(claim.best)
        pairs = [(c, j) for j in range(L) if j != c]
    confidence = 1.0 - (1.0 - CONFIDENCE) / len(pairs)
    comps = tuple(
        _compare(
            frame,
            keys,
            {claim.axis: lv[i]},
            [{claim.axis: lv[j]}],
            claim.higher_is_better,
            confidence,
            labels=(str(_norm(lv[i])), str(_norm(lv[j]))),
        )
        for i, j in pairs
    )
    share, units = _ranking_share(frame, claim, keys)
    means = tuple(
        (str(_norm(v)), _finite_mean(_per_unit(frame, {claim.axis: v}, keys))) for v in lv
    )
    beats = sum(cmp.side == 1 for cmp in comps)
    beaten = sum(cmp.side == -1 for cmp in comps)
    rule = f"{len(pairs)} comparisons, each at {100 * confidence:.4g} % (Bonferroni)"
    if claim.best is None:
        adjacent = [cmp for (i, j), cmp in zip(pairs, comps) if j == i + 1]
        if beaten:
            status, reason = CONTRADICTED, f"{beaten} pair(s) significantly reversed ({rule})"
        elif all(cmp.side == 1 for cmp in adjacent):
            status, reason = SUPPORTED, f"every adjacent pair significantly in order ({rule})"
        else:
            n_in = sum(cmp.side == 1 for cmp in adjacent)
            status = INCONCLUSIVE
            reason = f"{n_in} of {len(adjacent)} adjacent pairs significantly in order ({rule})"
    else:
        k = claim.top
        counts = f"beats {beats} of {L - 1} significantly, beaten by {beaten} ({rule})"
        if beaten >= k:
            status = CONTRADICTED
        elif beats >= L - k:
            status = SUPPORTED
        else:
            status = INCONCLUSIVE
        reason = counts
    return Verdict(
        claim,
        status,
        reason,
        r.source,
        comps,
        share=share,
        units=units,
        means=means,
        notes=tuple([*r.notes, *notes]),
    )


def _finite_mean(s: Any) -> float | None:
    s = s.dropna()
    return float(s.mean()) if len(s) else None


def evaluate_claim(claim: Claim, results: MatrixResults | None) -> Verdict:
    """The verdict of ``claim`` on its matrix's ``results`` (None: not run)."""
    if results is None:
        return Verdict(
            claim,
            NOT_RUN,
            f"no results yet: run `rcvbench ablate {claim.matrix_file}`",
        )
    pending = _check(claim, results)
    if pending:
        return Verdict(claim, NOT_RUN, pending, results.source, notes=results.notes)
    if isinstance(claim, PairedClaim):
        return _evaluate_paired(claim, results)
    if isinstance(claim, RankingClaim):
        return _evaluate_ranking(claim, results)
    raise TypeError(f"claim {claim.id}: unknown kind {type(claim).__name__}")


def evaluate_claims(
    results_by_matrix: Mapping[str, MatrixResults | Any | None],
    claims: Sequence[Claim] = CLAIMS,
) -> list[Verdict]:
    """Every claim's verdict. ``results_by_matrix``: matrix name -> its results
    (:class:`MatrixResults`, a bare results DataFrame, or None when not run; a matrix not
    in the mapping is not run either)."""
    out = []
    for claim in claims:
        r = results_by_matrix.get(claim.matrix)
        if r is not None and not isinstance(r, MatrixResults):
            r = from_frame(claim.matrix, r)
        out.append(evaluate_claim(claim, r))
    return out


# --- the report ---------------------------------------------------------------------------------

RULES = f"""\
- **Pairs.** A claim compares cells of one matrix by their axis values. Rows are paired
  when they agree on every other axis, on the object and on the seed; the effect is the
  mean over pairs of (claimed better − claimed worse), in the metric's units. Metrics ICP
  does not change (mIoU, VCS, training facts) are compared on the ICP-off cells only, so
  a network and its frames count once.
- **Interval.** 95 %: a percentile bootstrap of the pairs ({BOOTSTRAP_RESAMPLES} resamples,
  generator seed {BOOTSTRAP_SEED}) from {BOOTSTRAP_MIN_N} pairs on, a paired Student-t
  interval for 2-{BOOTSTRAP_MIN_N - 1} pairs, none for one pair.
- **Paired verdict.** *supported*: the interval lies wholly on the claimed side of 0;
  *contradicted*: wholly on the other; *inconclusive*: it holds 0 (every pair tied counts
  as holding 0) or there is no interval.
- **Ranking verdict.** The claimed level against each other level (an order: every pair),
  each interval at 1 − 0.05 / m for m comparisons (Bonferroni). Top k of L levels:
  *contradicted* when k or more levels beat it significantly, *supported* when it beats
  at least L − k significantly. Order: *contradicted* when a pair is significantly
  reversed, *supported* when every adjacent pair is significantly in order. "share": the
  share of {BOOTSTRAP_RESAMPLES} bootstrap resamples of the units that have every level
  in which the claim holds on the means (ties count against it).
- **not run**: the matrix has no results yet, or the claimed cells have not run.
"""


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _ours_text(v: Verdict) -> str:
    """The effect in one line (the summary's "ours" column)."""
    if v.status == NOT_RUN or not v.comparisons:
        return "-"
    if isinstance(v.claim, PairedClaim):
        return _interval_text(v.comparisons[0].interval)
    share = "-" if v.share is None else f"{v.share:.2f}"
    return f"{v.reason.split(' (')[0]}; share {share} ({v.units} units)"


def _summary_rows(verdicts: Sequence[Verdict]) -> list[str]:
    lines = [
        "| # | claim | matrix | verdict | paper | ours (effect [95 % interval], n) | results |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for i, v in enumerate(verdicts, 1):
        c = v.claim
        lines.append(
            f"| {i} | [{_md_cell(c.title)}](#{c.id}) | `{c.matrix}` | **{v.status}** | "
            f"{_md_cell(c.paper_effect or '-')} | {_md_cell(_ours_text(v))} | "
            f"{'`' + v.source + '`' if v.source else '-'} |"
        )
    return lines


def _checked_line(c: Claim) -> str:
    better = "higher" if c.higher_is_better else "lower"
    held = f"; held fixed: {_label(c.where)}" if c.where else ""
    if isinstance(c, PairedClaim):
        worse = " and ".join(f"`{_label(w)}`" for w in c.worse)
        mean = " (their mean)" if len(c.worse) > 1 else ""
        what = f"`{_label(c.better)}` against {worse}{mean}"
    else:
        assert isinstance(c, RankingClaim)
        levels = ", ".join(str(_norm(v)) for v in c.levels)
        what = (
            f"`{c.axis}` = {_norm(c.best)} among the top {c.top} of {levels}"
            if c.best is not None
            else f"`{c.axis}` in the order {levels}"
        )
    return f"- Checked: {what}, by `{c.quantity}` ({better} is better){held}."


def _comparison_table(v: Verdict) -> list[str]:
    if not v.comparisons:
        return []
    lines = [
        "",
        "  | better (claimed) | worse | ours: better / worse | difference [interval] | n | "
        "unpaired |",
        "  | --- | --- | --- | --- | --- | --- |",
    ]
    for cmp in v.comparisons:
        iv = cmp.interval
        ci = "-" if iv.lo is None else f"[{_fmt(iv.lo, True)}, {_fmt(iv.hi, True)}]"
        mark = {1: " ✓", -1: " ✗", 0: ""}[cmp.side]
        lines.append(
            f"  | {_md_cell(cmp.better)} | {_md_cell(cmp.worse)} | {_fmt(cmp.mean_better)} / "
            f"{_fmt(cmp.mean_worse)} | {_fmt(iv.mean, True)} {ci}{mark} | {iv.n} | "
            f"{cmp.unpaired} |"
        )
    iv = v.comparisons[0].interval
    lines.append(
        f"\n  Intervals at {100 * iv.confidence:.4g} %: {iv.method}"
        + ("" if len(v.comparisons) == 1 else " (each row by its own n)")
        + ". ✓ significant as claimed, ✗ significantly reversed."
    )
    return lines


def _claim_section(i: int, v: Verdict) -> list[str]:
    c = v.claim
    lines = [
        f'<a id="{c.id}"></a>',
        f"### {i}. {c.title}",
        "",
        f"> {c.quote}",
        "",
        f"— {c.where_in_paper} · claim `{c.id}` · matrix `{c.matrix_file}`",
        "",
        f"- **Verdict: {v.status}**: {v.reason}.",
        _checked_line(c),
        f"- Paper: {c.paper_effect or '-'}.",
        "- The paper's numbers: "
        + ("; ".join(f"{label} {value}" for label, value in c.paper) or "-")
        + ".",
    ]
    if v.means:
        ours = ", ".join(f"{label} {_fmt(m)}" for label, m in v.means)
        share = "" if v.share is None else f"; claim holds in {v.share:.2f} of resamples"
        lines.append(f"- Ours (means over units): {ours} ({v.units} complete units{share}).")
    lines += _comparison_table(v)
    if v.source:
        lines.append(f"- Results: `{v.source}`.")
    lines += [f"- Note: {n}." for n in v.notes]
    if c.note:
        lines.append(f"- About the claim: {c.note}")
    return [*lines, ""]


def claims_markdown(verdicts: Sequence[Verdict], command: str = "rcvbench claims") -> str:
    """``reports/claims.md``: the rules, a summary table, then each claim with the paper's
    sentence, its numbers, our verdict, effect, interval, n and results file."""
    counts = {
        s: sum(v.status == s for v in verdicts)
        for s in (SUPPORTED, CONTRADICTED, INCONCLUSIVE, NOT_RUN)
    }
    sources = sorted({v.source for v in verdicts if v.source})
    lines = [
        "# The paper's claims, checked",
        "",
        f"Generated by `{command}` (`rcvbench.claims`) from the ablation results; do not "
        "edit by hand. Each claim is a sentence or table of the paper "
        "(`shared/paper/rcvpose3d.tex`) tested on one matrix's results.",
        "",
        f"{len(verdicts)} claims: "
        + ", ".join(f"{n} {s}" for s, n in counts.items())
        + ". Results read: "
        + (", ".join(f"`{s}`" for s in sources) if sources else "none")
        + ".",
        "",
        "## How a verdict is reached",
        "",
        RULES,
        "## Summary",
        "",
        *_summary_rows(verdicts),
        "",
        "## The claims",
        "",
    ]
    for i, v in enumerate(verdicts, 1):
        lines += _claim_section(i, v)
    return "\n".join(lines).rstrip() + "\n"


def verdict_line(v: Verdict) -> str:
    """One line per verdict, for the terminal."""
    return f"{v.status:>12}  {v.claim.id:<28} {v.reason}"


# --- the command -----------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``rcvbench claims`` arguments (the CLI verb calls this and :func:`run`)."""
    p.add_argument(
        "matrix",
        type=Path,
        nargs="*",
        help="matrix files (default: every matrix a claim names, ablations/<name>.toml)",
    )
    p.add_argument("--runs", type=Path, default=Path("runs"), help="run store root")
    p.add_argument("--reports", type=Path, default=Path("reports"), help="report folder")
    p.add_argument(
        "--results",
        action="append",
        default=[],
        metavar="NAME=PATH",
        help="a matrix's results file (results.parquet or <name>_results.csv), instead of "
        "the run store's or the report's",
    )
    p.add_argument("--out", type=Path, default=Path("reports/claims.md"), help="Markdown file")


def _overrides(items: Sequence[str]) -> dict[str, Path]:
    out = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise ClaimError(f"--results {item!r}: expected NAME=PATH (e.g. backends=x.csv)")
        out[name] = Path(path)
    return out


def run(args: argparse.Namespace) -> int:
    """Evaluate the claims on the named matrices' results; print and write ``args.out``."""
    from rcvbench.config import atomic_write_text

    overrides = _overrides(args.results)
    paths = list(args.matrix) or [Path(f) for f in dict.fromkeys(c.matrix_file for c in CLAIMS)]
    results: dict[str, MatrixResults | None] = {}
    for path in paths:
        name, res = load_results(path, args.runs, args.reports, overrides)
        results[name] = res
    unused = sorted(set(overrides) - set(results))
    if unused:
        raise ClaimError(f"--results names matrices not given: {', '.join(unused)}")
    claims = [c for c in CLAIMS if c.matrix in results]
    for name in results:
        if not any(c.matrix == name for c in claims):
            print(f"note: no claim is tested on {name}", file=sys.stderr)
    verdicts = evaluate_claims(results, claims)
    for v in verdicts:
        print(verdict_line(v))
    command = "rcvbench claims " + " ".join(
        [*(str(p) for p in args.matrix), *(f"--results {r}" for r in args.results)]
    )
    atomic_write_text(args.out, claims_markdown(verdicts, command.strip()))
    print(f"{args.out}: {len(verdicts)} claims")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rcvbench.claims [matrix ...]``; an error users cause exits 2."""
    p = argparse.ArgumentParser(prog="rcvbench claims", description=__doc__.splitlines()[0])
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run(args)
    except RcvbenchError as e:
        print(f"rcvbench claims: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
