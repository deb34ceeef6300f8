"""Reports: an ablation's results laid out like the paper's tables, beside the paper's numbers.

:func:`render` turns a matrix and its ``results.parquet`` (one row per cell and object, see
:func:`rcvbench.ablation.gather`) into Markdown and LaTeX text; :func:`write_report` writes
``reports/<matrix>.md``, ``reports/<matrix>.tex``, the results it was built from as
``reports/<matrix>_results.csv`` (``runs/`` is local to the machine that ran the matrix;
the CSV keeps every number, unrounded, beside the tables) and the figures in
``reports/<matrix>_figures/`` (PNG and PDF): per-object bars, training curves, the runtime
breakdown, the votes curve, and viewer snapshots of a good and a failed frame when the cells
were recorded.

How a table is filled (our decisions where the paper is silent):

- Every paper table has a :class:`Layout`: its row header columns, its value columns (each
  naming the paper column and our result column), and its rows (each naming the paper row
  key and the config values that select our cells). A row prints as a ``paper`` line (the
  published numbers with the paper's own bold/underline) and an ``ours`` line. Where the
  paper prints metrics as rows (geoLoss), ``Layout.metrics_as_rows`` prints the transpose:
  a paper and an ours line per metric, a column per row, marks ranked along each line.
- Our value of a row and column: the matching result rows, averaged over objects per seed
  (per-object columns: that object), then over seeds: the mean, and with several seeds the
  95% interval half-width of the mean (Student t), printed ``mean ± half``.
- Best and second best among our lines are marked as the paper marks them: bold and
  underline (Markdown ``**x**`` and ``<u>x</u>``); a column with fewer than two distinct
  values is not marked.
- Per-object columns: our objects are not LM-O's or YCB-V's. Column i holds our i-th object
  (sorted obj_ids) beside the paper's i-th object, for layout only; the header says so.
  A ``*`` marks symmetric objects (ADD-S): after the paper's name the paper's, after our
  obj_id ours (the gathered ``symmetric`` column).
- A partial run (fewer cells with results than the matrix has) says so in the header;
  its missing cells print ``-``, and where a table's rows of ours have results for
  different objects, its means over objects take only the objects they all have (a note
  under the table names them): a mean over other objects would not compare.
- A column of the other benchmark (YCB columns on an LM-O run) shows ``-`` for ours.
- "ADD(S)" means our ``score_acc_add_or_adds``: ADD(S) accuracy at 10% of the diameter
  with the cell's ICP setting; AUC columns likewise (``score_auc_add_or_adds`` ADD(S),
  ``score_auc_adds`` ADD-S: names from :mod:`rcvbench.columns`). Results of an older
  rcvbench, under the old names, are read through :func:`read_results`. "train" mIoU/VCS
  are the best epoch's validation on held-out frames of the training split. Memory is the
  training process's peak (CUDA max allocated on a GPU, else CPU peak RSS), the paper's is
  GPU memory.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rcvbench import columns as C
from rcvbench import paper, report_curves
from rcvbench.config import RecordConfig, atomic_write_bytes, atomic_write_text, to_dict
from rcvbench.errors import RecordingError

# --- layouts ----------------------------------------------------------------------------------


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
        Col("mIoU train", "miou_train", "train_miou"),
        Col("mIoU test", "miou_test", "miou"),
        Col("VCS train", "vcs_train", "train_vcs"),
        Col("VCS test", "vcs_test", "vcs"),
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
            "memory_mb",
            rank=0,
            scale=1 / 1024,
            digits=2,
            suffix=" GB",
            paper_suffix=" GB",
        ),
        Col(
            "capacity",
            "params_m",
            "params",
            rank=0,
            scale=1e-6,
            digits=3,
            suffix="M",
            paper_suffix="M",
        ),
        Col("fps", "fps", "fps", rank=0),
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
            "converge_seconds",
            rank=-1,
            suffix=" s",
            paper_suffix="h",
        ),
        Col("VCS", "vcs", "vcs", paper_suffix="%"),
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
        Col("Time", "time_h", "train_seconds", rank=-1, suffix=" s", paper_suffix="h"),
        Col(
            "# Parameters",
            "params_m",
            "params",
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
        Col("VCS train", None, "train_vcs"),
        Col("VCS test", None, "vcs"),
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


# --- our numbers ------------------------------------------------------------------------------


def read_results(path: str | Path) -> Any:
    """An ablation's results (the store's ``results.parquet``, or a report's
    ``<matrix>_results.csv``) as a DataFrame, accuracy columns under their current names
    (an older rcvbench wrote ``score_add_s_auc`` for ``score_auc_add_or_adds`` and so on:
    :func:`rcvbench.columns.upgrade_frame`)."""
    import pandas as pd

    path = Path(path)
    frame = pd.read_csv(path) if path.suffix == ".csv" else pd.read_parquet(path)
    return C.upgrade_frame(frame)


@dataclass(frozen=True)
class Stat:
    """Our value of one table cell: mean over seeds, 95% half-width (0 for one seed), n."""

    mean: float
    half: float = 0.0
    n: int = 1


def ci95(values: list[float]) -> Stat:
    """Mean and the Student-t 95% interval half-width of the mean of ``values``."""
    import numpy as np
    from scipy import stats

    a = np.asarray(values, dtype=np.float64)
    if len(a) < 2:
        return Stat(float(a.mean()), 0.0, len(a))
    half = stats.t.ppf(0.975, len(a) - 1) * a.std(ddof=1) / math.sqrt(len(a))
    return Stat(float(a.mean()), float(half), len(a))


def _cell_value(v: Any) -> Any:
    """How an axis value is stored in results.parquet (lists as JSON text)."""
    return json.dumps(v) if isinstance(v, list | tuple) else v


def select(results: Any, base: dict[str, Any], where: dict[str, Any]) -> Any:
    """Result rows whose config has every ``where`` value (axis column, else the base)."""
    df = results
    for key, value in where.items():
        if key in df.columns:
            df = df[df[key] == _cell_value(value)]
        elif base.get(key) != value:
            return df.iloc[0:0]
    return df


def our_value(df: Any, metric: str, obj_id: int | None = None) -> Stat | None:
    """Objects (or only ``obj_id``) -> seeds -> :class:`Stat`; None when nothing matches."""
    if df is None or len(df) == 0 or metric not in df.columns:
        return None
    if obj_id is not None:
        df = df[df["obj_id"] == obj_id]
    per_seed = []
    for _, seed_rows in df.groupby("seed", sort=True):
        per_obj = seed_rows.groupby("obj_id")[metric].mean()
        per_obj = per_obj[per_obj.notna()]
        if len(per_obj):
            per_seed.append(float(per_obj.mean()))
    return ci95(per_seed) if per_seed else None


def column_objects(m: Any, results: Any) -> list[int | None]:
    """Our obj_id under each of the benchmark's per-object paper columns.

    A real BOP root: the paper's own objects by BOP id (LM-O 1, 5, 6, ...; YCB-V 1..21).
    The synthetic dataset: our i-th object (sorted ids) under the paper's i-th, for layout.
    """
    names = paper.LMO_OBJECTS if m.benchmark == "lmo" else paper.YCB_OBJECTS
    ids = paper.LMO_OBJ_IDS if m.benchmark == "lmo" else paper.YCB_OBJ_IDS
    if m.dataset != "synthetic":
        return [ids[n] for n in names]
    ours = sorted(int(o) for o in results["obj_id"].unique()) if len(results) else []
    return [ours[i] if i < len(ours) else None for i in range(len(names))]


def symmetric_objects(results: Any) -> frozenset[int]:
    """Our obj_ids scored with ADD-S (the ``symmetric`` column; none when it is absent)."""
    if not len(results) or "symmetric" not in results.columns:
        return frozenset()
    flags = results["symmetric"].fillna(False).astype(bool)
    return frozenset(int(o) for o in results.loc[flags, "obj_id"].unique())


# --- the table model, shared by both renderers ----------------------------------------------


@dataclass
class Line:
    labels: list[str]
    source: str  # "paper" | "ours"
    cells: list[tuple[str, str]] = field(default_factory=list)  # (text, mark)


@dataclass
class TableText:
    layout: Layout
    header: list[str]
    lines: list[Line]
    notes: list[str] = field(default_factory=list)  # about these results (the layout's: always)


def build_table(
    lay: Layout,
    results: Any,
    base: dict[str, Any],
    benchmark: str,
    objects: list[int | None],
    synthetic: bool = True,
) -> TableText:
    """Fill ``lay`` with the paper's numbers and ours (marks included).

    objects: our obj_id under each per-object column (:func:`column_objects`).
    """
    table = paper.TABLES.get(lay.name)
    header = [*lay.header, "source"]
    symmetric = symmetric_objects(results)
    for c in lay.columns:
        if c.obj_index is not None and synthetic:
            ours = objects[c.obj_index]
            name = "-" if ours is None else f"obj_{ours}{'*' if ours in symmetric else ''}"
            header.append(f"{c.label} / ours {name}")
        else:
            header.append(c.label)
    lines: list[Line] = []
    ours_stats: list[tuple[Line, list[Stat | None], Any]] = []
    by_row: list[dict[str, Line]] = []  # each row's lines by source
    row_dfs = {i: select(results, base, r.select) for i, r in enumerate(lay.rows) if r.select}
    common, notes = _common_objects(row_dfs.values())
    for i, row in enumerate(lay.rows):
        by_row.append({})
        if row.paper is not None and table is not None:
            line = Line(list(row.labels), "paper")
            for c in lay.columns:
                v = table.rows[row.paper][c.paper]
                text = v.text + (c.paper_suffix if v.value is not None else "")
                line.cells.append((text, v.mark))
            lines.append(line)
            by_row[-1]["paper"] = line
        if row.select is not None:
            line = Line(list(row.labels), "ours")
            by_row[-1]["ours"] = line
            df = row_dfs[i]
            mean_df = df if common is None else df[df["obj_id"].isin(common)]
            stats = []
            for c in lay.columns:
                metric = c.metric or row.metric
                ok = c.benchmark in (None, benchmark) and metric is not None
                obj = None if c.obj_index is None else objects[c.obj_index]
                if c.obj_index is not None and obj is None:
                    ok = False
                stats.append(our_value(mean_df if obj is None else df, metric, obj) if ok else None)
            ours_stats.append((line, stats, row.group))
            lines.append(line)
    for j, c in enumerate(lay.columns):
        for group in dict.fromkeys(g for *_, g in ours_stats):
            members = [(line, stats) for line, stats, g in ours_stats if g == group]
            marks = _marks([stats[j] for _, stats in members], c.rank)
            for (line, stats), mark in zip(members, marks):
                line.cells.append((_format(stats[j], c), mark))
    if lay.metrics_as_rows:
        return _metrics_as_rows(lay, by_row, notes)
    return TableText(lay, header, lines, notes)


def _common_objects(row_dfs: Any) -> tuple[set[int] | None, list[str]]:
    """The objects every row of ours with results has, when the rows differ (a partial run:
    a mean over other objects would not compare), with the note saying so; else None."""
    sets = [set(int(o) for o in df["obj_id"].unique()) for df in row_dfs if len(df)]
    if not sets or all(s_ == sets[0] for s_ in sets):
        return None, []
    common = set.intersection(*sets)
    names = ", ".join(f"obj_{o}" for o in sorted(common)) or "none"
    return common, [
        f"Ours, over objects: only those every row of ours has results for ({names}); "
        "the rows have different objects (a partial run)."
    ]


def _metrics_as_rows(lay: Layout, by_row: list[dict[str, Line]], notes: list[str]) -> TableText:
    """The transpose of a filled table; marks stay as ranked among a column's rows."""
    header = [lay.header[0], "source", *(row.labels[0] for row in lay.rows)]
    levels = enumerate(lay.header[1:], 1)  # further header levels: a line each
    lines = [Line([h], "", [(row.labels[i], "") for row in lay.rows]) for i, h in levels]
    for j, c in enumerate(lay.columns):
        for source in ("paper", "ours"):
            if any(source in got for got in by_row):
                cells = [got[source].cells[j] if source in got else ("", "") for got in by_row]
                lines.append(Line([c.label], source, cells))
    return TableText(lay, header, lines, notes)


