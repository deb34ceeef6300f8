"""The learning-curve report: ED_M's scores against its step budget, per level and frames.

A learning-curve matrix (``ablations/learning_curve.toml``) varies ``synth.level``,
``train.reg_steps`` and ``train.reg_frames``; each cell's ED_M trains that budget to its end
(ED_S is shared by every cell of a level). Its report, beside the usual cells table:

- a table per level: validation VCS (held-out training frames), test VCS, keypoint error
  and ADD(S) after ICP for each (frames, steps), and the two baselines that learn no shape;
- the trend of validation VCS in steps at each level's largest frames (rcvbench.curves):
  how many steps would reach VCS 0.5 and 0.9, with a 95 % interval, beside the paper's
  regression (VCS 0.94, Tab. geoLoss) and our estimate of its step count;
- a figure: VCS, ADD(S) and keypoint error against steps (log axis), one colour per level,
  one line style per frames, the paper's point marked, the trend drawn dashed.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from rcvbench import columns, curves

LEVEL, STEPS, FRAMES = "synth.level", "train.reg_steps", "train.reg_frames"
AXES = (LEVEL, STEPS, FRAMES)
# The paper's ED_M: VCS 0.94 (Tab. geoLoss, L_r at 1e-4) after 250 epochs at batch 32. Its
# step count is our estimate: ~1,200 training frames per object (a LINEMOD object's
# sequence), 250 x ceil(1200 / 32) = 9,500 steps.
PAPER_VCS, PAPER_STEPS = 0.94, 250 * math.ceil(1200 / 32)
TARGETS = (0.5, 0.9)
LEVEL_ORDER = ("easy", "medium", "lmo")


def is_learning_curve(results: Any) -> bool:
    """Whether ``results`` vary ED_M's step budget (the curve needs two budgets or more)."""
    return STEPS in results.columns and results[STEPS].nunique() >= 2


def _levels(results: Any) -> list[str]:
    if LEVEL not in results.columns:
        return ["(one level)"]
    have = list(results[LEVEL].unique())
    return [lv for lv in LEVEL_ORDER if lv in have] + sorted(set(have) - set(LEVEL_ORDER))


def _of_level(results: Any, level: str) -> Any:
    return results if LEVEL not in results.columns else results[results[LEVEL] == level]


def _frames(df: Any) -> list[Any]:
    return sorted(df[FRAMES].unique()) if FRAMES in df.columns else [None]


def _of_frames(df: Any, frames: Any) -> Any:
    return df if frames is None else df[df[FRAMES] == frames]


def points(df: Any, metric: str) -> tuple[list[float], list[float]]:
    """(steps, mean of ``metric`` over objects and seeds) at each step budget of ``df``."""
    means = df.groupby(STEPS)[metric].mean()
    return [float(s) for s in means.index], [float(v) for v in means.values]


def trend_of(df: Any) -> tuple[curves.Trend | None, list[curves.Reach]]:
    """The logit-log trend of validation VCS (fraction) over every (object, seed, budget)
    point of ``df``, and the steps it needs for each of TARGETS; (None, []) if unfit.
    Cells that share one ED_M (they differ in ED_S or evaluation only) are one point: their
    validation is the same number, and counting it twice would narrow the interval."""
    keys = [c for c in (columns.OBJ_ID, columns.SEED) if c in df.columns]
    d = df[[*keys, STEPS, columns.TRAIN_VCS]].dropna().drop_duplicates()
    if d[STEPS].nunique() < 2:
        return None, []
    trend = curves.fit_trend(d[STEPS].to_numpy(), d[columns.TRAIN_VCS].to_numpy() / 100.0)
    return trend, [curves.steps_to_reach(trend, t) for t in TARGETS]


def _num(v: float, fmt: str = ".1f") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def _steps(v: float) -> str:
    if v is None or math.isnan(v):
        return "-"
    if math.isinf(v):
        return "never"
    return f"{v:,.0f}" if v < 1e7 else f"{v:.1e}"


