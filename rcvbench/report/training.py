"""The training curves of a store: validation score and training loss per epoch, one line
per variant (the axis values a training group trains with), its objects as a band."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from rcvbench.report.plotting import (
    MAX_HEIGHT_IN,
    OTHERS_COLOUR,
    _colours,
    _legend_keys,
    save_figure,
)
from rcvbench.store import Store


def training_variants(store_root: Path) -> dict[str, str]:
    """Training group id -> its variant: the axis values it trains with, leaving out the
    evaluation axes (a group's cells differ only in those) and ``data.objects`` (the
    curves of one variant's objects are drawn as one band); "all" when nothing is left."""
    variants: dict[str, str] = {}
    for cell in Store(Path(store_root)).manifest():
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
    for path in sorted(Store(Path(store_root)).train_root.glob("*/history.json")):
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
    paths = save_figure(fig, out, "training_curves")
    plt.close(fig)
    return paths
