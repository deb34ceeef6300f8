"""The driver: :func:`run_matrix` runs every unfinished cell of a matrix (each training
job once the jobs it waits for have ended) under the store's lock, with live progress,
and gathers the results after every job."""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rcvbench.ablation.adoption import adoption_line, all_adopted
from rcvbench.ablation.executors import EXECUTORS, Errors, raise_first, run_local, run_ray
from rcvbench.ablation.gathering import gather
from rcvbench.ablation.jobs import Job, make_jobs
from rcvbench.ablation.prepare import check_objects_present, prepare_store
from rcvbench.ablation.spec import Cell, Matrix, bop_root, expand, select_cells
from rcvbench.errors import AblationError
from rcvbench.store import Store, store_lock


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
    only: dict[str, list] | None = None,
) -> RunReport:
    """Run every unfinished cell of ``m`` and gather ``runs/<matrix>/results.parquet``.

    executor: ``local`` (``workers`` processes; 0 runs in this process) or ``ray``
    (``address`` of a cluster, or None for a local Ray). ``threads``: torch threads per job.
    Finished cells are skipped; interrupted ones resume. Live progress (cells done, ETA) goes
    to stderr unless ``progress`` is False. ``share``: adopt finished networks from the other
    matrices' stores under ``runs`` instead of training them again (module docstring).
    ``only``: {axis: values}, run only the cells holding one of those values of each axis
    (:func:`select_cells`); the store still lists every cell, and results.parquet holds
    every finished one.
    """

    if executor not in EXECUTORS:
        raise AblationError(f"--executor {executor!r} is not one of {', '.join(EXECUTORS)}")
    t0 = time.perf_counter()
    cells = expand(m)
    todo = select_cells(m, cells, only)
    if m.dataset != "synthetic":
        bop_root(m)  # before the store exists: a wrong root leaves nothing behind
    with store_lock(Path(runs) / m.name):
        return _run_locked(
            m, cells, todo, runs, executor, workers, threads, address, progress, share, t0
        )


def _run_locked(
    m, cells, todo, runs, executor, workers, threads, address, progress, share, t0
) -> RunReport:
    from tqdm import tqdm

    store, roots = prepare_store(m, cells, runs, progress, todo)
    check_objects_present(m, todo, roots)
    skipped = sum(store.is_done(c.cell_id) for c in todo)
    jobs = make_jobs(
        store,
        roots,
        todo,
        threads=threads,
        record=m.record,
        progress=progress and executor == "local" and workers == 0,
        share=share,
        dataset_label=m.dataset_label,
    )
    bar = tqdm(
        total=len(todo),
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
    jobs_left = len(jobs)
    trained_jobs, t_jobs = 0, time.perf_counter()
    bar.set_postfix_str(eta_text(0.0, 0, jobs_left))
    finished = 0

    def on_done(job: Job, done: list[str]) -> None:
        nonlocal finished, jobs_left, trained_jobs
        finished += len(done)
        jobs_left -= 1
        adoption = adoption_line(store, job.group)
        trained_jobs += not all_adopted(store, job)
        bar.set_postfix_str(
            eta_text(time.perf_counter() - t_jobs, trained_jobs, jobs_left), refresh=False
        )
        bar.update(len(done))
        if progress and adoption:
            bar.write(adoption, file=sys.stderr)
        gather(store, cells)  # results.parquet is current after every job

    try:
        # a job that adopts an ED_S starts when the job training it ends; a failed job does
        # not stop the rest (an adopting job whose donor failed trains its own ED_S)
        if executor == "local":
            errors: Errors = run_local(jobs, workers, on_done)
        else:
            errors = run_ray(jobs, address, m.num_cpus, m.num_gpus, on_done)
        raise_first(errors)
    except Exception:
        gather(store, cells)
        bar.close()
        raise
    bar.close()
    results = gather(store, cells)
    return RunReport(store, results, todo, skipped, finished, time.perf_counter() - t0)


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


def format_run(report: RunReport) -> str:
    n = len(report.cells)
    groups = len({c.group for c in report.cells})
    return (
        f"{report.store.root}: {n} cells ({groups} trainings), {report.skipped} already "
        f"done, {report.finished} run now, {len(report.results)} result rows, "
        f"{report.seconds:.1f} s -> {report.store.results}"
    )