def _format(s: Stat | None, c: Col) -> str:
    if s is None or not math.isfinite(s.mean):
        return "-"
    text = f"{s.mean * c.scale:.{c.digits}f}"
    if s.n > 1:
        text += f" ± {s.half * c.scale:.{c.digits}f}"
    return text + c.suffix


def _marks(stats: list[Stat | None], rank: int) -> list[str]:
    """Marks "best" / "second" for the top two distinct values; "" elsewhere."""
    values = [round(s.mean, 6) if s is not None and math.isfinite(s.mean) else None for s in stats]
    distinct = sorted({v for v in values if v is not None}, reverse=rank > 0)
    if rank == 0 or len(distinct) < 2:
        return [""] * len(stats)
    return ["best" if v == distinct[0] else "second" if v == distinct[1] else "" for v in values]


def _n_labels(t: TableText) -> int:
    """Header cells before the value columns (row labels and source)."""
    return 2 if t.layout.metrics_as_rows else len(t.layout.header) + 1


def _header_spans(t: TableText) -> list[tuple[str, int]]:
    """Header cells and their widths: equal neighbouring value headers are one spanning cell."""
    n = _n_labels(t)
    spans = [(h, 1) for h in t.header[:n]]
    for h in t.header[n:]:
        if len(spans) > n and spans[-1][0] == h:
            spans[-1] = (h, spans[-1][1] + 1)
        else:
            spans.append((h, 1))
    return spans


