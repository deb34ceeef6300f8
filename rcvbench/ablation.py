"""Ablation matrices: a TOML file -> cells -> trained and evaluated runs -> one results table.

A matrix file (``ablations/*.toml``) names the dataset, the preset, base overrides, the axes
to vary, excluded combinations, the metrics and the paper tables it regenerates::

    name = "cascade_vs_parallel"            # default: the file's stem
    description = "..."
    dataset = "synthetic"                   # or a BOP root (LM-O, YCB-V)
    benchmark = "lmo"                       # lmo | ycbv: which paper columns ours sit beside
    preset = "smoke"
    tables = ["e2evs2s_combined", "e2evs2s_occLINEMOD"]
    metrics = ["miou", "vcs", "score_acc_add_or_adds"]
    figures = ["per_object", "training_curves", "runtime"]
    record = false                          # a recording.rrd per cell (for snapshots)

    [base]                                  # config overrides, as in a config TOML
    data.objects = [1]

    [axes]                                  # dotted config key -> values
    "model.architecture" = ["parallel", "cascade"]
    "loss.name" = ["Ls", "Lr+Lbce"]
    "eval.icp" = [false, true]

    [[exclude]]                             # every key/value must match to exclude
    "model.architecture" = "cascade"
    "loss.name" = "Ls"

    [resources]                             # per training job (Ray: task resources)
    num_cpus = 1
    num_gpus = 0

Cells are the product of the axes minus the excludes, in file order. Every id comes from
the scopes the config's fields declare (``rcvbench.config.digest``): a cell's id digests
every scope (runtime fields such as the run name, device and threads are in none), with the
dataset named by its label, never by an absolute path, so ids are the same on every machine.

Reuse: cells whose configs differ only in what shapes no network (the ``eval`` and
``record`` scopes) share one training job, the group (:func:`group_id`: the networks' ids
and the objects); the network is trained once into ``train/<group>/`` and each cell is
evaluated from it. Across groups, a cascade whose ED_S is the same network
(:func:`rcvbench.runs.network_id`: e.g. L_eps vs L_r, another M or other keypoints)
adopts the finished ED_S of another group instead of training it again
(:func:`rcvbench.runs.adopt_network`); such jobs run in a second phase.
Across matrices (``share``, on by default; ``rcvbench ablate --no-share`` turns it off): before
a group trains, every network of every object is adopted from a finished, equal network
(same :func:`rcvbench.runs.network_id`, same dataset) of another store under the same runs
root (``runs/*/train/*``), skipping stores whose driver is running. Adopted networks keep the
donor's history, hence its training and convergence seconds; ``trained.json`` says which were
adopted and from where (``adopted``: {obj: {network: "<matrix>/train/<group>"}}).

The run store, ``runs/<matrix>/``::

    matrix.toml            the spec this store was run with (copied)
    cells.json             the manifest: every cell's id, axis values, group, config
    train/<group>/         one training run per group (train.train's layout) + trained.json
                           (+ adopted.json: networks copied in, written as they are adopted)
    cells/<cell_id>/       evaluate()'s files + cell.json, and ``done`` written last
    results.parquet        every done cell: one row per (cell, object)
    .lock                  host and pid of the driver running the store (one at a time)

Synthetic datasets live beside the stores, ``runs/datasets/<dataset id>/``: each is
generated once and used by every store under ``runs`` whose cells ask for it; so does the
samples cache, ``runs/samples/`` (a cached sample's key names its dataset files, split,
object and sample settings, so any group may read what another built).

A cell counts as finished only when its ``done`` marker exists (written atomically after its
results), so an interrupted run resumes where it stopped: finished cells are skipped,
training resumes from its last checkpoint, and ``results.parquet`` is rebuilt from the done
cells each time (no duplicate, no lost row).

Executors: ``local`` (a process pool of ``workers`` processes, one training job each, torch
threads = ``threads``; ``workers = 0`` runs in this process) and ``ray`` (one Ray task per
training job with the matrix's ``num_cpus``/``num_gpus``; ``address`` names a cluster, none
starts or joins a local Ray). Every process needs rcvbench installed and the run store on
a shared filesystem.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import math
import os
import resource
import socket
import sys
import threading
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any

from rcvbench import columns
from rcvbench.config import (
    OBJECTS,
    SCOPES,
    Config,
    atomic_write_bytes,
    atomic_write_text,
    digest,
    flatten,
    from_dict,
    networks_of,
    to_dict,
)
from rcvbench.errors import AblationError, CheckpointError, ConfigError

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
EXECUTORS = ("local", "ray")
FIGURES = ("per_object", "runtime", "votes", "training_curves", "snapshots", "learning_curve")
# Columns of results.parquet a matrix may list under ``metrics`` (the report's cells table).
METRICS = (
    *columns.SUMMARY_ACCURACY,  # acc_add_or_adds, auc_adds, auc_add_or_adds (+ _icp)
    "miou",
    "vcs",
    "kp_err_mm",
    "failed",
    "fps",
    "t_segment_ms",
    "t_sample_ms",
    "t_regress_ms",
    "t_vote_ms",
    "t_fit_ms",
    "t_icp_ms",
    *columns.SCORES,  # the same with the cell's ICP setting: score_acc_add_or_adds, ...
    "train_miou",
    "train_vcs",
    "train_radius_err_mm",
    "train_vcs_const",
    "train_vcs_frame_mean",
    "train_seconds",
    "converge_seconds",
    "params",
    "memory_mb",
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
    preset: str = "smoke"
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
        preset=want("preset", str, "smoke"),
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


def _nest(flat: dict[str, Any]) -> dict[str, Any]:
    """``{"model.backend": x}`` -> ``{"model": {"backend": x}}``."""
    out: dict[str, Any] = {}
    for key, value in flat.items():
        *parents, leaf = key.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def _is_config_key(key: str) -> bool:
    node: Any = Config()
    for part in key.split("."):
        if not is_dataclass(node) or part not in {f.name for f in fields(node)}:
            return False
        node = getattr(node, part)
    return not is_dataclass(node)


def _check_axes(m: Matrix) -> None:
    base = m.base_config()
    if not m.axes:
        raise AblationError(
            f"{m.path}: axes: no axis (expected at least one dotted config key "
            "with a list of values)"
        )
    for key, values in m.axes.items():
        if not _is_config_key(key):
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
                from_dict(_nest({key: v}), f"{m.path}: axes", base=base)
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
            cfg = from_dict(_nest(values), f"{m.path}: cell {values}", base=base)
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


# --- the run store ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Store:
    """Paths of a matrix's run store (``runs/<matrix>/``)."""

    root: Path

    def train_dir(self, group: str) -> Path:
        return self.root / "train" / group

    def cell_dir(self, cid: str) -> Path:
        return self.root / "cells" / cid

    def is_done(self, cid: str) -> bool:
        return (self.cell_dir(cid) / "done").exists()

    @property
    def results(self) -> Path:
        return self.root / "results.parquet"

    @property
    def samples(self) -> Path:
        """The sample cache shared by every store under the runs root (keys name content)."""
        return self.root.parent / "samples"


