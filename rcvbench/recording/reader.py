"""Reading a recording back with rerun's own reader: ids, entities, components, timelines."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rcvbench.errors import RecordingError


@dataclass(frozen=True)
class EntitySummary:
    """One entity of a recording: its components (``Archetype:field`` and type) and rows."""

    entity_path: str
    components: tuple[tuple[str, str], ...]  # (component, component type)
    rows: int
    static: bool
    timelines: tuple[str, ...] = field(default=())


def _reader(path: str | os.PathLike[str]) -> Any:
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording file")
    try:
        return RrdReader(path)
    except (ValueError, OSError, RuntimeError) as e:
        raise RecordingError(f"{path}: not a readable .rrd file ({e})") from None


def _store(path: str | os.PathLike[str]) -> Any:
    try:
        return _reader(path).store()
    except (ValueError, OSError, RuntimeError) as e:
        raise RecordingError(f"{path}: cannot read the recording ({e})") from None


def recording_ids(path: str | os.PathLike[str]) -> list[str]:
    """The recording ids stored in an .rrd file (one per run)."""
    return [str(entry.recording_id) for entry in _reader(path).recordings()]


def rrd_summary(path: str | os.PathLike[str]) -> list[EntitySummary]:
    """Entity paths, component types and row counts, read back with rerun's own reader."""
    store = _store(path)
    components: dict[str, set[tuple[str, str]]] = {}
    for col in store.schema().component_columns():
        components.setdefault(col.entity_path, set()).add((col.component, col.component_type))
    rows: dict[str, int] = {}
    static: dict[str, bool] = {}
    timelines: dict[str, set[str]] = {}
    for chunk in store.stream():
        e = chunk.entity_path
        rows[e] = rows.get(e, 0) + chunk.num_rows
        static[e] = static.get(e, True) and chunk.is_static
        timelines.setdefault(e, set()).update(chunk.timeline_names)
    return [
        EntitySummary(
            e, tuple(sorted(components.get(e, ()))), rows[e], static[e], tuple(sorted(timelines[e]))
        )
        for e in sorted(rows)
    ]


def format_rrd_summary(path: str | os.PathLike[str], entities: Sequence[EntitySummary]) -> str:
    """A table: one line per entity (rows, static or timelines) and its components."""
    ids = ", ".join(recording_ids(path))
    size = Path(path).stat().st_size
    lines = [f"{path}: recording {ids}, {len(entities)} entities, {size / 1e6:.2f} MB"]
    for e in entities:
        when = "static" if e.static else ",".join(e.timelines)
        comps = ", ".join(f"{c} ({t.rsplit('.', 1)[-1]})" for c, t in e.components)
        lines.append(f"  {e.entity_path:<34} rows={e.rows:<6} {when:<12} {comps}")
    return "\n".join(lines)


def read_component(
    path: str | os.PathLike[str], entity_path: str, component: str, timeline: str | None = None
) -> list[tuple[int | None, np.ndarray]]:
    """Every logged value of one component, as ``(time on timeline, array)`` in time order.

    component: e.g. ``"Points3D:positions"``; entity_path: with or without the leading "/".
    Static rows have time None. Cleared rows (empty values) are skipped.
    """
    entity = "/" + entity_path.lstrip("/")
    out: list[tuple[int | None, np.ndarray]] = []
    for chunk in _store(path).stream():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        if component not in batch.schema.names:
            continue
        times = (
            batch.column(timeline).to_pylist()
            if timeline and timeline in batch.schema.names
            else [None] * batch.num_rows
        )
        for t, value in zip(times, batch.column(component).to_pylist()):
            if value:
                out.append((t, np.array(value)))
    out.sort(key=lambda tv: -1 if tv[0] is None else tv[0])
    return out


def timeline_range(path: str | os.PathLike[str], timeline: str) -> tuple[int, int] | None:
    """The first and last time logged on ``timeline`` (e.g. "frame"), or None if unused."""
    lo = hi = None
    for chunk in _store(path).stream():
        if timeline in chunk.timeline_names:
            column = chunk.to_record_batch().column(timeline)
            values = [v for v in column.to_pylist() if v is not None]
            if values:
                lo = min(values) if lo is None else min(lo, *values)
                hi = max(values) if hi is None else max(hi, *values)
    return None if lo is None else (int(lo), int(hi))
