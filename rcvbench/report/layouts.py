"""The paper's tables as layouts: for each, its row header columns, its value columns (the
paper's column and our result column) and its rows (the paper's row and the config values
that pick our cells). See the package docstring for how a layout is filled."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from rcvbench import columns as C
from rcvbench import paper


@dataclass(frozen=True)
class Col:
    """One value column: the paper's column key and our result column."""

    label: str
    paper: str | None  # column key of the paper table (None: ours only)
    metric: str | None = None  # our results column; None -> the row's metric
    benchmark: str | None = None  # ours only on this benchmark (lmo | ycbv); None: always
    rank: int = 1  # +1 higher is better, -1 lower is better, 0 not ranked
    scale: float = 1.0  # ours x scale (e.g. MB -> GB)
    digits: int = 1
    suffix: str = ""  # printed after our value (units where ours differ from the paper's)
    paper_suffix: str = ""
    obj_index: int | None = None  # per-object column: our i-th object


@dataclass(frozen=True)
class Row:
    """One row: its header cells, the paper row key, and the config values picking ours."""

    labels: tuple[str, ...]
    paper: Any = None  # row key in the paper table; None: no paper line
    select: dict[str, Any] | None = None  # None: no ours line
    metric: str | None = None  # our results column for columns without their own
    group: Any = None  # best/second are ranked among rows of the same group


@dataclass(frozen=True)
class Layout:
    name: str  # paper.TABLES key (or "NoofVotes")
    title: str
    header: tuple[str, ...]
    columns: tuple[Col, ...]
    rows: tuple[Row, ...]
    benchmark: str | None = None  # only in reports of this benchmark
    per_object: bool = False
    notes: tuple[str, ...] = ()
    # Print the transpose, like the paper: a paper and an ours line per column (metric), a
    # value column per row; the rows' labels become a header row (equal neighbours span)
    # and, for further header levels, a line each.
    metrics_as_rows: bool = False


YES, NO = "✓", "✗"
ARCH_LABELS = {
    "parallel_4sa": "Parallel (4SA)",
    "parallel_6sa": "Parallel (6SA)",
    "cascade": "Cascade",
}
LOSS_LABELS = {"Ls": "L_s", "Lr+Lbce": "L_r + L_bce", "Leps+Lbce": "L_eps + L_bce"}


# Our cells for "RCVPose3D" rows: the paper's method (cascade, PointNet++); for the backend,
# loss and votes ablations: the cascade (the architecture those experiments vary inside).
RCVPOSE3D = {"model.architecture": "cascade", "model.backend": "pointnet2"}
CASCADE = {"model.architecture": "cascade"}


def _icp(flag: bool) -> str:
    return YES if flag else NO


def _e2e_combined() -> Layout:
    cols = (
        Col("mIoU train", "miou_train", C.TRAIN_MIOU),
        Col("mIoU test", "miou_test", C.MIOU),
        Col("VCS train", "vcs_train", C.TRAIN_VCS),
        Col("VCS test", "vcs_test", C.VCS),
    )
    rows = tuple(
        Row(
            (
                "Parallel" if arch == "parallel" else "Cascade",
                "L_r, L_bce" if arch == "cascade" else LOSS_LABELS[loss],
            ),
            (arch, loss),
            {"model.architecture": arch, "loss.name": loss},
        )
        for arch, loss in paper.E2E_VS_S2S_COMBINED.rows
    )
    return Layout(
        "e2evs2s_combined", paper.E2E_VS_S2S_COMBINED.caption, ("Architecture", "Loss"), cols, rows
    )


def _e2e_lmo() -> Layout:
    cols = (
        Col("ADD(S)", "acc_add_or_adds", C.SCORE_ACC_ADD_OR_ADDS),
        Col(
            "memory",
            "memory_gb",
            C.MEMORY_MB,
            rank=0,
            scale=1 / 1024,
            digits=2,
            suffix=" GB",
            paper_suffix=" GB",
        ),
        Col(
            "capacity",
            "params_m",
            C.PARAMS,
            rank=0,
            scale=1e-6,
            digits=3,
            suffix="M",
            paper_suffix="M",
        ),
        Col("fps", "fps", C.FPS, rank=0),
    )
    rows = []
    for arch, loss, icp in paper.E2E_VS_S2S_LMO.rows:
        ours = "parallel" if arch.startswith("parallel_4") else arch if arch == "cascade" else None
        select = {"model.architecture": ours, "loss.name": loss, "eval.icp": icp} if ours else None
        loss_label = "L_r, L_bce" if arch == "cascade" else LOSS_LABELS[loss]
        rows.append(Row((ARCH_LABELS[arch], loss_label, _icp(icp)), (arch, loss, icp), select))
    return Layout(
        "e2evs2s_occLINEMOD",
        paper.E2E_VS_S2S_LMO.caption,
        ("Architecture", "Loss", "ICP"),
        cols,
        tuple(rows),
        notes=(
            "Ours has one Parallel network (ED_SM, the preset's width) on the "
            "Parallel (4SA) rows; Parallel (6SA) is the paper's only.",
            "Memory: ours is the training process's peak (CUDA max allocated on a GPU, else "
            "CPU peak RSS), the paper's is GPU memory; fps: ours on the machine that ran the "
            "cell (ICP included where on).",
        ),
    )