@contextlib.contextmanager
def store_lock(root: Path):
    """One driver per run store: ``root/.lock`` holds its host and pid while it runs.

    A lock whose process is gone (same host), or an unreadable one older than 10 s, is
    stale and taken over; a live one raises AblationError.
    """
    root.mkdir(parents=True, exist_ok=True)
    path = root / ".lock"
    me = {"host": socket.gethostname(), "pid": os.getpid()}
    for _ in range(3):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            if _stale_lock(path, me["host"]):
                path.unlink(missing_ok=True)
                continue
            raise AblationError(
                f"{root}: another `rcvbench ablate` is running this store ({path.read_text()!r}); "
                f"wait for it, or delete {path} if that process is gone"
            ) from None
        with os.fdopen(fd, "w") as f:
            json.dump(me, f)
        break
    else:
        raise AblationError(f"{path}: could not take the run store's lock")
    try:
        yield
    finally:
        path.unlink(missing_ok=True)


def _stale_lock(path: Path, host: str) -> bool:
    try:
        other = json.loads(path.read_text())
    except (OSError, ValueError):
        try:
            return time.time() - path.stat().st_mtime > 10.0
        except OSError:
            return True
    if other.get("host") != host:
        return False
    try:
        os.kill(int(other["pid"]), 0)
    except ProcessLookupError:
        return True
    except (PermissionError, KeyError, ValueError, TypeError):
        return False
    return False