def _blank_repeats(lines: list[Line]) -> list[list[str]]:
    """Row labels with leading repeats blanked, like the paper's multirow cells."""
    out, prev = [], None
    for line in lines:
        labels = list(line.labels)
        if prev is not None:
            for i, (a, b) in enumerate(zip(labels, prev)):
                if a != b:
                    break
                labels[i] = ""
        out.append(labels)
        prev = line.labels
    return out


# --- Markdown ---------------------------------------------------------------------------------


def _md_mark(text: str, mark: str) -> str:
    return f"**{text}**" if mark == "best" else f"<u>{text}</u>" if mark == "second" else text


def table_markdown(t: TableText) -> str:
    out = [f"### {t.layout.name}: {t.layout.title}", ""]
    for note in (*t.layout.notes, *t.notes):
        out += [f"_{note}_", ""]
    header = [cell for h, n in _header_spans(t) for cell in (h, *[""] * (n - 1))]
    out.append("| " + " | ".join(header) + " |")
    out.append("|" + "|".join("---" for _ in t.header) + "|")
    for labels, line in zip(_blank_repeats(t.lines), t.lines):
        cells = [_md_mark(text, mark) for text, mark in line.cells]
        out.append("| " + " | ".join([*labels, line.source, *cells]) + " |")
    return "\n".join(out) + "\n"


# --- LaTeX ------------------------------------------------------------------------------------

_TEX_ESCAPES = {
    "&": r"\&",
    "%": r"\%",
    "_": r"\_",
    "#": r"\#",
    "$": r"\$",
    "^": r"\^{}",
    "✓": r"\checkmark",
    "✗": r"\xmark",
    "±": r"$\pm$",
}
_TEX_LOSSES = {
    "L_s": r"$\mathcal{L}_{s}$",
    "L_r + L_bce": r"$\mathcal{L}_{r}+\mathcal{L}_{bce}$",
    "L_eps + L_bce": r"$\mathcal{L}_{\epsilon}+\mathcal{L}_{bce}$",
    "L_r, L_bce": r"$\mathcal{L}_{r}$, $\mathcal{L}_{bce}$",
}


def tex_escape(text: str) -> str:
    if text in _TEX_LOSSES:
        return _TEX_LOSSES[text]
    return "".join(_TEX_ESCAPES.get(ch, ch) for ch in text)


def _tex_mark(text: str, mark: str) -> str:
    text = tex_escape(text)
    return (
        rf"\textbf{{{text}}}"
        if mark == "best"
        else rf"\underline{{{text}}}"
        if mark == "second"
        else text
    )


