"""A matrix's results: :class:`MatrixResults`, from a bare table (:func:`from_frame`) or
found and read for a matrix file (:func:`results_file`, :func:`load_results`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rcvbench import columns as C
from rcvbench.claims.claim import ClaimError

# --- results of a matrix --------------------------------------------------------------------------


@dataclass(frozen=True)
class MatrixResults:
    """One matrix's results table and where it came from.

    ``frame``: one row per cell and object (axis columns by dotted config key, ``obj_id``,
    ``seed``, metric columns). ``axes``: the matrix's declared levels per axis (what a claim
    may name); :func:`from_frame` takes them from the frame itself.
    """

    name: str
    matrix_file: str
    frame: Any
    source: str
    axes: Mapping[str, tuple[Any, ...]]
    notes: tuple[str, ...] = ()


def from_frame(
    name: str, frame: Any, matrix_file: str | None = None, source: str = "(a DataFrame)"
) -> MatrixResults:
    """:class:`MatrixResults` of a bare results table: its axes are its dotted columns,
    their levels the values present."""
    axes = {c: tuple(frame[c].drop_duplicates()) for c in frame.columns if "." in c}
    return MatrixResults(name, matrix_file or f"ablations/{name}.toml", frame, source, axes)


def _read(path: Path) -> Any:
    try:  # the report's reader (old column names upgraded), wherever the report split puts it
        from rcvbench.report import read_results
    except ImportError:
        import pandas as pd

        frame = pd.read_csv(path) if path.suffix == ".csv" else pd.read_parquet(path)
        return C.upgrade_frame(frame)
    return read_results(path)


def results_file(name: str, runs: Path, reports: Path) -> Path | None:
    """Where a matrix's results are: the run store's ``results.parquet`` (with the cells
    only the report's ``<name>_results.csv`` has: :func:`load_results`), else that CSV,
    else one ``<reports>/*/<name>_results.csv`` (a report written with ``--out`` into a
    folder of its own); None when there are none."""
    for path in (runs / name / "results.parquet", reports / f"{name}_results.csv"):
        if path.is_file():
            return path
    found = sorted(reports.glob(f"*/{name}_results.csv"))
    if len(found) > 1:
        raise ClaimError(
            f"{name}: several results files ({', '.join(map(str, found))}): name one with "
            f"--results {name}=PATH"
        )
    return found[0] if found else None


def load_results(
    matrix_path: str | Path,
    runs: str | Path = "runs",
    reports: str | Path = "reports",
    overrides: Mapping[str, str | Path] | None = None,
) -> tuple[str, MatrixResults | None]:
    """(the matrix's name, its results), the results None when it has none yet.
    ``overrides``: matrix name -> results file, read instead of :func:`results_file`'s.

    Rows of cells the matrix no longer has (it was edited since the run) are left out when
    it has rows of current cells; when none of the rows is a current cell (a results file
    from an earlier version of the matrix or of rcvbench), every row is kept and a note
    says so.
    """
    from rcvbench.ablation import expand, load_matrix

    m = load_matrix(matrix_path)
    given = (overrides or {}).get(m.name)
    path = Path(given) if given else results_file(m.name, Path(runs), Path(reports))
    if path is None:
        return m.name, None
    if not path.is_file():
        raise ClaimError(f"{m.name}: results file {path} does not exist")
    frame = _read(path)
    notes: list[str] = []
    committed = Path(reports) / f"{m.name}_results.csv"
    if not given and path.name == "results.parquet" and committed.is_file():
        # as the report does: the cells only the committed results have are kept
        from rcvbench.report import with_committed

        frame, kept = with_committed(frame, committed, [c.cell_id for c in expand(m)])
        if kept:
            notes.append(f"{len(kept)} cells from {committed}, which the store does not have")
    if len(frame) and "cell_id" in frame.columns:
        current = frame["cell_id"].isin({c.cell_id for c in expand(m)})
        if current.all():
            pass
        elif current.any():
            notes.append(
                f"left out {int((~current).sum())} of {len(frame)} rows: cells {m.path} no "
                "longer has"
            )
            frame = frame[current]
        else:
            notes.append(
                f"none of its {len(frame)} rows is a cell of the current {m.path} (the matrix "
                "or rcvbench's configs changed since they ran): these are an earlier "
                "version's numbers"
            )
    return m.name, MatrixResults(m.name, str(m.path), frame, str(path), dict(m.axes), tuple(notes))