def prepare_store(
    m: Matrix, cells: list[Cell], runs: str | os.PathLike[str] = "runs", progress: bool = True
) -> tuple[Store, dict[str, str]]:
    """Create ``runs/<matrix>/`` (spec copy, cells.json) and the cells' datasets; returns the
    store and {group: dataset root} (:func:`dataset_roots`)."""
    store = Store(Path(runs) / m.name)
    store.root.mkdir(parents=True, exist_ok=True)
    if Path(m.path).exists():
        atomic_write_text(store.root / "matrix.toml", Path(m.path).read_text())
    manifest = [
        {"cell_id": c.cell_id, "group": c.group, "values": c.values, "config": to_dict(c.config)}
        for c in cells
    ]
    atomic_write_text(store.root / "cells.json", json.dumps(manifest, indent=1))
    return store, dataset_roots(m, cells, Path(runs), progress)


def dataset_roots(m: Matrix, cells: list[Cell], runs: Path, progress: bool) -> dict[str, str]:
    """{group: dataset root} of the cells: the matrix's BOP root, or for the synthetic
    dataset ``runs/datasets/<dataset id>/``, one per ``synth`` config among the cells (a
    ``synth.*`` axis gives several), generated once and shared by every store under ``runs``
    (so a matrix that asks for thousands of frames reuses another's)."""
    if m.dataset != "synthetic":
        return {c.group: str(_bop_root(m)) for c in cells}
    from rcvbench.data import synth

    roots: dict[str, str] = {}
    for c in cells:
        root = runs / "datasets" / synth.dataset_id(c.config.synth, c.config.seed)
        if str(root) not in roots.values():
            synth.ensure(root, c.config.synth, seed=c.config.seed, progress=progress)
        roots[c.group] = str(root)
    return roots


def check_objects_present(m: Matrix, cells: list[Cell], roots: dict[str, str]) -> None:
    """AblationError, before anything trains, if a cell's object has no visible instance
    in its train or test split (each object trains for minutes before its test split is
    read); it names the matrix file, the object, the split and the dataset."""
    from rcvbench.data.bop import BopDataset

    datasets: dict[str, Any] = {}
    seen: set[tuple[str, str, int, float]] = set()
    for cell in cells:
        root = roots[cell.group]
        dataset = datasets.setdefault(root, BopDataset(root))
        data = cell.config.data
        for split in (data.train_split, data.test_split):
            for obj_id in data.objects:
                key = (root, split, obj_id, data.min_visib_fract)
                if key in seen:
                    continue
                seen.add(key)
                if not dataset.frame_keys(split, [obj_id], data.min_visib_fract):
                    knob = "train_scenes" if split == data.train_split else "test_scenes"
                    hint = f" (raise synth.{knob})" if m.dataset == "synthetic" else ""
                    raise AblationError(
                        f"{m.path}: object {obj_id} has no visible instance in split "
                        f"{split!r} of {root}{hint}"
                    )


def _bop_root(m: Matrix) -> Path:
    """The matrix's BOP root, or AblationError naming the matrix file and its dataset."""
    root = Path(m.dataset)
    if not root.is_dir():
        raise AblationError(
            f"{m.path}: dataset = {m.dataset!r} is not a directory "
            "(expected a BOP root; pass one with --dataset ROOT)"
        )
    return root


# --- one training job (runs in a worker) ------------------------------------------------------


@dataclass(frozen=True)
class Job:
    """What a worker needs for one training group: plain data, picklable for any executor."""

    store: str
    dataset_root: str
    group: str
    cells: tuple[tuple[str, dict[str, Any], dict[str, Any]], ...]  # (cell_id, values, config)
    threads: int = 1
    record: bool = False
    progress: bool = False
    donors: tuple[tuple[str, dict[str, Any]], ...] = ()  # (group, config): ED_S to adopt
    share: bool = False  # adopt finished networks from the other stores beside this one
    dataset_label: str = "synthetic"  # Matrix.dataset_label: donors must have trained on it


