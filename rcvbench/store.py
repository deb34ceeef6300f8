"""The run store of an ablation matrix and the runs root it shares with the other stores:
where every file lives, declared once for ``ablation`` (which fills a store) and ``report``
(which draws from one)::

    runs/                      the runs root
      datasets/<dataset id>/   synthetic datasets, each generated once for every store
      samples/                 the sample cache (a key names its content: any store may read)
      <matrix>/                a store:
        matrix.toml            the spec this store was run with (copied)
        cells.json             the manifest: every cell's id, axis values, group, config
        train/<group>/         one training run per group (rcvbench.runs' layout)
                               + trained.json (+ adopted.json: networks copied in)
        cells/<cell_id>/       evaluate()'s files + cell.json, and ``done`` written last
        results.parquet        every done cell: one row per (cell, object)
        .lock                  host and pid of the driver running the store (one at a time)

A cell counts as finished only when its ``done`` marker exists (:meth:`Store.mark_done`,
written after everything else of the cell), so an interrupted run resumes where it
stopped. :func:`store_lock` keeps a second driver out of a running store.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rcvbench.atomic import atomic_write_text
from rcvbench.errors import AblationError

MATRIX_FILE = "matrix.toml"
MANIFEST = "cells.json"
RESULTS = "results.parquet"
LOCK = ".lock"
TRAINED = "trained.json"  # a group's training is finished: its facts (train/<group>/)
ADOPTED = "adopted.json"  # networks a group copied in, and from where (train/<group>/)
CELL_META = "cell.json"  # a cell's values and its training's facts (cells/<cell_id>/)
DONE = "done"  # written last: the cell is finished (cells/<cell_id>/)


@dataclass(frozen=True)
class Store:
    """Paths of a matrix's run store, ``root`` = ``<runs root>/<matrix>/``."""

    root: Path

    # -- what the stores of one runs root share

    @property
    def runs_root(self) -> Path:
        return self.root.parent

    @property
    def samples(self) -> Path:
        """The sample cache shared by every store under the runs root (keys name content)."""
        return self.runs_root / "samples"

    @property
    def datasets(self) -> Path:
        """Synthetic datasets, ``<dataset id>/`` each, shared by every store under the root."""
        return self.runs_root / "datasets"

    def others(self) -> list[Store]:
        """Every other folder of the runs root as a store, in name order (``datasets/`` and
        ``samples/`` among them: they hold no training)."""
        return [
            Store(p)
            for p in sorted(self.runs_root.iterdir())
            if p.name != self.root.name and p.is_dir()
        ]

    # -- this store's own files

    @property
    def matrix_file(self) -> Path:
        return self.root / MATRIX_FILE

    @property
    def manifest_file(self) -> Path:
        return self.root / MANIFEST

    @property
    def results(self) -> Path:
        return self.root / RESULTS

    @property
    def lock_file(self) -> Path:
        return self.root / LOCK

    @property
    def train_root(self) -> Path:
        return self.root / "train"

    def train_dir(self, group: str) -> Path:
        return self.train_root / group

    def train_dirs(self) -> list[Path]:
        """Every group's training folder, in name order."""
        return sorted(self.train_root.glob("*/"))

    def trained_file(self, group: str) -> Path:
        return self.train_dir(group) / TRAINED

    def cell_dir(self, cid: str) -> Path:
        return self.root / "cells" / cid

    def cell_meta(self, cid: str) -> Path:
        return self.cell_dir(cid) / CELL_META

    def is_done(self, cid: str) -> bool:
        return (self.cell_dir(cid) / DONE).exists()

    def mark_done(self, cid: str) -> None:
        """The cell is finished: call after everything else of it is written."""
        atomic_write_text(self.cell_dir(cid) / DONE, f"{time.time()}\n")

    def manifest(self) -> list[dict[str, Any]]:
        """``cells.json`` (every cell's id, values, group and config); [] without one."""
        path = self.manifest_file
        return json.loads(path.read_text()) if path.exists() else []

    def write_manifest(self, cells: list[dict[str, Any]]) -> None:
        atomic_write_text(self.manifest_file, json.dumps(cells, indent=1))

    def lock_held(self) -> bool:
        """Whether a live driver holds this store's lock (see :func:`store_lock`)."""
        path = self.lock_file
        return path.exists() and not _stale_lock(path, socket.gethostname())


@contextlib.contextmanager
def store_lock(root: Path) -> Iterator[None]:
    """One driver per run store: ``root/.lock`` holds its host and pid while it runs.

    A lock whose process is gone (same host), or an unreadable one older than 10 s, is
    stale and taken over; a live one raises AblationError.
    """
    root.mkdir(parents=True, exist_ok=True)
    path = root / LOCK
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


__all__ = [
    "Store",
    "store_lock",
    "MATRIX_FILE",
    "MANIFEST",
    "RESULTS",
    "LOCK",
    "TRAINED",
    "ADOPTED",
    "CELL_META",
    "DONE",
]