def table_latex(t: TableText, matrix_name: str) -> str:
    n_labels = _n_labels(t)
    spec = "|".join(["l"] * n_labels + ["c"] * (len(t.header) - n_labels))
    spans = _header_spans(t)
    header = []
    for i, (h, n) in enumerate(spans):
        rule = "|" if i + 1 < len(spans) else ""
        header.append(
            tex_escape(h) if n == 1 else rf"\multicolumn{{{n}}}{{c{rule}}}{{{tex_escape(h)}}}"
        )
    caption = tex_escape(f"{t.layout.title} (ours, {matrix_name}, beside the paper's numbers)")
    label = paper.TABLES[t.layout.name].label if t.layout.name in paper.TABLES else "fig:NoofVotes"
    out = [
        rf"% {t.layout.name}: regenerated beside the paper's \ref{{{label}}}",
        *[f"% {note}" for note in t.notes],
        r"\begin{table}[t]",
        r"\centering",
        r"\resizebox{\linewidth}{!}{",
        rf"\begin{{tabular}}{{{spec}}}",
        r"\hline",
        " & ".join(header) + r" \\ \hline\hline",
    ]
    blanked = _blank_repeats(t.lines)
    for i, (labels, line) in enumerate(zip(blanked, t.lines)):
        cells = [_tex_mark(text, mark) for text, mark in line.cells]
        end = r" \\ \hline" if i + 1 == len(t.lines) or blanked[i + 1][0] else r" \\"
        out.append(" & ".join([*map(tex_escape, labels), line.source, *cells]) + end)
    out += [
        r"\end{tabular}}",
        rf"\caption{{{caption}}}",
        rf"\label{{tab:ours-{matrix_name}-{t.layout.name}}}",
        r"\end{table}",
    ]
    return "\n".join(out) + "\n"


# --- the whole report ------------------------------------------------------------------------


def cells_markdown(m: Any, results: Any) -> str:
    """Every cell: its axis values and the matrix's metrics (mean over its objects)."""
    metrics = [k for k in m.metrics if k in results.columns]
    axes = [k for k in m.axes if k in results.columns]
    if not len(results) or not metrics:
        return ""
    out = [
        "### all cells (ours; mean over each cell's objects)",
        "",
        "| cell | " + " | ".join(axes + metrics) + " |",
        "|" + "|".join("---" for _ in range(1 + len(axes) + len(metrics))) + "|",
    ]
    for cid, rows in results.groupby("cell_id", sort=False):
        vals = [str(rows.iloc[0][k]) for k in axes]
        vals += [f"{rows[k].mean():.4g}" for k in metrics]
        out.append(f"| {cid} | " + " | ".join(vals) + " |")
    return "\n".join(out) + "\n"


def report_layouts(m: Any) -> list[Layout]:
    """The layouts of the matrix's tables that belong to its benchmark."""
    lays = [layout(name) for name in m.tables]
    return [lay for lay in lays if lay.benchmark in (None, m.benchmark)]


def header_lines(m: Any, results: Any, cells_total: int | None = None) -> list[str]:
    """The report's preamble; cells_total: the matrix's cell count, to say when a run is
    partial (None: not known, nothing said)."""
    base = m.base_config()
    objects = sorted(int(o) for o in results["obj_id"].unique()) if len(results) else []
    bench = "LM-O" if m.benchmark == "lmo" else "YCB-V"
    names = paper.LMO_OBJECTS if m.benchmark == "lmo" else paper.YCB_OBJECTS
    cells = results["cell_id"].nunique() if len(results) else 0
    seeds = sorted(results["seed"].unique().tolist()) if len(results) else []
    compared = f"compared with the paper's {bench} numbers" if m.tables else "no paper table"
    lines = [
        f"Matrix `{m.name}` ({Path(m.path).name}): {m.description}".rstrip(": "),
        f"Preset `{base.preset}`, dataset `{m.dataset_label}`, {compared}; {cells} cells "
        f"with results, seeds {seeds}, objects {objects}.",
    ]
    if cells_total is not None and cells < cells_total:
        lines.append(
            f"**A partial run: {cells} of the matrix's {cells_total} cells have results**; "
            f"the tables show those and `-` for the rest (`rcvbench ablate {m.path}` "
            "resumes the run)."
        )
    if base.preset != "paper":
        lines.append(
            f"**These are `{base.preset}`-preset numbers** (CPU-sized networks and epochs): they "
            "exercise the pipeline, they do not reproduce the paper's experiment."
        )
    if m.tables:
        lines += _pairing_lines(m, objects, bench, names)
    lines += [
        "With several seeds ours is mean ± the 95% interval half-width (Student t).",
        f"Regenerate: `rcvbench ablate {m.path}` then `rcvbench report {m.path}`.",
    ]
    return lines


def _pairing_lines(m: Any, objects: list[int], bench: str, names: tuple[str, ...]) -> list[str]:
    """How our objects and rows sit beside the paper's."""
    if m.dataset == "synthetic":
        mapped = ", ".join(f"obj_{o} beside {n}" for o, n in zip(objects, names))
        pairing = (
            f"Our objects are the synthetic dataset's (ours: obj_1..obj_"
            f"{m.base_config().synth.n_objects}), NOT {bench}'s: per-object columns pair them "
            f"by position for layout only ({mapped or 'none'})."
        )
        if any(lay.per_object for lay in report_layouts(m)):
            pairing += (
                " In their headers `*` marks a symmetric object (scored with ADD-S): the "
                "paper's after its name, ours after our obj_id."
            )
    else:
        pairing = f"Per-object columns hold the paper's objects by their BOP ids in {bench}."
    return [
        pairing,
        "Each row shows the paper's published numbers (its own bold = best, underline = "
        "second) and ours; among ours, bold = best and underline = second best.",
    ]


