"""Training jobs: one per training group that still has an unfinished cell, each waiting
for the jobs that train the networks it adopts (:func:`make_jobs`), and what a worker does
with one (:func:`run_job`)."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from rcvbench.ablation import adoption
from rcvbench.ablation.spec import Cell
from rcvbench.ablation.training import ensure_trained
from rcvbench.atomic import atomic_write_text
from rcvbench.config import Config, from_dict, to_dict
from rcvbench.store import Store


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
    donors: tuple[tuple[str, dict[str, Any]], ...] = ()  # (group, config): networks to adopt
    share: bool = False  # adopt finished networks from the other stores beside this one
    dataset_label: str = "synthetic"  # Matrix.dataset_label: donors must have trained on it
    after: tuple[str, ...] = ()  # groups of the jobs that train the networks this one adopts


def make_jobs(
    store: Store,
    dataset_roots: dict[str, str],
    cells: list[Cell],
    threads: int = 1,
    record: bool = False,
    progress: bool = False,
    share: bool = False,
    dataset_label: str = "synthetic",
) -> list[Job]:
    """One job per training group that still has an unfinished cell, in the order to start
    them: every job after the jobs it waits for (``Job.after``), those that wait for none
    first.

    Groups with a network in common (the same runs.network_id: a cascade's ED_S under L_eps
    and L_r, its ED_M under two ED_S settings) share it: the first such pending group
    trains it, and the others wait for that job alone (not for every other training) and
    adopt it (every other group with that network is a donor, so a store trained earlier
    also gives). Networks are per object: a group of several objects waits for each
    object's trainers and trains what nobody else does.
    share: each job first adopts what the other matrices' stores (same runs root, trained
    on ``dataset_label``) have finished.
    """
    from rcvbench.config import networks_of
    from rcvbench.runs import network_id

    first: dict[str, Cell] = {}  # group -> its first cell
    for c in cells:
        first.setdefault(c.group, c)
    nets = {  # group -> {(network, its id)}
        g: {(n, network_id(c.config, n)) for n in networks_of(c.config)} for g, c in first.items()
    }
    pending: dict[str, list[Cell]] = {}
    for c in cells:
        if not store.is_done(c.cell_id):
            pending.setdefault(c.group, []).append(c)
    objects = {g: set(c.config.data.objects) for g, c in first.items()}
    # (network, its id, object) -> the group training it
    trainer: dict[tuple[str, str, int], str] = {}
    jobs: list[Job] = []
    for g, cs in pending.items():
        # networks are adopted object by object: only a group with one of our objects gives
        donors = tuple(
            (d, to_dict(first[d].config))
            for d in first
            if d != g and nets[d] & nets[g] and objects[d] & objects[g]
        )
        mine = {(n, key, o) for n, key in nets[g] for o in objects[g]}
        after = tuple(sorted({trainer[k] for k in mine if k in trainer}))
        trainer.update({k: g for k in mine if k not in trainer})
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
            after=after,
        )
        jobs.append(job)
    # the trainings others wait for go first; each job still comes after its own trainers
    return [j for j in jobs if not j.after] + [j for j in jobs if j.after]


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
    adopted = adoption.adopt_within_matrix(store, job, configs[0][2])
    if job.share:
        adoption.adopt_from_other_matrices(store, job, configs[0][2])
    cache = store.samples  # one sample cache for every store and group on the runs root
    trained = ensure_trained(configs[0][2], train_dir, dataset, job.progress, adopted, cache)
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
        atomic_write_text(store.cell_meta(cid), json.dumps(meta, indent=1))
        store.mark_done(cid)  # last: the cell is finished
        finished.append(cid)
    return finished


def _runtime_config(d: dict[str, Any], threads: int) -> Config:
    cfg = from_dict(d, "cells.json")
    return replace(cfg, train=replace(cfg.train, threads=threads))


def _recorder(cfg: Config, cell_dir: Path, cid: str) -> Any:
    from rcvbench import recording

    return recording.open_recorder(cell_dir / "recording.rrd", cid, config=cfg.record)