def _descriptors_combined() -> Layout:
    cols = (
        Col("LMO ADD(S)", "lmo_acc_add_or_adds", C.SCORE_ACC_ADD_OR_ADDS, benchmark="lmo"),
        Col("YCB ADD-S AUC", "ycb_auc_adds", C.SCORE_AUC_ADDS, benchmark="ycbv"),
        Col("YCB ADD(S) AUC", "ycb_auc_add_or_adds", C.SCORE_AUC_ADD_OR_ADDS, benchmark="ycbv"),
    )
    rows = tuple(
        Row(
            (paper.BACKEND_NAMES[b], _icp(icp)),
            (b, icp),
            {**CASCADE, "model.backend": b, "eval.icp": icp},
        )
        for b, icp in paper.DESCRIPTORS_COMBINED.rows
    )
    return Layout(
        "descriptors_combined",
        paper.DESCRIPTORS_COMBINED.caption,
        ("3D Descriptors", "ICP"),
        cols,
        rows,
    )


def _geo_loss() -> Layout:
    cols = (
        Col(
            "convergence time",
            "convergence_h",
            C.CONVERGE_SECONDS,
            rank=-1,
            suffix=" s",
            paper_suffix="h",
        ),
        Col("VCS", "vcs", C.VCS, paper_suffix="%"),
        Col("ADD(S)", "acc_add_or_adds", C.SCORE_ACC_ADD_OR_ADDS),
    )
    rows = tuple(
        Row(
            (LOSS_LABELS[loss], f"{lr:g}"),
            (loss, lr),
            {**CASCADE, "loss.name": loss, "train.lr": lr},
        )
        for loss, lr in paper.GEO_LOSS.rows
    )
    return Layout(
        "geoLoss",
        paper.GEO_LOSS.caption,
        ("Loss", "initial learning rate"),
        cols,
        rows,
        notes=("Our convergence time: seconds until the best epoch, summed over the networks.",),
        metrics_as_rows=True,
    )


def _convergence_params() -> Layout:
    cols = (
        Col("Time", "time_h", C.TRAIN_SECONDS, rank=-1, suffix=" s", paper_suffix="h"),
        Col(
            "# Parameters",
            "params_m",
            C.PARAMS,
            rank=-1,
            scale=1e-6,
            digits=3,
            suffix="M",
            paper_suffix="M",
        ),
    )
    rows = tuple(
        Row((paper.BACKEND_NAMES[b],), b, {**CASCADE, "model.backend": b})
        for b in paper.CONVERGENCE_PARAMS.rows
    )
    return Layout(
        "convergenceTrainableParam",
        paper.CONVERGENCE_PARAMS.caption,
        ("3D Descriptor",),
        cols,
        rows,
        notes=(
            "Ours: training seconds of all networks of an object (the "
            "preset's epochs); parameters of all its networks.",
        ),
    )


def _object_cols(names: tuple[str, ...], symmetric: frozenset[str]) -> tuple[Col, ...]:
    cols = [Col(f"{n}{'*' if n in symmetric else ''}", n, obj_index=i) for i, n in enumerate(names)]
    return (*cols, Col("Mean", "mean"))


def _occ_linemod() -> Layout:
    modes = {m: mode for mode, ms in paper.OCC_LINEMOD_MODES.items() for m in ms}
    rows = []
    for method in paper.OCC_LINEMOD.rows:
        select = (
            {**RCVPOSE3D, "eval.icp": method.endswith("+ICP")}
            if method.startswith("RCVPose3D")
            else None
        )
        rows.append(Row((modes[method], method), method, select, C.SCORE_ACC_ADD_OR_ADDS))
    return Layout(
        "occLINEMOD",
        paper.OCC_LINEMOD.caption,
        ("Mode", "Method"),
        _object_cols(paper.LMO_OBJECTS, paper.LMO_SYMMETRIC),
        tuple(rows),
        benchmark="lmo",
        per_object=True,
    )


def _occ_linemod_descriptors() -> Layout:
    rows = tuple(
        Row(
            (paper.BACKEND_NAMES[b], _icp(icp)),
            (b, icp),
            {**CASCADE, "model.backend": b, "eval.icp": icp},
            C.SCORE_ACC_ADD_OR_ADDS,
        )
        for b, icp in paper.OCC_LINEMOD_DESCRIPTORS.rows
    )
    return Layout(
        "occlinemod_descriptors",
        paper.OCC_LINEMOD_DESCRIPTORS.caption,
        ("Descriptors", "ICP"),
        _object_cols(paper.LMO_OBJECTS, paper.LMO_SYMMETRIC),
        rows,
        benchmark="lmo",
        per_object=True,
    )