def curve_markdown(results: Any) -> str:
    """The learning-curve section of the report (Markdown)."""
    acc = columns.score(columns.ACC_ADD_OR_ADDS)
    lines = ["## Learning curve (ED_M steps)", ""]
    lines += [
        "Validation VCS is on held-out training-distribution frames (rho = train.val_rho), "
        "test VCS on the level's test split through the whole cascade; ADD(S) with the "
        "cell's ICP setting. Means over objects, seeds and the matrix's other axes. "
        "Baselines that learn no shape: one constant radius per keypoint, and each "
        "frame's own mean radius.",
        "",
    ]
    for level in _levels(results):
        df = _of_level(results, level)
        steps = sorted(df[STEPS].unique())
        lines += [f"### {level}", ""]
        lines.append("| frames | metric | " + " | ".join(f"{s:,} steps" for s in steps) + " |")
        lines.append("|---|---|" + "---|" * len(steps))
        for frames in _frames(df):
            sub = _of_frames(df, frames)
            label = "all" if frames in (None, 0) else f"{frames:,}"
            for name, col, fmt in (
                ("val VCS %", columns.TRAIN_VCS, ".1f"),
                ("val radius error mm", columns.TRAIN_RADIUS_ERR_MM, ".1f"),
                ("test VCS %", columns.VCS, ".1f"),
                ("keypoint error mm", columns.KP_ERR_MM, ".0f"),
                ("ADD(S) %", acc, ".1f"),
            ):
                if col not in sub.columns:
                    continue
                by = dict(zip(*points(sub, col)))
                cells = [_num(by.get(float(s), math.nan), fmt) for s in steps]
                lines.append(f"| {label} | {name} | " + " | ".join(cells) + " |")
        base = [
            f"{name} {_num(df[col].mean())} %"
            for name, col in (
                ("constant", columns.TRAIN_VCS_CONST),
                ("frame mean", columns.TRAIN_VCS_FRAME_MEAN),
            )
            if col in df.columns
        ]
        if base:
            lines += ["", f"No-shape baselines (val VCS): {', '.join(base)}."]
        top = _of_frames(df, _frames(df)[-1])
        trend, reach = trend_of(top)
        if trend is not None:
            lines += [
                "",
                f"Trend at the largest frames (logit VCS = {trend.a:.2f} + {trend.b:.3f} "
                f"log steps, {trend.n} points): "
                + "; ".join(
                    f"VCS {r.target:.1f} at {_steps(r.steps)} steps "
                    f"(95 %: {_steps(r.low)}-{_steps(r.high)})"
                    for r in reach
                )
                + f". The paper's ED_M: VCS {PAPER_VCS:.2f} after ~{PAPER_STEPS:,} steps "
                "(our estimate, 250 epochs at batch 32).",
            ]
        lines.append("")
    return "\n".join(lines)


def fig_learning_curve(results: Any, out: Path, save) -> list[Path]:
    """VCS, ADD(S) and keypoint error against ED_M steps; ``save(fig, out, name)`` writes."""
    import matplotlib.pyplot as plt
    import numpy as np

    acc = columns.score(columns.ACC_ADD_OR_ADDS)
    panels = [
        ("VCS %", [(columns.TRAIN_VCS, "-", "val"), (columns.VCS, ":", "test")]),
        ("ADD(S) %", [(acc, "-", "")]),
        ("keypoint error mm", [(columns.KP_ERR_MM, "-", "")]),
    ]
    fig, axs = plt.subplots(1, 3, figsize=(13, 3.8))
    colours = dict(zip(_levels(results), plt.get_cmap("tab10").colors))
    for ax, (ylabel, series) in zip(axs, panels):
        for level in _levels(results):
            df = _of_level(results, level)
            frame_list = _frames(df)
            for j, frames in enumerate(frame_list):
                sub = _of_frames(df, frames)
                alpha = 0.4 + 0.6 * (j + 1) / len(frame_list)
                for col, style, kind in series:
                    if col not in sub.columns:
                        continue
                    x, y = points(sub, col)
                    label = f"{level}" + (f", {frames:,} frames" if frames else "")
                    label += f" ({kind})" if kind else ""
                    ax.plot(x, y, style, marker="o", color=colours[level], alpha=alpha, label=label)
            if ylabel.startswith("VCS"):
                trend, _ = trend_of(_of_frames(df, frame_list[-1]))
                if trend is not None:
                    xs = np.geomspace(min(df[STEPS]), max(PAPER_STEPS * 3, df[STEPS].max()), 50)
                    ax.plot(xs, 100 * trend.predict(xs), "--", color=colours[level], lw=0.8)
        if ylabel.startswith("VCS"):
            ax.plot([PAPER_STEPS], [100 * PAPER_VCS], "k*", ms=10, label="paper (estimate)")
            ax.set_ylim(0, 100)
        ax.set_xscale("log")
        # the budgets as the ticks: a log axis spanning less than a decade labels its minor
        # ticks (2x10^2, 3x10^2, ...) on top of each other
        budgets = sorted(float(s) for s in results[STEPS].unique())
        if ylabel.startswith("VCS"):
            budgets.append(float(PAPER_STEPS))
        ax.set_xticks(budgets, [f"{b:,.0f}" for b in budgets])
        ax.xaxis.set_minor_formatter(plt.NullFormatter())
        ax.set_xlabel("ED_M steps")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    handles, labels = axs[0].get_legend_handles_labels()
    fig.legend(handles[:16], labels[:16], loc="lower center", ncol=4, fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.16, 1, 1))
    paths = save(fig, out, "learning_curve")
    plt.close(fig)
    return paths


__all__ = [
    "AXES",
    "PAPER_STEPS",
    "PAPER_VCS",
    "curve_markdown",
    "fig_learning_curve",
    "is_learning_curve",
    "points",
    "trend_of",
]
