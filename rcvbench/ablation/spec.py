"""The matrix spec: a matrix file -> :class:`Matrix` -> its :class:`Cell` s, with their ids.

Cells are the product of the axes minus the excludes, in file order. A cell's id digests
every scope of its config (:func:`cell_id`), its training group only the networks' scopes
and the objects (:func:`group_id`); the dataset enters both by its label, never by an
absolute path, so ids are the same on every machine.
"""

from __future__ import annotations

import itertools
import os
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from rcvbench import columns
from rcvbench.config import (
    OBJECTS,
    SCOPES,
    Config,
    digest,
    field_of,
    flatten,
    from_dict,
    nest,
    networks_of,
)
from rcvbench.errors import AblationError, ConfigError

SPEC_KEYS = (
    "name",
    "description",
    "dataset",
    "benchmark",
    "preset",
    "tables",
    "metrics",
    "figures",
    "record",
    "base",
    "axes",
    "exclude",
    "resources",
)
BENCHMARKS = ("lmo", "ycbv")
# Keys a cell may not vary: the dataset root is the matrix's, the rest is not a setting.
# (synth.* may vary: each synthetic dataset a cell needs is generated once, by its id.)
FIXED_PREFIXES = ("data.root", "name", "preset", "train.device", "train.threads")
FIGURES = ("per_object", "runtime", "votes", "training_curves", "snapshots", "learning_curve")
# Columns of results.parquet a matrix may list under ``metrics`` (the report's cells table).
METRICS = (
    # the summary's: acc_add_or_adds, auc_adds, auc_add_or_adds (+ _icp), miou, vcs, ...
    *(k for k in columns.SUMMARY_COLUMNS if k != columns.N),
    *columns.SCORES,  # the same with the cell's ICP setting: score_acc_add_or_adds, ...
    *columns.TRAINING_COLUMNS,  # train_miou, train_vcs, ..., train_seconds, converge_seconds
    columns.PARAMS,
    columns.MEMORY_MB,
)


# --- the matrix spec --------------------------------------------------------------------------


@dataclass(frozen=True)
class Matrix:
    """A parsed matrix file (see the module docstring)."""

    name: str
    path: str
    description: str = ""
    dataset: str = "synthetic"
    benchmark: str = "lmo"
    preset: str = "medium"
    tables: tuple[str, ...] = ()
    metrics: tuple[str, ...] = ()
    figures: tuple[str, ...] = ()
    record: bool = False
    base: dict[str, Any] = field(default_factory=dict)
    axes: dict[str, tuple[Any, ...]] = field(default_factory=dict)
    excludes: tuple[dict[str, Any], ...] = ()
    num_cpus: float = 1.0
    num_gpus: float = 0.0

    @property
    def dataset_label(self) -> str:
        """The dataset as it enters cell ids: "synthetic" or the BOP root's folder name."""
        return "synthetic" if self.dataset == "synthetic" else Path(self.dataset).name

    def base_config(self) -> Config:
        d = {"preset": self.preset, "name": self.name, **self.base}
        try:
            return from_dict(d, f"{self.path} [base]")
        except ConfigError as e:
            raise AblationError(str(e)) from None


@dataclass(frozen=True)
class Cell:
    """One combination of axis values: its id, values, resolved config and training group."""

    cell_id: str
    values: dict[str, Any]
    config: Config
    group: str  # training group: cells of a group share one trained network


def load_matrix(
    path: str | os.PathLike[str], dataset: str | None = None, benchmark: str | None = None
) -> Matrix:
    """Read and check a matrix file; ``dataset``/``benchmark`` override the file's.

    Raises AblationError naming the file and the key for anything malformed.
    """
    path = Path(path)
    try:
        d = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise AblationError(f"{path}: no such matrix file") from None
    except tomllib.TOMLDecodeError as e:
        raise AblationError(f"{path}: not valid TOML ({e})") from None
    return parse_matrix(d, str(path), dataset=dataset, benchmark=benchmark)


