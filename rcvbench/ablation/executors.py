"""Executors: where the jobs of a phase run. ``local``, a process pool of ``workers``
processes (one job each; ``workers = 0`` runs them in this process), and ``ray``, one Ray
task per job with the matrix's ``num_cpus``/``num_gpus``. Each runs
:func:`rcvbench.ablation.jobs.run_job` (looked up there at call time) and reports every
job's outcome to ``on_done``; a failed job does not stop the others."""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable

from rcvbench.ablation import jobs as jobs_mod
from rcvbench.ablation.jobs import Job
from rcvbench.errors import AblationError

EXECUTORS = ("local", "ray")

Errors = list[tuple[Job, Exception]]


def run_local(jobs: list[Job], workers: int, on_done: Callable[[Job, list[str]], None]) -> Errors:
    """Run the jobs; returns the (job, error) of each that failed (the others go on)."""
    if workers <= 0:
        errors = []
        for job in jobs:
            try:
                on_done(job, jobs_mod.run_job(job))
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
        futures = {pool.submit(jobs_mod.run_job, job): job for job in jobs}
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


def run_ray(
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
    remote = ray.remote(num_cpus=num_cpus, num_gpus=num_gpus, max_retries=1)(jobs_mod.run_job)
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


def raise_first(errors: Errors) -> None:
    if not errors:
        return
    for job, e in errors[1:]:
        print(f"ablation: group {job.group} failed too: {e!r}", file=sys.stderr)
    raise errors[0][1]
