"""The figures: :func:`make_figures` draws every one the data allows (per object, runtime,
votes, training curves, snapshots, the learning curve)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rcvbench import columns as C
from rcvbench import paper
from rcvbench.report import learning_curve
from rcvbench.report.ours import column_objects
from rcvbench.report.plotting import (
    MAX_BAR_COLUMNS,
    MAX_BARS,
    MAX_HEIGHT_IN,
    OTHERS_COLOUR,
    STAGES,
    _colours,
    _legend_keys,
    _variant_label,
    save_figure,
)
from rcvbench.report.snapshots import snapshots
from rcvbench.report.training import fig_training


def make_figures(
    m: Any, results: Any, out: Path, store_root: str | Path | None
) -> tuple[list[Path], list[str]]:
    """Every figure the data allows; returns (files, notes on what could not be drawn)."""
    import matplotlib

    matplotlib.use("Agg")
    files, notes = [], []
    want = set(m.figures) or {"per_object", "runtime", "votes", "training_curves", "snapshots"}
    axes = [k for k in m.axes if k in results.columns]
    if "learning_curve" in want and learning_curve.is_learning_curve(results):
        files += learning_curve.fig_learning_curve(results, out, save_figure)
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
    paths = save_figure(fig, out, "per_object")
    plt.close(fig)
    return paths


def per_object_figure(m: Any, results: Any, axes: list[str]) -> Any:
    """The per-object figure (:func:`fig_per_object`); at most MAX_LEGEND legend entries."""
    import matplotlib.pyplot as plt
    import numpy as np

    objects = sorted(results[C.OBJ_ID].unique())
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
    scores = results.assign(_label=labels).groupby(["_label", C.OBJ_ID], sort=False)
    means = scores[C.SCORE_ACC_ADD_OR_ADDS].mean()
    out: dict[str, dict[int, float]] = {}
    for (label, obj_id), value in means.items():
        out.setdefault(label, {})[int(obj_id)] = float(value)
    return out


def fig_runtime(results: Any, axes: list[str], out: Path) -> list[Path]:
    """Stacked bars of the per-stage inference time (ms per frame) of every variant."""
    import matplotlib.pyplot as plt

    fig = runtime_figure(results, axes)
    paths = save_figure(fig, out, "runtime")
    plt.close(fig)
    return paths


def runtime_series(results: Any, axes: list[str]) -> Any:
    """Per-stage ms per frame (columns ``t_<stage>_ms``) of each variant, one row per
    variant label: a combination of the axes other than ``data.objects`` (a matrix that
    sweeps the objects averages over them, as per_object does), in first-seen order."""
    series_axes = [a for a in axes if a != "data.objects"]
    labels = [_variant_label(row, series_axes) for _, row in results.iterrows()]
    cols = [C.stage_ms(s) for s in STAGES if C.stage_ms(s) in results.columns]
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
            col = C.stage_ms(stage)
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
    """VCS (train, test) and ADD(S) against the number of votes M (Fig. NoofVotes): the mean
    over seeds and objects, bars one standard error where there are several."""
    import matplotlib.pyplot as plt

    by_m = results.groupby("data.n_foreground")  # sorted by M
    mean, sem = by_m.mean(numeric_only=True), by_m.sem(numeric_only=True).fillna(0.0)
    fig, ax = plt.subplots(figsize=(5, 3.2))
    for col, label in (
        (C.TRAIN_VCS, "VCS train"),
        (C.VCS, "VCS test"),
        (C.SCORE_ACC_ADD_OR_ADDS, "ADD(S)"),
    ):
        ax.errorbar(mean.index, mean[col], yerr=sem[col], fmt="o-", capsize=3, label=label)
    ax.axvline(paper.NUM_VOTES.best_m, color="k", ls=":", label="paper's best M")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("number of votes M")
    ax.set_ylabel("%")
    ax.legend(fontsize=7)
    paths = save_figure(fig, out, "votes")
    plt.close(fig)
    return paths
