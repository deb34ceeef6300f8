"""The paper's claims as data (:data:`CLAIMS`), each with the paper's own numbers beside
it, formatted from the tables of :mod:`rcvbench.paper`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from rcvbench import columns as C
from rcvbench import paper
from rcvbench.claims.claim import ICP_AXIS, Claim, PairedClaim, RankingClaim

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
_FEWER_VOTES = tuple({_NFG: m} for m in _M if m < 2**10)  # the paper's "fewer points"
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
        id="votes-fewer-worse-test-vcs",
        title="Fewer votes than 2^10 give a worse test VCS",
        matrix="num_votes",
        quote="However, the testing VCS is significantly worse when there are fewer points.",
        where_in_paper=_SEC63,
        metric="vcs",
        better={_NFG: 2**10},
        worse=_FEWER_VOTES,
        paper=_VOTES_PAPER,
        paper_effect="test VCS much worse below 2^10 (a figure: no numbers)",
        note="Per object and seed: test VCS at 2^10 minus its mean at 2^7, 2^8 and 2^9. The "
        "next claim asks whether that drop exceeds the train VCS's.",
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
        worse=_FEWER_VOTES,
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