def parse_matrix(
    d: dict[str, Any], source: str, dataset: str | None = None, benchmark: str | None = None
) -> Matrix:
    """A :class:`Matrix` from the dict of a matrix file (``source`` names it in errors)."""
    for key in d:
        if key not in SPEC_KEYS:
            raise AblationError(
                f"{source}: unknown key {key!r} (expected one of {', '.join(SPEC_KEYS)})"
            )

    def want(key: str, kind: type | tuple[type, ...], default: Any) -> Any:
        value = d.get(key, default)
        if not isinstance(value, kind) or (
            kind is not bool and isinstance(value, bool) and kind in (int, float)
        ):
            raise AblationError(f"{source}: {key} = {value!r} has the wrong type")
        return value

    name = want("name", str, Path(source).stem)
    bench = benchmark or want("benchmark", str, "lmo")
    if bench not in BENCHMARKS:
        raise AblationError(
            f"{source}: benchmark = {bench!r} is not one of {', '.join(BENCHMARKS)}"
        )
    from rcvbench import paper

    tables = tuple(want("tables", list, []))
    for t in tables:
        if t not in paper.TABLES and t != "NoofVotes":
            raise AblationError(
                f"{source}: tables: unknown paper table {t!r} (expected one "
                f"of {', '.join([*paper.TABLES, 'NoofVotes'])})"
            )
    for key, names, known in (
        ("metrics", want("metrics", list, []), METRICS),
        ("figures", want("figures", list, []), FIGURES),
    ):
        for n in names:
            if key == "metrics" and columns.renamed(n):
                raise AblationError(
                    f"{source}: metrics: {n!r} is now called {columns.renamed(n)!r} "
                    "(ADD(S) is spelled add_or_adds, ADD-S adds: see rcvbench.columns)"
                )
            if n not in known:
                raise AblationError(
                    f"{source}: {key}: unknown name {n!r} (expected one of {', '.join(known)})"
                )
    resources = want("resources", dict, {})
    for key in resources:
        if key not in ("num_cpus", "num_gpus"):
            raise AblationError(
                f"{source}: unknown key resources.{key} (expected num_cpus, num_gpus)"
            )
    axes_raw = want("axes", dict, {})
    excludes = want("exclude", list, [])
    matrix = Matrix(
        name=name,
        path=source,
        description=want("description", str, ""),
        dataset=dataset or want("dataset", str, "synthetic"),
        benchmark=bench,
        preset=want("preset", str, "medium"),
        tables=tables,
        metrics=tuple(want("metrics", list, [])),
        figures=tuple(want("figures", list, [])),
        record=want("record", bool, False),
        base=want("base", dict, {}),
        axes={k: tuple(v) if isinstance(v, list) else v for k, v in flatten(axes_raw).items()},
        excludes=tuple(flatten(e) if isinstance(e, dict) else e for e in excludes),
        num_cpus=float(resources.get("num_cpus", 1)),
        num_gpus=float(resources.get("num_gpus", 0)),
    )
    _check_axes(matrix)
    return matrix


def _check_axes(m: Matrix) -> None:
    base = m.base_config()
    if not m.axes:
        raise AblationError(
            f"{m.path}: axes: no axis (expected at least one dotted config key "
            "with a list of values)"
        )
    for key, values in m.axes.items():
        if field_of(key) is None:
            raise AblationError(f"{m.path}: axes: unknown config key {key!r}")
        if key.startswith(FIXED_PREFIXES):
            raise AblationError(
                f"{m.path}: axes: {key!r} cannot vary per cell (the dataset root, "
                "preset, name, device and threads are the matrix's)"
            )
        if not isinstance(values, tuple) or not values:
            raise AblationError(f"{m.path}: axes.{key} must be a non-empty list of values")
        for v in values:
            try:
                from_dict(nest({key: v}), f"{m.path}: axes", base=base)
            except ConfigError as e:  # it names the key and value itself: once is enough
                said, text = f"{m.path}: axes: {key} = {v!r}", str(e)
                if text.startswith(said):
                    text = f"{m.path}: axes.{key} = {v!r}{text[len(said) :]}"
                raise AblationError(text) from None
    for i, ex in enumerate(m.excludes):
        if not isinstance(ex, dict) or not ex:
            raise AblationError(f"{m.path}: exclude[{i}] must be a table of axis = value")
        for key in ex:
            if key not in m.axes:
                raise AblationError(
                    f"{m.path}: exclude[{i}]: {key!r} is not an axis (axes: {', '.join(m.axes)})"
                )