def run_job(job: Job) -> list[str]:
    """Train the group's network (resuming) and evaluate each of its unfinished cells.

    Returns the ids of the cells it finished. Everything is written into the store.
    """
    import torch

    from rcvbench import evaluate
    from rcvbench.data.bop import BopDataset

    torch.set_num_threads(job.threads)
    store = Store(Path(job.store))
    dataset = BopDataset(job.dataset_root)
    configs = [(cid, values, _runtime_config(d, job.threads)) for cid, values, d in job.cells]
    train_dir = store.train_dir(job.group)
    adopted = _adopt_segmentation(store, job, configs[0][2])
    if job.share:
        _adopt_from_other_matrices(store, job, configs[0][2])
    cache = store.samples  # one sample cache for every store and group on the runs root
    trained = _ensure_trained(configs[0][2], train_dir, dataset, job.progress, adopted, cache)
    finished = []
    for cid, values, cfg in configs:
        if store.is_done(cid):
            continue
        cell_dir = store.cell_dir(cid)
        cell_dir.mkdir(parents=True, exist_ok=True)
        recorder = _recorder(cfg, cell_dir, cid) if job.record else None
        t0 = time.perf_counter()
        try:
            evaluate.evaluate(
                train_dir,
                cfg,
                dataset=dataset,
                out_dir=cell_dir,
                recorder=recorder,
                progress=job.progress,
                cache_dir=cache,
            )
        finally:
            if recorder is not None:
                recorder.close()
        meta = {
            "cell_id": cid,
            "group": job.group,
            "values": values,
            "eval_seconds": time.perf_counter() - t0,
            **trained,
        }
        atomic_write_text(cell_dir / "cell.json", json.dumps(meta, indent=1))
        atomic_write_text(cell_dir / "done", f"{time.time()}\n")  # last: the cell is finished
        finished.append(cid)
    return finished


def _adopt_segmentation(store: Store, job: Job, cfg: Config) -> dict[str, str]:
    """Copy a finished, equal ED_S from a donor group (runs.adopt_network), per object.

    Returns {obj_id: donor group} of what was adopted (nothing once trained.json exists).
    """
    from rcvbench import runs

    train_dir = store.train_dir(job.group)
    if (train_dir / "trained.json").exists() or cfg.model.architecture != "cascade":
        return {}
    adopted = {}
    for obj_id in cfg.data.objects:
        for group, d in job.donors:
            donor = from_dict(d, "cells.json")
            if runs.adopt_network(store.train_dir(group), donor, train_dir, cfg, obj_id, "ed_s"):
                adopted[str(obj_id)] = group
                _note_adopted(train_dir, obj_id, "ed_s", f"{store.root.name}/train/{group}")
                break
    return adopted


def _adopt_from_other_matrices(store: Store, job: Job, cfg: Config) -> None:
    """Copy every finished network of the group that another store's training has too.

    Donors: ``<runs>/<other matrix>/train/<group>/`` with the config in its config.toml;
    per object and network the first one, in path order, that :func:`runs.adopt_network`
    accepts (equal network hash, all epochs trained). Unreadable donors are skipped.
    """
    from rcvbench import runs
    from rcvbench.models import build_model

    train_dir = store.train_dir(job.group)
    if (train_dir / "trained.json").exists():
        return
    donors = _other_trainings(store, job.dataset_label)
    for network in build_model(cfg).networks():
        want = runs.network_id(cfg, network)
        for obj_id in cfg.data.objects:
            for src_dir, src_cfg in donors:
                if runs.network_id(src_cfg, network) != want:
                    continue
                try:
                    if not runs.adopt_network(src_dir, src_cfg, train_dir, cfg, obj_id, network):
                        continue
                except CheckpointError:  # unreadable, or not the config its folder says
                    continue
                _note_adopted(train_dir, obj_id, network, src_dir.relative_to(store.root.parent))
                break


def _other_trainings(store: Store, dataset_label: str) -> list[tuple[Path, Config]]:
    """(train dir, config) of the other stores' groups under ``store``'s runs root.

    Only groups trained on ``dataset_label`` (their folder name is their group id; a
    synthetic dataset is named by its id, which the networks' ids include) and only stores
    whose lock is free: a running driver may be between a network's last and best checkpoint.
    """
    from rcvbench.config import load

    out = []
    for root in sorted(store.root.parent.iterdir()):
        if root.name == store.root.name or not root.is_dir() or _lock_held(root):
            continue
        for train_dir in sorted((root / "train").glob("*/")):
            try:
                cfg = load(train_dir / "config.toml")
            except (ConfigError, OSError, ValueError):
                continue
            if group_id(cfg, dataset_label) != train_dir.name:
                continue  # another dataset, or not a group of an ablation store
            out.append((train_dir, cfg))
    return out


def _lock_held(root: Path) -> bool:
    """Whether a live driver holds ``root/.lock`` (see :func:`store_lock`)."""
    path = root / ".lock"
    return path.exists() and not _stale_lock(path, socket.gethostname())


