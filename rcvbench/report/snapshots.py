"""Viewer snapshots of a good and a failed frame of the store's recorded cells."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from rcvbench import columns as C
from rcvbench.config import RecordConfig
from rcvbench.errors import RecordingError
from rcvbench.store import Store


def snapshot_picks(store_root: Path, results: Any) -> dict[str, tuple[str, int]]:
    """{kind: (cell_id, frame)} to picture: ``good``, the first correct frame with 3D detail
    (:func:`rcvbench.recording.select_detail_frames` with the cell's ``record`` counts) of
    the first recorded cell that has one; ``failed``, the frame with the largest ADD of the
    first recorded cell (the worst frames have detail). Empty when no cell was recorded."""
    import pandas as pd

    from rcvbench.recording import select_detail_frames

    store = Store(Path(store_root))
    records = {c["cell_id"]: c["config"].get("record", {}) for c in store.manifest()}
    picks: dict[str, tuple[str, int]] = {}
    for cell_id in results[C.CELL_ID].unique():
        cell = store.cell_dir(cell_id)
        if not ((cell / "recording.rrd").exists() and (cell / "results.parquet").exists()):
            continue
        rows = pd.read_parquet(cell / "results.parquet").reset_index(drop=True)
        adds = rows[C.ERR_ADD].replace(math.inf, math.nan).tolist()
        if "failed" not in picks:  # the kinds of snapshot: "failed" and "good"
            picks["failed"] = (cell_id, int(rows[C.ERR_ADD].replace(math.inf, 1e30).idxmax()))
        detailed = select_detail_frames(
            adds, *_detail_counts(records.get(cell_id, {})), scores=_scores(rows)
        )
        correct = rows[C.CORRECT + C.ICP] | rows[C.CORRECT]
        good = [i for i in rows.index[correct] if i in detailed]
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
    add_s = C.ERR_ADD_OR_ADDS
    if add_s not in rows.columns:
        return None
    icp = bool(rows[C.ICP_RAN].iloc[0]) if C.ICP_RAN in rows.columns and len(rows) else False
    col = rows[add_s + C.ICP] if icp and add_s + C.ICP in rows.columns else rows[add_s]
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
    store, files, notes = Store(Path(store_root)), [], []
    if "good" not in picks:
        notes.append(
            "snapshot good: no recorded cell has a correct frame among those with 3D detail "
            "(record.detail_first, detail_worst, detail_best)"
        )
    for kind, (cell_id, frame) in picks.items():
        png = out / f"snapshot_{kind}.png"
        try:
            out.mkdir(parents=True, exist_ok=True)
            recording.snapshot(store.cell_dir(cell_id) / "recording.rrd", frame, png)
            files.append(png)
            notes.append(f"snapshot {kind}: cell {cell_id}, frame {frame}")
        except RecordingError as e:
            notes.append(f"snapshot {kind} (cell {cell_id}, frame {frame}) not made: {e}")
    return files, notes