def render(m: Any, results: Any, cells_total: int | None = None) -> tuple[str, str]:
    """(Markdown, LaTeX) of the matrix's tables for ``results`` (pure: no files);
    cells_total: see :func:`header_lines`."""
    base = _flat(to_dict(m.base_config()))
    objects = column_objects(m, results)
    synthetic = m.dataset == "synthetic"
    tables = [
        build_table(lay, results, base, m.benchmark, objects, synthetic)
        for lay in report_layouts(m)
    ]
    head = header_lines(m, results, cells_total)
    md = [f"# {m.name}", "", *[f"{line}  " for line in head], ""]
    md += [table_markdown(t) for t in tables]
    if report_curves.is_learning_curve(results):
        md += [report_curves.curve_markdown(results)]
    md += [cells_markdown(m, results)]
    tex = [
        r"% generated by rcvbench report; needs \usepackage{graphicx}",
        *[f"% {line}" for line in head],
        r"\providecommand{\xmark}{$\times$}",
        r"\providecommand{\checkmark}{$\surd$}",
        "",
    ]
    tex += [table_latex(t, m.name) for t in tables]
    return "\n".join(md), "\n".join(tex)


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


@dataclass
class ReportFiles:
    markdown: Path
    latex: Path
    results: Path
    figures: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def write_report(
    m: Any,
    results: Any,
    out_dir: str | Path = "reports",
    store_root: str | Path | None = None,
    figures: bool = True,
    cells_total: int | None = None,
) -> ReportFiles:
    """Write ``<out_dir>/<name>.md``, ``.tex``, ``_results.csv`` (``results``, one row per
    cell and object) and figures in ``<out_dir>/<name>_figures/``.

    The figure folder ends up holding exactly this report's figures: files an earlier
    report made that this one does not (a snapshot no longer drawn) are removed.
    """
    out_dir = Path(out_dir)
    md, tex = render(m, results, cells_total)
    files = ReportFiles(
        out_dir / f"{m.name}.md", out_dir / f"{m.name}.tex", out_dir / f"{m.name}_results.csv"
    )
    if figures and len(results):
        fig_dir = out_dir / f"{m.name}_figures"
        files.figures, files.notes = make_figures(m, results, fig_dir, store_root)
        _remove_stale_figures(fig_dir, files.figures)
        md += "\n## Figures\n\n"
        md += "".join(
            f"![{p.stem}]({fig_dir.name}/{p.name})\n\n" for p in files.figures if p.suffix == ".png"
        )
        md += "".join(f"- {note}\n" for note in files.notes)
    atomic_write_text(files.results, results.to_csv(index=False))
    atomic_write_text(files.markdown, md)
    atomic_write_text(files.latex, tex)
    return files


def _remove_stale_figures(fig_dir: Path, keep: list[Path]) -> None:
    """Delete the PNG/PDF files in fig_dir that are not in keep (written before the report
    text, so a report never points at a removed file)."""
    kept = {p.name for p in keep}
    for p in fig_dir.glob("*"):
        if p.suffix in (".png", ".pdf") and p.name not in kept:
            p.unlink(missing_ok=True)


# --- figures ----------------------------------------------------------------------------------

STAGES = ("segment", "sample", "regress", "vote", "fit", "icp")
# Readability limits, for every matrix however large: a legend lists at most MAX_LEGEND
# series (the rest drawn grey, counted in one entry), a bar chart holds MAX_BARS bars per
# panel in up to MAX_BAR_COLUMNS panels, and no figure is taller than MAX_HEIGHT_IN inches.
MAX_LEGEND = 16
MAX_BARS = 40
MAX_BAR_COLUMNS = 3
MAX_HEIGHT_IN = 10.0
OTHERS_COLOUR = "0.75"


def _colours(n: int) -> list[Any]:
    """n distinct colours: matplotlib's cycle up to 10, tab20 up to 20, then a colormap."""
    import matplotlib.pyplot as plt

    if n <= 10:
        return [f"C{i}" for i in range(n)]
    if n <= 20:
        return list(plt.get_cmap("tab20").colors[:n])
    return [plt.get_cmap("turbo")(i / max(n - 1, 1)) for i in range(n)]


def _legend_keys(labels: list[str]) -> tuple[list[str], int]:
    """The labels a legend lists (the first MAX_LEGEND, or MAX_LEGEND - 1 and an "others"
    entry) and how many are left out of it."""
    if len(labels) <= MAX_LEGEND:
        return labels, 0
    return labels[: MAX_LEGEND - 1], len(labels) - (MAX_LEGEND - 1)


def _variant_label(row: Any, axes: list[str]) -> str:
    return ", ".join(f"{k.split('.')[-1]}={row[k]}" for k in axes) or "all"


def _save(fig: Any, out: Path, name: str) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext, meta in (("png", {"Software": None}), ("pdf", {"CreationDate": None})):
        buf = io.BytesIO()
        fig.savefig(buf, format=ext, dpi=120, bbox_inches="tight", metadata=meta)
        atomic_write_bytes(out / f"{name}.{ext}", buf.getvalue())
        paths.append(out / f"{name}.{ext}")
    return paths


