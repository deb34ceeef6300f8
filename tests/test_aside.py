"""rcvbench.aside: a function in a second Python process, its result or its error back."""

from __future__ import annotations

import math
import os
import time

import pytest

from rcvbench.aside import Aside


def test_the_function_runs_in_another_process_and_its_value_comes_back():
    job = Aside("pid", os.getpid)
    try:
        pid = job.result()
    finally:
        job.close()
    assert isinstance(pid, int) and pid != os.getpid() and pid == job._process.pid


def test_what_the_function_raises_is_raised_by_result():
    job = Aside("sqrt", math.sqrt, -1.0)
    try:
        with pytest.raises(ValueError, match="math domain error"):
            job.result()
    finally:
        job.close()


def test_a_process_that_dies_raises_an_error_naming_the_job():
    job = Aside("obj_000001/ed_m", time.sleep, 60)
    job._process.kill()
    with pytest.raises(RuntimeError, match=r"obj_000001/ed_m: its process ended without a result"):
        job.result()
    job.close()


def test_close_ends_a_running_process_and_removes_its_files():
    job = Aside("sleeper", time.sleep, 60)
    job.close()
    assert job._process.poll() is not None
    assert not job._job.exists()
