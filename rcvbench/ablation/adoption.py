"""Adopting finished networks instead of training them again.

Within a matrix, a group with a network in common with another group's (same
:func:`rcvbench.runs.network_id`: a cascade's ED_S or its ED_M) copies that group's finished
network (:func:`adopt_within_matrix`; such a job waits for the job training it,
:func:`rcvbench.ablation.jobs.make_jobs`). Across matrices
(``share``), every network of every object is copied from a finished, equal network of
another store under the same runs root (:func:`adopt_from_other_matrices`), skipping stores
whose driver is running. ``adopted.json`` in the group's folder says what was copied and
from where ({obj: {network: "<matrix>/train/<group>"}}); ``trained.json`` keeps it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rcvbench.ablation.spec import group_id
from rcvbench.atomic import atomic_write_text
from rcvbench.config import Config, from_dict, networks_of
from rcvbench.errors import CheckpointError, ConfigError
from rcvbench.store import ADOPTED, TRAINED, Store

if TYPE_CHECKING:
    from rcvbench.ablation.jobs import Job


def adopt_within_matrix(store: Store, job: Job, cfg: Config) -> dict[str, str]:
    """Copy every finished network equal to one of a donor group's (runs.adopt_network), per
    object and network; ``adopted.json`` notes each copy.

    Returns {obj_id: donor group} of the ED_S adopted (trained.json's ``adopted_ed_s``;
    nothing once trained.json exists).
    """
    from rcvbench import runs

    train_dir = store.train_dir(job.group)
    if store.trained_file(job.group).exists():
        return {}
    donors = [(group, from_dict(d, "cells.json")) for group, d in job.donors]
    adopted_ed_s = {}
    for obj_id in cfg.data.objects:
        for network in networks_of(cfg):
            for group, donor in donors:
                src = store.train_dir(group)
                if runs.adopt_network(src, donor, train_dir, cfg, obj_id, network):
                    _note_adopted(train_dir, obj_id, network, f"{store.root.name}/train/{group}")
                    if network == "ed_s":
                        adopted_ed_s[str(obj_id)] = group
                    break
    return adopted_ed_s


def adopt_from_other_matrices(store: Store, job: Job, cfg: Config) -> None:
    """Copy every finished network of the group that another store's training has too.

    Donors: ``<runs>/<other matrix>/train/<group>/`` with the config in its config.toml;
    per object and network the first one, in path order, that :func:`runs.adopt_network`
    accepts (equal network hash, all epochs trained). Unreadable donors are skipped.
    """
    from rcvbench import runs
    from rcvbench.models import build_model

    train_dir = store.train_dir(job.group)
    if store.trained_file(job.group).exists():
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
                _note_adopted(train_dir, obj_id, network, src_dir.relative_to(store.runs_root))
                break


def _other_trainings(store: Store, dataset_label: str) -> list[tuple[Path, Config]]:
    """(train dir, config) of the other stores' groups under ``store``'s runs root.

    Only groups trained on ``dataset_label`` (their folder name is their group id; a
    synthetic dataset is named by its id, which the networks' ids include) and only stores
    whose lock is free: a running driver may be between a network's last and best checkpoint.
    """
    from rcvbench.config import load

    out = []
    for other in store.others():
        if other.lock_held():
            continue
        for train_dir in other.train_dirs():
            try:
                cfg = load(train_dir / "config.toml")
            except (ConfigError, OSError, ValueError):
                continue
            if group_id(cfg, dataset_label) != train_dir.name:
                continue  # another dataset, or not a group of an ablation store
            out.append((train_dir, cfg))
    return out


def _note_adopted(train_dir: Path, obj_id: int, network: str, source: str | Path) -> None:
    """Add ``{obj: {network: source}}`` to ``train_dir/adopted.json`` (kept over resumes)."""
    notes = adopted_notes(train_dir)
    notes.setdefault(str(obj_id), {})[network] = str(source)
    atomic_write_text(train_dir / ADOPTED, json.dumps(notes, indent=1))


def adopted_notes(train_dir: Path) -> dict[str, dict[str, str]]:
    """``train_dir/adopted.json``: {obj: {network: source}}, empty when nothing was adopted."""
    path = train_dir / ADOPTED
    return json.loads(path.read_text()) if path.exists() else {}


def donor_memory(runs: Path, donors: set[str]) -> tuple[float, str] | None:
    """The largest training memory of ``donors`` (train dirs relative to ``runs``), or None
    when one has no readable trained.json or they measured different kinds of memory."""
    facts = []
    for donor in donors:
        try:
            facts.append(json.loads((runs / donor / TRAINED).read_text()))
        except (OSError, ValueError):
            return None
    kinds = {f.get("memory_kind") for f in facts}
    if len(kinds) != 1 or any(not isinstance(f.get("memory_mb"), int | float) for f in facts):
        return None
    return max(f["memory_mb"] for f in facts), kinds.pop()


def all_adopted(store: Store, job: Job) -> bool:
    """Whether the job trained nothing: every network of every object was adopted."""
    try:
        facts = json.loads(store.trained_file(job.group).read_text())
        notes, objects = facts["adopted"], job.cells[0][2]["data"]["objects"]
    except (OSError, ValueError, KeyError):
        return False
    networks = [k.removeprefix("params_") for k in facts if k.startswith("params_")]
    return covers(notes, objects, networks)


def covers(notes: dict[str, dict[str, str]], objects: Any, networks: Any) -> bool:
    """Whether the adoption notes name every network of every object (nothing trained)."""
    return all(n in notes.get(str(o), {}) for o in objects for n in networks)


def adoption_line(store: Store, group: str) -> str:
    """One line naming the networks a group adopted and their donors ("" if none)."""
    try:
        notes = json.loads(store.trained_file(group).read_text())["adopted"]
    except (OSError, ValueError, KeyError):
        return ""
    if not notes:
        return ""
    nets = ", ".join(f"obj {o} {'+'.join(ns)}" for o, ns in notes.items())
    donors = ", ".join(sorted({d for ns in notes.values() for d in ns.values()}))
    return f"{store.root.name}: training {group} adopted {nets} from {donors} (not retrained)"