def make_figures(
    m: Any, results: Any, out: Path, store_root: str | Path | None
) -> tuple[list[Path], list[str]]:
    """Every figure the data allows; returns (files, notes on what could not be drawn)."""
    import matplotlib

    matplotlib.use("Agg")
    files, notes = [], []
    want = set(m.figures) or {"per_object", "runtime", "votes", "training_curves", "snapshots"}
    axes = [k for k in m.axes if k in results.columns]
    if "learning_curve" in want and report_curves.is_learning_curve(results):
        files += report_curves.fig_learning_curve(results, out, _save)
    if "per_object" in want:
        files += fig_per_object(m, results, axes, out)
    if "runtime" in want:
        files += fig_runtime(results, axes, out)
    if "votes" in want and "data.n_foreground" in results.columns:
        files += fig_votes(results, out)
    if store_root is not None:
        if "training_curves" in want:
            files += fig_training(Path(store_root), out)
        if "snapshots" in want and m.record:
            shot_files, shot_notes = snapshots(Path(store_root), results, out)
            files += shot_files
            notes += shot_notes
    return files, notes


def fig_per_object(m: Any, results: Any, axes: list[str], out: Path) -> list[Path]:
    """Bars of our ADD(S) per object and variant; the paper's RCVPose3D+ICP as markers."""
    import matplotlib.pyplot as plt

    fig = per_object_figure(m, results, axes)
    paths = _save(fig, out, "per_object")
    plt.close(fig)
    return paths


def per_object_figure(m: Any, results: Any, axes: list[str]) -> Any:
    """The per-object figure (:func:`fig_per_object`); at most MAX_LEGEND legend entries."""
    import matplotlib.pyplot as plt
    import numpy as np

    objects = sorted(results["obj_id"].unique())
    series = per_object_series(results, axes)
    width = 0.8 / max(len(series), 1)
    fig, ax = plt.subplots(figsize=(min(max(6, len(objects) * 1.2), 24), 3.5))
    x = np.arange(len(objects))
    shown, others = _legend_keys(list(series))
    colours = _colours(len(shown))
    for i, (label, by_object) in enumerate(series.items()):
        values = [by_object.get(o, np.nan) for o in objects]
        named = i < len(shown)
        colour = colours[i] if named else OTHERS_COLOUR
        tag = label if named else (f"{others} more variants" if i == len(shown) else None)
        ax.bar(x + i * width, values, width, label=tag, color=colour)
    table, key = (
        (paper.OCC_LINEMOD, "RCVPose3D+ICP")
        if m.benchmark == "lmo"
        else (paper.YCB, (True, "auc_add_or_adds", "RCVPose3D"))
    )
    under = dict(zip(column_objects(m, results), table.columns[:-1]))  # our obj -> column
    ref = [table.value(key, under[o]) if o in under else np.nan for o in objects]
    ax.plot(
        x + 0.4 - width / 2,
        ref,
        "k_",
        markersize=18,
        label="paper RCVPose3D+ICP (its object at this position)",
    )
    ax.set_xticks(x + 0.4 - width / 2, [f"obj_{o}" for o in objects])
    ax.set_ylabel("ADD(S) %" if m.benchmark == "lmo" else "ADD(S) AUC %")
    ax.set_title(f"{m.name}: per object (ours are synthetic objects)")
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside, not over
    return fig


def per_object_series(results: Any, axes: list[str]) -> dict[str, dict[int, float]]:
    """The per-object figure's bars: variant label -> {obj_id: mean ADD(S) score}.

    A variant is a combination of the axes other than ``data.objects``: where a matrix
    sweeps the objects (backends does), the object is the bar's position, not a series of
    its own. Seeds and the cells of one variant on one object are averaged.
    """
    series_axes = [a for a in axes if a != "data.objects"]
    labels = [_variant_label(row, series_axes) for _, row in results.iterrows()]
    scores = results.assign(_label=labels).groupby(["_label", "obj_id"], sort=False)
    means = scores[C.SCORE_ACC_ADD_OR_ADDS].mean()
    out: dict[str, dict[int, float]] = {}
    for (label, obj_id), value in means.items():
        out.setdefault(label, {})[int(obj_id)] = float(value)
    return out


def fig_runtime(results: Any, axes: list[str], out: Path) -> list[Path]:
    """Stacked bars of the per-stage inference time (ms per frame) of every variant."""
    import matplotlib.pyplot as plt

    fig = runtime_figure(results, axes)
    paths = _save(fig, out, "runtime")
    plt.close(fig)
    return paths


def runtime_series(results: Any, axes: list[str]) -> Any:
    """Per-stage ms per frame (columns ``t_<stage>_ms``) of each variant, one row per
    variant label: a combination of the axes other than ``data.objects`` (a matrix that
    sweeps the objects averages over them, as per_object does), in first-seen order."""
    series_axes = [a for a in axes if a != "data.objects"]
    labels = [_variant_label(row, series_axes) for _, row in results.iterrows()]
    cols = [f"t_{s}_ms" for s in STAGES if f"t_{s}_ms" in results.columns]
    frame = results.assign(_label=labels)
    return frame.groupby("_label", sort=False)[cols].mean()