def _note_adopted(train_dir: Path, obj_id: int, network: str, source: str | Path) -> None:
    """Add ``{obj: {network: source}}`` to ``train_dir/adopted.json`` (kept over resumes)."""
    notes = _adopted_notes(train_dir)
    notes.setdefault(str(obj_id), {})[network] = str(source)
    atomic_write_text(train_dir / "adopted.json", json.dumps(notes, indent=1))


def _adopted_notes(train_dir: Path) -> dict[str, dict[str, str]]:
    """``train_dir/adopted.json``: {obj: {network: source}}, empty when nothing was adopted."""
    path = train_dir / "adopted.json"
    return json.loads(path.read_text()) if path.exists() else {}


def _runtime_config(d: dict[str, Any], threads: int) -> Config:
    cfg = from_dict(d, "cells.json")
    return replace(cfg, train=replace(cfg.train, threads=threads))


def _recorder(cfg: Config, cell_dir: Path, cid: str) -> Any:
    from rcvbench import recording

    return recording.open_recorder(cell_dir / "recording.rrd", cid, config=cfg.record)


def _ensure_trained(
    cfg: Config,
    train_dir: Path,
    dataset: Any,
    progress: bool,
    adopted: dict[str, str],
    cache_dir: Path | None = None,
) -> dict[str, Any]:
    """Train into ``train_dir`` unless ``trained.json`` says it is done; returns its facts.

    adopted: {obj_id: group} whose ED_S was copied in (memory and time then leave it out).
    ``adopted.json`` (every network copied in, and from where) becomes ``adopted``; a group
    that trained nothing itself reports its donors' memory (their trained.json) instead.
    """
    import torch

    from rcvbench import runs, train
    from rcvbench.backends import count_parameters
    from rcvbench.models import build_model

    marker = train_dir / "trained.json"
    if marker.exists():
        return json.loads(marker.read_text())
    cuda = torch.cuda.is_available() and runs.resolve_device(cfg.train.device).type == "cuda"
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    t0 = time.perf_counter()
    train.train(
        cfg, train_dir, dataset=dataset, resume=True, progress=progress, cache_dir=cache_dir
    )
    seconds = time.perf_counter() - t0
    if cuda:
        memory, memory_kind = torch.cuda.max_memory_allocated() / 2**20, "cuda_max_allocated"
    else:
        memory, memory_kind = _peak_rss_mb(), "cpu_peak_rss"
    networks = build_model(cfg).networks()
    notes = _adopted_notes(train_dir)
    if _covers(notes, cfg.data.objects, networks):
        donors = {s for nets in notes.values() for s in nets.values()}
        memory, memory_kind = _donor_memory(train_dir.parents[2], donors) or (memory, memory_kind)
    facts = {
        "params": sum(count_parameters(n) for n in networks.values()),
        **{f"params_{name}": count_parameters(n) for name, n in networks.items()},
        "memory_mb": memory,
        "memory_kind": memory_kind,
        "train_wall_seconds": seconds,
        "adopted_ed_s": adopted,
        "adopted": notes,
        "history": _history_facts(train_dir),
    }
    atomic_write_text(marker, json.dumps(facts, indent=1))
    return facts


def _donor_memory(runs: Path, donors: set[str]) -> tuple[float, str] | None:
    """The largest training memory of ``donors`` (train dirs relative to ``runs``), or None
    when one has no readable trained.json or they measured different kinds of memory."""
    facts = []
    for donor in donors:
        try:
            facts.append(json.loads((runs / donor / "trained.json").read_text()))
        except (OSError, ValueError):
            return None
    kinds = {f.get("memory_kind") for f in facts}
    if len(kinds) != 1 or any(not isinstance(f.get("memory_mb"), int | float) for f in facts):
        return None
    return max(f["memory_mb"] for f in facts), kinds.pop()


def _peak_rss_mb() -> float:
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux, bytes on macOS
    return rss / (2**20 if sys.platform == "darwin" else 2**10)


# Validation numbers of each network's best epoch kept per object (as % where a ratio):
# mIoU, VCS, ED_M's median radius error in mm and its two no-shape baselines.
_BEST_EPOCH_FACTS = {
    "val_miou": 100.0,
    "val_vcs": 100.0,
    "val_radius_err_mm": 1.0,
    "val_vcs_const": 100.0,
    "val_vcs_frame_mean": 100.0,
}


