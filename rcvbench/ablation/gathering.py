"""Gathering: every done cell's per-object summary into one results table,
``results.parquet`` of the store (one row per cell and object)."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any

from rcvbench import columns as C
from rcvbench.ablation.spec import Cell
from rcvbench.atomic import atomic_write_bytes
from rcvbench.store import Store

# Timing and machine-dependent columns: excluded when comparing runs for equality.
VOLATILE_PREFIXES = (
    "t_",  # every stage's time (rcvbench.columns.stage_seconds, stage_ms), t_total
    C.FPS,
    "memory",  # memory_mb, memory_kind
    "train_wall",
    C.TRAIN_SECONDS,
    C.CONVERGE_SECONDS,
    "eval_seconds",
)
# The gathered training scores: column -> the networks whose best epoch gives it, in order.
_TRAINING_SCORES = {
    C.TRAIN_MIOU: ("ed_s", "ed_sm"),
    C.TRAIN_VCS: ("ed_m", "ed_sm"),
    C.TRAIN_RADIUS_ERR_MM: ("ed_m", "ed_sm"),
    C.TRAIN_VCS_CONST: ("ed_m", "ed_sm"),
    C.TRAIN_VCS_FRAME_MEAN: ("ed_m", "ed_sm"),
}


def gather(store: Store, cells: list[Cell]) -> Any:
    """One row per (done cell, object), in cell order; written atomically to results.parquet.

    Columns (:data:`rcvbench.columns.GATHERED_COLUMNS` and the summary's): matrix-independent
    ``cell_id``, ``group``, the axis keys (dotted), ``seed``, ``icp``, ``obj_id``,
    ``symmetric`` (the object is scored with ADD-S; None when the cell kept no per-frame
    results), every per-object summary metric, ``score_*`` (the cell's ICP setting applied),
    ``train_miou``/``train_vcs`` (best-epoch validation on held-out training frames),
    ``params*``, ``memory_mb``, ``train_seconds``, ``converge_seconds``.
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
            row[C.SYMMETRIC] = symmetric.get(int(obj))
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
    rows = pd.read_parquet(frames, columns=[C.OBJ_ID, C.SYMMETRIC])
    return {int(o): bool(v) for o, v in rows.groupby(C.OBJ_ID)[C.SYMMETRIC].first().items()}


def axis_columns(values: dict[str, Any]) -> dict[str, Any]:
    """A cell's axis values as table columns: a list (``data.objects``) as its JSON text."""
    return {k: json.dumps(v) if isinstance(v, list | tuple) else v for k, v in values.items()}


def _row(cell: Cell, meta: dict[str, Any], obj_id: int, metrics: dict[str, float]):
    icp = cell.config.eval.icp
    sfx = C.ICP if icp else ""
    metrics = C.upgrade(metrics)  # a cell evaluated by an older rcvbench
    hist = meta.get("history", {}).get(str(obj_id), {})  # its training's, per object
    row = {
        C.CELL_ID: cell.cell_id,
        C.GROUP: cell.group,
        **axis_columns(cell.values),
        C.SEED: cell.config.seed,
        C.ICP_RAN: icp,
        C.OBJ_ID: obj_id,
        **metrics,
        **{C.score(k): metrics[k + sfx] for k in C.ACCURACY},
        **{col: _first(hist, col, nets) for col, nets in _TRAINING_SCORES.items()},
        C.TRAIN_SECONDS: hist.get(C.TRAIN_SECONDS, math.nan),
        C.CONVERGE_SECONDS: hist.get(C.CONVERGE_SECONDS, math.nan),
    }
    for key in C.SIZE_COLUMNS:
        row[key] = meta.get(key, math.nan)
    return row


def _first(facts: dict[str, float], column: str, networks: tuple[str, ...]) -> float:
    """``column`` of the first of ``networks`` that ``facts`` has (``<column>_<network>``)."""
    return next((facts[k] for n in networks if (k := f"{column}_{n}") in facts), math.nan)
