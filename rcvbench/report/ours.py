"""Our numbers: a store's results as a table (old column names upgraded), the rows a layout
row picks, and their value per table cell (objects, then seeds: mean and 95 % interval)."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rcvbench import columns as C
from rcvbench import paper
from rcvbench.ablation.spec import expand
from rcvbench.errors import AblationError
from rcvbench.store import Store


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
        df = df[df[C.OBJ_ID] == obj_id]
    per_seed = []
    for _, seed_rows in df.groupby(C.SEED, sort=True):
        per_obj = seed_rows.groupby(C.OBJ_ID)[metric].mean()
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
    ours = sorted(int(o) for o in results[C.OBJ_ID].unique()) if len(results) else []
    return [ours[i] if i < len(ours) else None for i in range(len(names))]


def symmetric_objects(results: Any) -> frozenset[int]:
    """Our obj_ids scored with ADD-S (the ``symmetric`` column; none when it is absent)."""
    if not len(results) or C.SYMMETRIC not in results.columns:
        return frozenset()
    flags = results[C.SYMMETRIC].fillna(False).astype(bool)
    return frozenset(int(o) for o in results.loc[flags, C.OBJ_ID].unique())


@dataclass(frozen=True)
class StoreResults:
    """A store's results as a report uses them (:func:`store_results`)."""

    store: Store
    results: Any  # DataFrame: one row per (cell, object), the matrix's current cells only
    stale: list[str]  # cell ids in results.parquet that the matrix no longer has
    cells_total: int  # the matrix's cells, with results or not
    committed: list[str] = field(default_factory=list)  # cell ids kept from committed results


def store_results(
    m: Any, runs: str | os.PathLike[str], committed: str | os.PathLike[str] | None = None
) -> StoreResults:
    """The results of matrix ``m``'s store under ``runs`` (:func:`read_results`), without the
    cells the matrix no longer has: edited since its run, it does not name them any more.

    committed: a report's ``<matrix>_results.csv`` (None: none). Its cells that the matrix
    still has and the store has no results for are kept, so that a store on a new machine
    that re-ran part of a matrix reports the whole of it instead of overwriting the rest:
    run stores are local, the committed CSV is what survives them. The store's own result of
    a cell wins over the committed one (a cell id is a hash of the cell's whole config).

    Raises AblationError when neither has results for the matrix.
    """
    store = Store(Path(runs) / m.name)
    cell_ids = [c.cell_id for c in expand(m)]
    results, stale = _current(store.results, cell_ids)
    results, kept = with_committed(results, committed, cell_ids)
    if results is None:
        raise AblationError(f"{store.results}: no results; run `rcvbench ablate {m.path}` first")
    return StoreResults(store, results, stale, len(cell_ids), kept)


def with_committed(
    results: Any, committed: str | os.PathLike[str] | None, cell_ids: list[str]
) -> tuple[Any, list[str]]:
    """(``results`` (a store's, or None) with the rows of the cells in ``cell_ids`` that
    only the ``committed`` results file has, in ``cell_ids``' order; the ids of those cells).
    No file, or nothing to add: ``results`` as given."""
    if committed is None or not Path(committed).exists():
        return results, []
    import pandas as pd

    earlier, _ = _current(Path(committed), cell_ids)
    have = set(results[C.CELL_ID]) if results is not None else set()
    earlier = earlier[~earlier[C.CELL_ID].isin(have)]
    kept = [c for c in cell_ids if c in set(earlier[C.CELL_ID])]
    if not kept:
        return results, []
    merged = pd.concat([f for f in (results, earlier) if f is not None and len(f)])
    order = {c: i for i, c in enumerate(cell_ids)}  # the matrix's cell order
    merged = merged.sort_values(C.CELL_ID, key=lambda s: s.map(order), kind="stable")
    return merged.reset_index(drop=True), kept


def _current(path: Path, cell_ids: list[str]) -> tuple[Any, list[str]]:
    """(The results at ``path`` of the cells in ``cell_ids``, or None when there is no
    file; the ids of its other cells)."""
    if not path.exists():
        return None, []
    results = read_results(path)  # old names upgraded
    stale = sorted(set(results[C.CELL_ID]) - set(cell_ids)) if len(results) else []
    if stale:
        results = results[results[C.CELL_ID].isin(cell_ids)]
    return results, stale