def _history_facts(train_dir: Path) -> dict[str, dict[str, float]]:
    """Per object: best-epoch validation mIoU/VCS (%), training and convergence seconds.

    Convergence time (Tab. geoLoss, convergenceTrainableParam): the seconds of every epoch
    up to and including each network's best epoch, summed over the object's networks.
    """
    from rcvbench.train import best_row

    path = train_dir / "history.json"
    history = json.loads(path.read_text()) if path.exists() else {}
    out = {}
    for obj_key, nets in history.items():
        facts = {"train_seconds": 0.0, "converge_seconds": 0.0}
        for network, rows in nets.items():
            rows = [{k: (math.nan if v is None else v) for k, v in r.items()} for r in rows]
            best = best_row(rows)
            facts["train_seconds"] += sum(r["seconds"] for r in rows)
            if best is None:
                continue
            facts["converge_seconds"] += sum(
                r["seconds"] for r in rows if r["epoch"] <= best["epoch"]
            )
            for metric, scale in _BEST_EPOCH_FACTS.items():
                if metric in best:
                    facts[f"train_{metric[4:]}_{network}"] = scale * best[metric]
        out[str(int(obj_key.split("_")[-1]))] = facts
    return out


# --- gathering --------------------------------------------------------------------------------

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
        meta = json.loads((cell_dir / "cell.json").read_text())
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


# --- executors --------------------------------------------------------------------------------


def make_jobs(
    store: Store,
    dataset_roots: dict[str, str],
    cells: list[Cell],
    threads: int = 1,
    record: bool = False,
    progress: bool = False,
    share: bool = False,
    dataset_label: str = "synthetic",
) -> list[list[Job]]:
    """Jobs in phases: one job per training group that still has an unfinished cell.

    Groups whose ED_S is the same network (runs.network_id) share it: the first such
    pending group runs in phase 0 and trains it, the others run in phase 1 and adopt it
    (every other group with that ED_S is a donor, so a store trained earlier also gives).
    share: each job first adopts what the other matrices' stores (same runs root, trained
    on ``dataset_label``) have finished.
    """
    from rcvbench.runs import network_id

    first: dict[str, Cell] = {}  # group -> its first cell
    for c in cells:
        first.setdefault(c.group, c)
    seg_key = {
        g: network_id(c.config, "ed_s") if c.config.model.architecture == "cascade" else None
        for g, c in first.items()
    }
    pending: dict[str, list[Cell]] = {}
    for c in cells:
        if not store.is_done(c.cell_id):
            pending.setdefault(c.group, []).append(c)
    objects = {g: set(c.config.data.objects) for g, c in first.items()}
    phases: list[list[Job]] = [[], []]
    claimed: set[tuple[str, int]] = set()  # (ED_S network id, object) a phase-0 job trains
    for g, cs in pending.items():
        key = seg_key[g]
        # ED_S is adopted object by object: only a group with one of our objects can give
        donors = tuple(
            (d, to_dict(first[d].config))
            for d in first
            if d != g and key and seg_key[d] == key and objects[d] & objects[g]
        )
        mine = {(key, o) for o in objects[g]} if key else set()
        phase = 1 if mine & claimed else 0
        claimed |= mine
        cell_specs = tuple((c.cell_id, c.values, to_dict(c.config)) for c in cs)
        job = Job(
            str(store.root),
            dataset_roots.get(g, ""),
            g,
            cell_specs,
            threads=threads,
            record=record,
            progress=progress,
            donors=donors,
            share=share,
            dataset_label=dataset_label,
        )
        phases[phase].append(job)
    return [p for p in phases if p]


Errors = list[tuple[Job, Exception]]


def _run_local(jobs: list[Job], workers: int, on_done: Callable[[Job, list[str]], None]) -> Errors:
    """Run the jobs; returns the (job, error) of each that failed (the others go on)."""
    if workers <= 0:
        errors = []
        for job in jobs:
            try:
                on_done(job, run_job(job))
            except Exception as e:
                errors.append((job, e))
        return errors
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # spawn + one job per process: a fresh torch per job, and peak RSS is that job's own.
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        max_workers=workers,
        mp_context=ctx,
        max_tasks_per_child=1,
        initializer=_exit_with_driver,
        initargs=(os.getpid(),),
    ) as pool:
        futures = {pool.submit(run_job, job): job for job in jobs}
        errors = []
        for fut in as_completed(futures):
            try:
                on_done(futures[fut], fut.result())
            except Exception as e:  # keep the other jobs going; report them all at the end
                errors.append((futures[fut], e))
    return errors


