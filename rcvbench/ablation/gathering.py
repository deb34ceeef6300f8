"""Gathering: every done cell's per-object summary into one results table,
``results.parquet`` of the store (one row per cell and object)."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any

from rcvbench import columns
from rcvbench.ablation.spec import Cell
from rcvbench.config import atomic_write_bytes
from rcvbench.store import Store

# Timing and machine-dependent columns: excluded when comparing runs for equality.
VOLATILE_PREFIXES = (
    "t_",
    "fps",
    "memory",
    "train_wall",
    "train_seconds",
    "converge_seconds",
    "eval_seconds",
)


def gather(store: Store, cells: list[Cell]) -> Any:
    """One row per (done cell, object), in cell order; written atomically to results.parquet.

    Columns: matrix-independent ``cell_id``, ``group``, the axis keys (dotted), ``seed``,
    ``icp``, ``obj_id``, ``symmetric`` (the object is scored with ADD-S; None when the
    cell kept no per-frame results), every per-object summary metric, ``score_*`` (the cell's ICP
    setting applied), ``train_miou``/``train_vcs`` (best-epoch validation on held-out
    training frames), ``params*``, ``memory_mb``, ``train_seconds``, ``converge_seconds``.
    """
    import pandas as pd

    rows = []
    for cell in cells:
        if not store.is_done(cell.cell_id):
            continue
        cell_dir = store.cell_dir(cell.cell_id)
        meta = json.loads(store.cell_meta(cell.cell_id).read_text())
        summary = json.loads((cell_dir / "summary.json").read_text())
        symmetric = _symmetric_flags(cell_dir)
        for obj, metrics in summary["objects"].items():
            row = _row(cell, meta, int(obj), metrics)
            row["symmetric"] = symmetric.get(int(obj))
            rows.append(row)
    df = pd.DataFrame(rows)
    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    atomic_write_bytes(store.results, buf.getvalue())
    return df


def _symmetric_flags(cell_dir: Path) -> dict[int, bool]:
    """{obj_id: scored with ADD-S} from the cell's per-frame results (empty if it has none)."""
    import pandas as pd

    frames = cell_dir / "results.parquet"
    if not frames.exists():
        return {}
    rows = pd.read_parquet(frames, columns=["obj_id", "symmetric"])
    return {int(o): bool(v) for o, v in rows.groupby("obj_id")["symmetric"].first().items()}


def _row(cell: Cell, meta: dict[str, Any], obj_id: int, metrics: dict[str, float]):
    icp = cell.config.eval.icp
    sfx = columns.ICP if icp else ""
    metrics = columns.upgrade(metrics)  # a cell evaluated by an older rcvbench
    hist = meta.get("history", {}).get(str(obj_id), {})
    values = {
        k: (json.dumps(v) if isinstance(v, list | tuple) else v) for k, v in cell.values.items()
    }
    row = {
        "cell_id": cell.cell_id,
        "group": cell.group,
        **values,
        "seed": cell.config.seed,
        "icp": icp,
        "obj_id": obj_id,
        **metrics,
        **{columns.score(k): metrics[k + sfx] for k in columns.ACCURACY},
        "train_miou": _first(hist, "train_miou_ed_s", "train_miou_ed_sm"),
        "train_vcs": _first(hist, "train_vcs_ed_m", "train_vcs_ed_sm"),
        "train_radius_err_mm": _first(
            hist, "train_radius_err_mm_ed_m", "train_radius_err_mm_ed_sm"
        ),
        "train_vcs_const": _first(hist, "train_vcs_const_ed_m", "train_vcs_const_ed_sm"),
        "train_vcs_frame_mean": _first(
            hist, "train_vcs_frame_mean_ed_m", "train_vcs_frame_mean_ed_sm"
        ),
        "train_seconds": hist.get("train_seconds", math.nan),
        "converge_seconds": hist.get("converge_seconds", math.nan),
    }
    for key in ("params", "params_ed_s", "params_ed_m", "params_ed_sm", "memory_mb"):
        row[key] = meta.get(key, math.nan)
    return row


def _first(d: dict[str, float], *keys: str) -> float:
    return next((d[k] for k in keys if k in d), math.nan)
