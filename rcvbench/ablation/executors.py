"""Executors: where the jobs run. ``local``, a process pool of ``workers`` processes (one
job each; ``workers = 0`` runs them in this process, in order), and ``ray``, one Ray task
per job with the matrix's ``num_cpus``/``num_gpus``. Each runs
:func:`rcvbench.ablation.jobs.run_job` (looked up there at call time), starts a job once
the jobs it waits for (``Job.after``) have ended, and reports every job's outcome to
``on_done``. A failed job does not stop the others: a job whose trainer failed still runs
(and trains its own ED_S)."""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable, Hashable

from rcvbench.ablation import jobs as jobs_mod
from rcvbench.ablation.jobs import Job
from rcvbench.errors import AblationError

EXECUTORS = ("local", "ray")

Errors = list[tuple[Job, Exception]]


def run_local(jobs: list[Job], workers: int, on_done: Callable[[Job, list[str]], None]) -> Errors:
    """Run the jobs; returns the (job, error) of each that failed (the others go on)."""
    if workers <= 0:
        errors = []
        for job in jobs:  # make_jobs' order: every job after those it waits for
            try:
                on_done(job, jobs_mod.run_job(job))
            except Exception as e:
                errors.append((job, e))
        return errors
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    def first_ended(futures):
        fut = next(iter(wait(futures, return_when=FIRST_COMPLETED)[0]))
        return fut, fut.result

    # spawn + one job per process: a fresh torch per job, and peak RSS is that job's own.
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=ctx,
        max_tasks_per_child=1,
        initializer=_exit_with_driver,
        initargs=(os.getpid(),),
    )
    try:
        return run_when_ready(
            jobs, lambda job: pool.submit(jobs_mod.run_job, job), first_ended, on_done
        )
    except BaseException:
        # SIGTERM (cli.Terminated) or Ctrl-C: stop now. The pool's own shutdown waits for
        # the running jobs, i.e. for whole trainings; their checkpoints are atomic, and the
        # next run resumes them.
        pool.shutdown(wait=False, cancel_futures=True)
        for worker in multiprocessing.active_children():
            worker.terminate()
        raise
    finally:
        pool.shutdown(wait=True)


def run_when_ready(
    jobs: list[Job],
    submit: Callable[[Job], Hashable],
    first_ended: Callable[[list[Hashable]], tuple[Hashable, Callable[[], list[str]]]],
    on_done: Callable[[Job, list[str]], None],
) -> Errors:
    """Submit each job as soon as the jobs it waits for have ended (done or failed), in the
    order given; ``submit`` returns a handle, ``first_ended(handles)`` the first handle to
    end and how to get its result (which raises the job's error). Returns the failures.

    A job waits only for its own trainers, so with 2 workers and 3 trainings the third
    runs beside the first trainings' adopters instead of alone.
    """
    groups = {j.group for j in jobs}
    ended: set[str] = set()
    waiting, running, errors = list(jobs), {}, []

    def launch() -> None:
        ready = [j for j in waiting if ended.issuperset(set(j.after) & groups)]
        for job in ready:
            waiting.remove(job)
            running[submit(job)] = job

    launch()
    while running:
        handle, result = first_ended(list(running))
        job = running.pop(handle)
        try:
            on_done(job, result())
        except Exception as e:  # keep the other jobs going; report them all at the end
            errors.append((job, e))
        ended.add(job.group)
        launch()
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

    def first_ended(refs):
        ref = ray.wait(refs, num_returns=1)[0][0]
        return ref, lambda: ray.get(ref)

    return run_when_ready(jobs, remote.remote, first_ended, on_done)


def raise_first(errors: Errors) -> None:
    if not errors:
        return
    for job, e in errors[1:]:
        print(f"ablation: group {job.group} failed too: {e!r}", file=sys.stderr)
    raise errors[0][1]