def _exit_with_driver(driver: int, poll_s: float = 0.5) -> None:
    """Pool-worker initializer: end this worker as soon as its driver process is gone.

    A pool worker outlives a driver killed on its own (SIGTERM/SIGKILL to its pid, not its
    group) and would go on training into the store while the next ``rcvbench ablate``,
    finding the lock stale, trains the same group beside it.
    """

    def watch() -> None:
        while os.getppid() == driver:
            time.sleep(poll_s)
        os._exit(1)  # checkpoints are written atomically: nothing is left half-written

    threading.Thread(target=watch, name="exit-with-driver", daemon=True).start()


def _run_ray(
    jobs: list[Job],
    address: str | None,
    num_cpus: float,
    num_gpus: float,
    on_done: Callable[[Job, list[str]], None],
) -> Errors:
    try:
        import ray
    except ImportError:
        raise AblationError(
            "executor ray: ray is not installed (pip install 'rcvbench[ray]')"
        ) from None
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=num_cpus, num_gpus=num_gpus, max_retries=1)(run_job)
    pending = {remote.remote(job): job for job in jobs}
    errors = []
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        job = pending.pop(ready[0])
        try:
            on_done(job, ray.get(ready[0]))
        except Exception as e:
            errors.append((job, e))
    return errors


def _raise_first(errors: Errors) -> None:
    if not errors:
        return
    for job, e in errors[1:]:
        print(f"ablation: group {job.group} failed too: {e!r}", file=sys.stderr)
    raise errors[0][1]


@dataclass
class RunReport:
    """What :func:`run_matrix` did: the store, the results table, counts and seconds."""

    store: Store
    results: Any  # pandas DataFrame
    cells: list[Cell]
    skipped: int
    finished: int
    seconds: float


def run_matrix(
    m: Matrix,
    runs: str | os.PathLike[str] = "runs",
    executor: str = "local",
    workers: int = 1,
    threads: int = 1,
    address: str | None = None,
    progress: bool = True,
    share: bool = True,
) -> RunReport:
    """Run every unfinished cell of ``m`` and gather ``runs/<matrix>/results.parquet``.

    executor: ``local`` (``workers`` processes; 0 runs in this process) or ``ray``
    (``address`` of a cluster, or None for a local Ray). ``threads``: torch threads per job.
    Finished cells are skipped; interrupted ones resume. Live progress (cells done, ETA) goes
    to stderr unless ``progress`` is False. ``share``: adopt finished networks from the other
    matrices' stores under ``runs`` instead of training them again (module docstring).
    """

    if executor not in EXECUTORS:
        raise AblationError(f"--executor {executor!r} is not one of {', '.join(EXECUTORS)}")
    t0 = time.perf_counter()
    cells = expand(m)
    if m.dataset != "synthetic":
        _bop_root(m)  # before the store exists: a wrong root leaves nothing behind
    with store_lock(Path(runs) / m.name):
        return _run_locked(m, cells, runs, executor, workers, threads, address, progress, share, t0)