# --- cells ------------------------------------------------------------------------------------


def _labelled(cfg: Config, dataset_label: str) -> Config:
    """``cfg`` with its dataset named by its label, never by a path, so that ids are the
    same on every machine."""
    return replace(cfg, data=replace(cfg.data, root=dataset_label))


def cell_id(cfg: Config, dataset_label: str) -> str:
    """12-hex id of a resolved cell config on a dataset: every scope (config.SCOPES)."""
    return digest(_labelled(cfg, dataset_label), *SCOPES)


def group_id(cfg: Config, dataset_label: str) -> str:
    """12-hex id of the training job a cell needs: its architecture's networks and objects
    (a job trains exactly its cell's objects; the networks' ids leave them out)."""
    return digest(_labelled(cfg, dataset_label), *networks_of(cfg), OBJECTS)


def select_cells(m: Matrix, cells: list[Cell], only: dict[str, list] | None) -> list[Cell]:
    """The cells whose value of each ``only`` axis is one of the given values (all of them
    when ``only`` is empty): part of a matrix that a budget allows, the rest left for later.

    Raises AblationError for a key that is not an axis of ``m`` or a value it does not hold.
    """
    for key, values in (only or {}).items():
        if key not in m.axes:
            raise AblationError(
                f"--only {key}: not an axis of {m.path} (axes: {', '.join(m.axes)})"
            )
        unknown = [v for v in values if v not in m.axes[key]]
        if unknown:
            raise AblationError(
                f"--only {key}: {unknown} not among the axis's values {m.axes[key]} ({m.path})"
            )
    return [c for c in cells if all(c.values[k] in v for k, v in (only or {}).items())]


def expand(m: Matrix) -> list[Cell]:
    """The cells of ``m``: the axes' product in file order, minus the excludes.

    Raises AblationError when nothing is left or two cells resolve to the same config.
    """
    base = m.base_config()
    keys = list(m.axes)
    cells, seen = [], {}
    for combo in itertools.product(*(m.axes[k] for k in keys)):
        values = dict(zip(keys, combo))
        if any(all(values[k] == v for k, v in ex.items()) for ex in m.excludes):
            continue
        try:
            cfg = from_dict(nest(values), f"{m.path}: cell {values}", base=base)
        except ConfigError as e:
            raise AblationError(str(e)) from None
        cid = cell_id(cfg, m.dataset_label)
        if cid in seen:
            raise AblationError(
                f"{m.path}: cells {seen[cid]} and {values} resolve to the same "
                "config (duplicate axis values?)"
            )
        seen[cid] = values
        cells.append(Cell(cid, values, cfg, group_id(cfg, m.dataset_label)))
    if not cells:
        raise AblationError(
            f"{m.path}: axes/exclude: the matrix is empty (every combination is excluded)"
        )
    return cells


def bop_root(m: Matrix) -> Path:
    """The matrix's BOP root, or AblationError naming the matrix file and its dataset."""
    root = Path(m.dataset)
    if not root.is_dir():
        raise AblationError(
            f"{m.path}: dataset = {m.dataset!r} is not a directory "
            "(expected a BOP root; pass one with --dataset ROOT)"
        )
    return root