def runtime_figure(results: Any, axes: list[str]) -> Any:
    """The runtime figure: horizontal stacked bars, at most MAX_BARS to a panel (more
    variants: up to MAX_BAR_COLUMNS panels side by side), never taller than MAX_HEIGHT_IN."""
    import matplotlib.pyplot as plt

    per_variant = runtime_series(results, axes)
    n = len(per_variant)
    ncols = min(MAX_BAR_COLUMNS, max(1, -(-n // MAX_BARS)))  # beyond: thinner bars
    rows_per = -(-n // ncols) if n else 1
    height = min(MAX_HEIGHT_IN, 1.0 + 0.22 * rows_per)
    fig, axs = plt.subplots(1, ncols, figsize=(7 * ncols, height), squeeze=False, sharex=True)
    fontsize = 7 if rows_per <= 30 else 5
    for c, ax in enumerate(axs[0]):
        chunk = per_variant.iloc[c * rows_per : (c + 1) * rows_per]
        y = list(range(len(chunk)))  # numeric positions: category axes are slow at scale
        left = [0.0] * len(chunk)
        for stage in STAGES:
            col = f"t_{stage}_ms"
            if col in chunk.columns:
                vals = chunk[col].fillna(0).tolist()
                ax.barh(y, vals, left=left, label=stage, color=f"C{STAGES.index(stage)}")
                left = [a + b for a, b in zip(left, vals)]
        ax.set_yticks(y, list(chunk.index), fontsize=fontsize)
        ax.set_ylim(len(chunk) - 0.5, -0.5)  # the matrix's first variant on top
        ax.set_xlabel("ms per frame (measured on the run's machine)")
    objects = "mean over objects; " if "data.objects" in axes else ""
    axs[0][0].set_title(f"runtime breakdown ({objects}{n} variants)", fontsize=9)
    handles, labels = axs[0][0].get_legend_handles_labels()
    fig.legend(
        handles, labels, fontsize=6, ncol=len(STAGES), loc="lower center", bbox_to_anchor=(0.5, 1)
    )
    fig.tight_layout()
    return fig


def fig_votes(results: Any, out: Path) -> list[Path]:
    """VCS (train, test) and ADD(S) against the number of votes M (Fig. NoofVotes)."""
    import matplotlib.pyplot as plt

    g = results.groupby("data.n_foreground").mean(numeric_only=True).sort_index()
    fig, ax = plt.subplots(figsize=(5, 3.2))
    for col, label in (
        ("train_vcs", "VCS train"),
        ("vcs", "VCS test"),
        (C.SCORE_ACC_ADD_OR_ADDS, "ADD(S)"),
    ):
        ax.plot(g.index, g[col], "o-", label=label)
    ax.axvline(paper.NUM_VOTES.best_m, color="k", ls=":", label="paper's best M")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("number of votes M")
    ax.set_ylabel("%")
    ax.legend(fontsize=7)
    paths = _save(fig, out, "votes")
    plt.close(fig)
    return paths


def _manifest(store_root: Path) -> list[dict[str, Any]]:
    """The store's ``cells.json`` (every cell's id, values, group and config); [] without one."""
    manifest = store_root / "cells.json"
    return json.loads(manifest.read_text()) if manifest.exists() else []


def training_variants(store_root: Path) -> dict[str, str]:
    """Training group id -> its variant: the axis values it trains with, leaving out the
    evaluation axes (a group's cells differ only in those) and ``data.objects`` (the
    curves of one variant's objects are drawn as one band); "all" when nothing is left."""
    variants: dict[str, str] = {}
    for cell in _manifest(store_root):
        trained = [
            str(v)
            for k, v in cell["values"].items()
            if not k.startswith("eval.") and k != "data.objects"
        ]
        variants.setdefault(cell["group"], " ".join(trained) or "all")
    return variants


def training_series(store_root: Path) -> dict[str, dict[str, list[list[dict[str, Any]]]]]:
    """{network: {variant: [history rows of one (group, object)], ...}} of every trained
    group under ``store_root/train`` (:func:`training_variants`; a group absent from
    cells.json is its own variant, by its id)."""
    variants = training_variants(store_root)
    out: dict[str, dict[str, list[list[dict[str, Any]]]]] = {}
    for path in sorted((store_root / "train").glob("*/history.json")):
        variant = variants.get(path.parent.name, path.parent.name[:6])
        for _obj, nets in json.loads(path.read_text()).items():
            for network, rows in nets.items():
                if rows:
                    out.setdefault(network, {}).setdefault(variant, []).append(rows)
    return out


def _band(curves: list[list[dict[str, Any]]], key: str, scale: float = 1.0):
    """(epochs, mean, low, high) of ``key`` over curves, per epoch (those that have it)."""
    import numpy as np

    by_epoch: dict[int, list[float]] = {}
    for rows in curves:
        for r in rows:
            v = r.get(key)
            if v is not None and math.isfinite(v):
                by_epoch.setdefault(int(r["epoch"]), []).append(scale * v)
    epochs = sorted(by_epoch)
    vals = [np.asarray(by_epoch[e]) for e in epochs]
    return (
        epochs,
        [v.mean() for v in vals],
        [v.min() for v in vals],
        [v.max() for v in vals],
    )


def training_figure(store_root: Path) -> Any:
    """Validation score and training loss per epoch: a row of two panels per network (ED_S,
    ED_M, ED_SM), one line per variant (mean over its objects, their range shaded), one
    legend of at most MAX_LEGEND entries. None when nothing was trained."""
    import matplotlib.pyplot as plt

    series = training_series(store_root)
    if not series:
        return None
    networks = [n for n in ("ed_s", "ed_m", "ed_sm") if n in series] + sorted(
        n for n in series if n not in ("ed_s", "ed_m", "ed_sm")
    )
    variants = list(dict.fromkeys(v for n in networks for v in series[n]))
    shown, others = _legend_keys(variants)
    colour = dict(zip(shown, _colours(len(shown))))
    height = min(MAX_HEIGHT_IN, 0.6 + 2.4 * len(networks))
    fig, axs = plt.subplots(len(networks), 2, figsize=(10, height), squeeze=False)
    banded = False
    for row, network in enumerate(networks):
        ax_s, ax_l = axs[row]
        for variant, curves in series[network].items():
            c = colour.get(variant, OTHERS_COLOUR)
            for ax, key, scale in ((ax_s, "score", 100.0), (ax_l, "train_loss", 1.0)):
                epochs, mean, low, high = _band(curves, key, scale)
                ax.plot(epochs, mean, ".-", color=c, ms=3, lw=1.2 if variant in colour else 0.6)
                if len(curves) > 1:
                    ax.fill_between(epochs, low, high, color=c, alpha=0.15, lw=0)
                    banded = True
        ax_s.set_ylabel(f"{network.upper()}\nvalidation % (mIoU / VCS)", fontsize=8)
        ax_l.set_ylabel("training loss", fontsize=8)
        ax_l.set_yscale("log")
    for ax in axs[-1]:
        ax.set_xlabel("epoch")
    handles = [plt.Line2D([], [], color=colour[v], marker=".", label=v) for v in shown]
    if others:
        handles.append(plt.Line2D([], [], color=OTHERS_COLOUR, label=f"{others} more variants"))
    shaded = ": mean over each variant's objects, their range shaded" if banded else ""
    fig.suptitle(f"training{shaded}", fontsize=9)
    fig.legend(handles=handles, fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.tight_layout()
    return fig


def fig_training(store_root: Path, out: Path) -> list[Path]:
    """The training curves figure (:func:`training_figure`), if anything was trained."""
    import matplotlib.pyplot as plt

    fig = training_figure(store_root)
    if fig is None:
        return []
    paths = _save(fig, out, "training_curves")
    plt.close(fig)
    return paths


def snapshot_picks(store_root: Path, results: Any) -> dict[str, tuple[str, int]]:
    """{kind: (cell_id, frame)} to picture: ``good``, the first correct frame with 3D detail
    (:func:`rcvbench.recording.select_detail_frames` with the cell's ``record`` counts) of
    the first recorded cell that has one; ``failed``, the frame with the largest ADD of the
    first recorded cell (the worst frames have detail). Empty when no cell was recorded."""
    import pandas as pd

    from rcvbench.recording import select_detail_frames

    records = {c["cell_id"]: c["config"].get("record", {}) for c in _manifest(store_root)}
    picks: dict[str, tuple[str, int]] = {}
    for cell_id in results["cell_id"].unique():
        cell = store_root / "cells" / cell_id
        if not ((cell / "recording.rrd").exists() and (cell / "results.parquet").exists()):
            continue
        rows = pd.read_parquet(cell / "results.parquet").reset_index(drop=True)
        adds = rows["add"].replace(math.inf, math.nan).tolist()
        if "failed" not in picks:
            picks["failed"] = (cell_id, int(rows["add"].replace(math.inf, 1e30).idxmax()))
        detailed = select_detail_frames(
            adds, *_detail_counts(records.get(cell_id, {})), scores=_scores(rows)
        )
        good = [i for i in rows.index[rows["correct_icp"] | rows["correct"]] if i in detailed]
        if good:
            picks["good"] = (cell_id, int(good[0]))
            break
    return picks


def _detail_counts(record: dict[str, Any]) -> tuple[int, int, int]:
    """(first, worst, best) detail counts of a cell's ``record`` settings (defaults if unset)."""
    d = RecordConfig()
    return (
        record.get("detail_first", d.detail_first),
        record.get("detail_worst", d.detail_worst),
        record.get("detail_best", d.detail_best),
    )


def _scores(rows: Any) -> list[float] | None:
    """Each frame's ADD(S) error with its cell's ICP setting, as evaluate ranks the best."""
    if "add_s" not in rows.columns:
        return None
    icp = bool(rows["icp"].iloc[0]) if "icp" in rows.columns and len(rows) else False
    col = rows["add_s_icp"] if icp and "add_s_icp" in rows.columns else rows["add_s"]
    return col.replace(math.inf, math.nan).tolist()


def snapshots(store_root: Path, results: Any, out: Path) -> tuple[list[Path], list[str]]:
    """Viewer snapshots of a good and a failed frame (:func:`snapshot_picks`)."""
    picks = snapshot_picks(store_root, results)
    if not picks:
        return [], ["snapshots: no recorded cell (set record = true in the matrix)"]
    try:
        from rcvbench import recording
    except ImportError as e:
        return [], [f"snapshots: recording module unavailable ({e})"]
    files, notes = [], []
    if "good" not in picks:
        notes.append(
            "snapshot good: no recorded cell has a correct frame among those with 3D detail "
            "(record.detail_first, detail_worst, detail_best)"
        )
    for kind, (cell_id, frame) in picks.items():
        png = out / f"snapshot_{kind}.png"
        try:
            out.mkdir(parents=True, exist_ok=True)
            recording.snapshot(store_root / "cells" / cell_id / "recording.rrd", frame, png)
            files.append(png)
            notes.append(f"snapshot {kind}: cell {cell_id}, frame {frame}")
        except RecordingError as e:
            notes.append(f"snapshot {kind} (cell {cell_id}, frame {frame}) not made: {e}")
    return files, notes


__all__ = [
    "read_results",
    "Col",
    "Row",
    "Layout",
    "LAYOUTS",
    "layout",
    "Stat",
    "ci95",
    "select",
    "our_value",
    "column_objects",
    "symmetric_objects",
    "build_table",
    "table_markdown",
    "table_latex",
    "render",
    "write_report",
    "ReportFiles",
    "make_figures",
    "training_variants",
    "training_series",
    "training_figure",
    "per_object_figure",
    "runtime_series",
    "runtime_figure",
    "snapshot_picks",
    "report_layouts",
    "tex_escape",
]