def _run_locked(
    m, cells, runs, executor, workers, threads, address, progress, share, t0
) -> RunReport:
    from tqdm import tqdm

    store, roots = prepare_store(m, cells, runs, progress)
    check_objects_present(m, cells, roots)
    skipped = sum(store.is_done(c.cell_id) for c in cells)
    jobs = make_jobs(
        store,
        roots,
        cells,
        threads=threads,
        record=m.record,
        progress=progress and executor == "local" and workers == 0,
        share=share,
        dataset_label=m.dataset_label,
    )
    bar = tqdm(
        total=len(cells),
        initial=skipped,
        unit="cell",
        desc=m.name,
        disable=not progress,
        dynamic_ncols=True,
        file=sys.stderr,
        # tqdm's own ETA is cells per second, and adopting groups finish cells in seconds
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} cells "
        "[{elapsed}{postfix}]",
    )
    jobs_left = sum(len(p) for p in jobs)
    trained_jobs, t_jobs = 0, time.perf_counter()
    bar.set_postfix_str(eta_text(0.0, 0, jobs_left))
    finished = 0

    def on_done(job: Job, done: list[str]) -> None:
        nonlocal finished, jobs_left, trained_jobs
        finished += len(done)
        jobs_left -= 1
        adoption = _adoption_line(store, job.group)
        trained_jobs += not _all_adopted(store, job)
        bar.set_postfix_str(
            eta_text(time.perf_counter() - t_jobs, trained_jobs, jobs_left), refresh=False
        )
        bar.update(len(done))
        if progress and adoption:
            bar.write(adoption, file=sys.stderr)
        gather(store, cells)  # results.parquet is current after every job

    errors: Errors = []
    try:
        # phase 1 adopts the ED_S that phase 0 trains; a failed job does not stop the rest
        # (an adopting job whose donor failed trains its own ED_S)
        for phase in jobs:
            if executor == "local":
                errors += _run_local(phase, workers, on_done)
            else:
                errors += _run_ray(phase, address, m.num_cpus, m.num_gpus, on_done)
        _raise_first(errors)
    except Exception:
        gather(store, cells)
        bar.close()
        raise
    bar.close()
    results = gather(store, cells)
    return RunReport(store, results, cells, skipped, finished, time.perf_counter() - t0)


def eta_text(elapsed_s: float, trained_jobs: int, jobs_left: int) -> str:
    """The progress bar's time left: the run's seconds per job that trained, times the jobs
    left. Jobs that only adopt finished networks take seconds; counting them in the rate
    (as a cells-per-second ETA does) promised hours too few. Rough either way: it runs high
    when jobs left will adopt too, and low just after a resume, whose first jobs finish
    trainings an earlier run began."""
    if jobs_left <= 0:
        return "0 jobs left"
    if trained_jobs == 0:
        return f"{jobs_left} jobs left, ETA after the first training"
    per_job = elapsed_s / trained_jobs
    return (
        f"{jobs_left} jobs left, {_clock(per_job)} per training job, "
        f"ETA {_clock(per_job * jobs_left)}"
    )


def _clock(seconds: float) -> str:
    minutes = round(seconds / 60)
    return f"{minutes // 60}h{minutes % 60:02d}m" if minutes >= 60 else f"{minutes}m"


def _all_adopted(store: Store, job: Job) -> bool:
    """Whether the job trained nothing: every network of every object was adopted."""
    try:
        facts = json.loads((store.train_dir(job.group) / "trained.json").read_text())
        notes, objects = facts["adopted"], job.cells[0][2]["data"]["objects"]
    except (OSError, ValueError, KeyError):
        return False
    networks = [k.removeprefix("params_") for k in facts if k.startswith("params_")]
    return _covers(notes, objects, networks)


def _covers(notes: dict[str, dict[str, str]], objects: Any, networks: Any) -> bool:
    """Whether the adoption notes name every network of every object (nothing trained)."""
    return all(n in notes.get(str(o), {}) for o in objects for n in networks)


def _adoption_line(store: Store, group: str) -> str:
    """One line naming the networks a group adopted and their donors ("" if none)."""
    try:
        notes = json.loads((store.train_dir(group) / "trained.json").read_text())["adopted"]
    except (OSError, ValueError, KeyError):
        return ""
    if not notes:
        return ""
    nets = ", ".join(f"obj {o} {'+'.join(ns)}" for o, ns in notes.items())
    donors = ", ".join(sorted({d for ns in notes.values() for d in ns.values()}))
    return f"{store.root.name}: training {group} adopted {nets} from {donors} (not retrained)"


def format_run(report: RunReport) -> str:
    n = len(report.cells)
    groups = len({c.group for c in report.cells})
    return (
        f"{report.store.root}: {n} cells ({groups} trainings), {report.skipped} already "
        f"done, {report.finished} run now, {len(report.results)} result rows, "
        f"{report.seconds:.1f} s -> {report.store.results}"
    )


__all__ = [
    "Matrix",
    "Cell",
    "Job",
    "Store",
    "RunReport",
    "load_matrix",
    "parse_matrix",
    "expand",
    "cell_id",
    "group_id",
    "store_lock",
    "prepare_store",
    "make_jobs",
    "run_job",
    "gather",
    "run_matrix",
    "format_run",
    "eta_text",
    "VOLATILE_PREFIXES",
    "EXECUTORS",
    "BENCHMARKS",
    "FIGURES",
    "METRICS",
]