YCB_METRICS = {
    "auc_adds": ("ADD-S AUC", C.SCORE_AUC_ADDS),
    "auc_add_or_adds": ("ADD(S) AUC", C.SCORE_AUC_ADD_OR_ADDS),
}


def _ycb() -> Layout:
    rows = []
    for refine, metric, method in paper.YCB.rows:
        label, ours = YCB_METRICS[metric]
        select = {**RCVPOSE3D, "eval.icp": refine} if method == "RCVPose3D" else None
        shown = "RCVPose3D+ICP" if method == "RCVPose3D" and refine else method
        rows.append(
            Row(
                ("Yes" if refine else "No", label, shown),
                (refine, metric, method),
                select,
                ours,
                group=(refine, metric),
            )
        )
    return Layout(
        "YCB",
        paper.YCB.caption,
        ("Refine", "Metric", "Method"),
        _object_cols(paper.YCB_OBJECTS, paper.YCB_SYMMETRIC),
        tuple(rows),
        benchmark="ycbv",
        per_object=True,
    )


def _ycb_descriptors() -> Layout:
    rows = tuple(
        Row(
            ("Yes" if refine else "No", YCB_METRICS[metric][0], paper.BACKEND_NAMES[b]),
            (refine, metric, b),
            {**CASCADE, "model.backend": b, "eval.icp": refine},
            YCB_METRICS[metric][1],
            group=(refine, metric),  # the paper ranks within each block
        )
        for refine, metric, b in paper.YCB_DESCRIPTORS.rows
    )
    return Layout(
        "ycb_descriptors",
        paper.YCB_DESCRIPTORS.caption,
        ("Refine", "Metric", "Descriptor"),
        _object_cols(paper.YCB_OBJECTS, paper.YCB_SYMMETRIC),
        rows,
        benchmark="ycbv",
        per_object=True,
    )


def _results_mean() -> Layout:
    modes = {m: mode for mode, ms in paper.RESULTS_MEAN_MODES.items() for m in ms}
    cols = (
        Col("YCB ADD(S) AUC", "ycb_auc_add_or_adds", C.SCORE_AUC_ADD_OR_ADDS, benchmark="ycbv"),
        Col("YCB ADD-S AUC", "ycb_auc_adds", C.SCORE_AUC_ADDS, benchmark="ycbv"),
        Col("LMO ADD(S)", "lmo_acc_add_or_adds", C.SCORE_ACC_ADD_OR_ADDS, benchmark="lmo"),
    )
    rows = tuple(
        Row(
            (modes[method], method, _icp(refine)),
            (method, refine),
            {**RCVPOSE3D, "eval.icp": refine} if method == "RCVPose3D" else None,
        )
        for method, refine in paper.RESULTS_MEAN.rows
    )
    return Layout(
        "results_mean", paper.RESULTS_MEAN.caption, ("Mode", "Method", "Refine?"), cols, rows
    )


def _num_votes() -> Layout:
    fig = paper.NUM_VOTES
    cols = (
        Col("VCS train", None, C.TRAIN_VCS),
        Col("VCS test", None, C.VCS),
        Col("ADD(S)", None, C.SCORE_ACC_ADD_OR_ADDS),
    )
    rows = tuple(
        Row((f"2^{int(math.log2(m))} = {m}",), None, {**CASCADE, "data.n_foreground": m})
        for m in fig.m_values
    )
    return Layout(
        "NoofVotes",
        "Impact of number of votes M on accuracy (VCS and ADD(S))",
        ("M",),
        cols,
        rows,
        notes=(
            f"The paper gives this curve only as an image (tested on "
            f"{fig.object}); its text: best M = {fig.best_m}; {fig.note}.",
        ),
    )


LAYOUTS = {
    "results_mean": _results_mean,
    "e2evs2s_combined": _e2e_combined,
    "e2evs2s_occLINEMOD": _e2e_lmo,
    "descriptors_combined": _descriptors_combined,
    "geoLoss": _geo_loss,
    "convergenceTrainableParam": _convergence_params,
    "occLINEMOD": _occ_linemod,
    "occlinemod_descriptors": _occ_linemod_descriptors,
    "YCB": _ycb,
    "ycb_descriptors": _ycb_descriptors,
    "NoofVotes": _num_votes,
}


def layout(name: str) -> Layout:
    return LAYOUTS[name]()


def report_layouts(m: Any) -> list[Layout]:
    """The layouts of the matrix's tables that belong to its benchmark."""
    lays = [layout(name) for name in m.tables]
    return [lay for lay in lays if lay.benchmark in (None, m.benchmark)]
