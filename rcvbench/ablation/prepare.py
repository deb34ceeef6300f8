"""Before any job: the store's spec copy and manifest, and every cell's dataset (generated
once per runs root for the synthetic one), each object checked present in its splits."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from rcvbench.ablation.spec import Cell, Matrix, bop_root
from rcvbench.atomic import atomic_write_text
from rcvbench.config import to_dict
from rcvbench.errors import AblationError
from rcvbench.store import Store


def prepare_store(
    m: Matrix,
    cells: list[Cell],
    runs: str | os.PathLike[str] = "runs",
    progress: bool = True,
    todo: list[Cell] | None = None,
) -> tuple[Store, dict[str, str]]:
    """Create ``runs/<matrix>/`` (spec copy, cells.json of every cell) and the datasets of
    the cells to run (``todo``, default all); returns the store and {group: dataset root}
    of those (:func:`dataset_roots`)."""
    store = Store(Path(runs) / m.name)
    store.root.mkdir(parents=True, exist_ok=True)
    if Path(m.path).exists():
        atomic_write_text(store.matrix_file, Path(m.path).read_text())
    manifest = [
        {"cell_id": c.cell_id, "group": c.group, "values": c.values, "config": to_dict(c.config)}
        for c in cells
    ]
    store.write_manifest(manifest)
    return store, dataset_roots(m, cells if todo is None else todo, Path(runs), progress)


def dataset_roots(m: Matrix, cells: list[Cell], runs: Path, progress: bool) -> dict[str, str]:
    """{group: dataset root} of the cells: the matrix's BOP root, or for the synthetic
    dataset ``runs/datasets/<dataset id>/``, one per ``synth`` config among the cells (a
    ``synth.*`` axis gives several), generated once and shared by every store under ``runs``
    (so a matrix that asks for thousands of frames reuses another's)."""
    if m.dataset != "synthetic":
        return {c.group: str(bop_root(m)) for c in cells}
    from rcvbench.data import synth

    datasets = Store(Path(runs) / m.name).datasets
    roots: dict[str, str] = {}
    for c in cells:
        root = datasets / synth.dataset_id(c.config.synth, c.config.seed)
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
