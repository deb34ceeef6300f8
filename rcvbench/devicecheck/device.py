"""Devices, timing and memory: waiting for the GPU, peak memory, giving memory back after
an out-of-memory error, TF32 off while comparing, and :func:`timed_runs`."""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def reset_peak(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)


def peak_gib(device: torch.device) -> dict[str, float | None]:
    """Peak allocated and reserved GPU memory since the last reset (None on the CPU)."""
    if device.type != "cuda":
        return {"peak_gib": None, "peak_reserved_gib": None}
    return {
        "peak_gib": torch.cuda.max_memory_allocated(device) / 2**30,
        "peak_reserved_gib": torch.cuda.max_memory_reserved(device) / 2**30,
    }


def free_memory(device: torch.device) -> None:
    """Give cached GPU memory back (after an OOM above all); nothing to do on the CPU."""
    if device.type == "cuda":
        gc.collect()
        torch.cuda.empty_cache()


def is_oom(e: BaseException) -> bool:
    return isinstance(e, torch.cuda.OutOfMemoryError) or "out of memory" in str(e).lower()


class NoTF32:
    """TF32 off (matmul and cuDNN) inside the block: comparisons against float32 CPU."""

    def __enter__(self):
        self.saved = (torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32)
        torch.backends.cuda.matmul.allow_tf32 = False
        torch.backends.cudnn.allow_tf32 = False

    def __exit__(self, *exc):
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = self.saved


def timed_runs(fn: Callable[[], Any], device: torch.device, budget_s: float, max_reps: int):
    """Time ``fn``: one warm-up call, then as many timed calls as fit ``budget_s`` (at most
    ``max_reps``), each waited for on the GPU. Peak memory covers all calls. A warm-up that
    alone took more than ``budget_s`` is the only call (``reps`` 0: ``ms`` is the warm-up's,
    one-time start-up costs included).

    Returns {ms (median), min_ms, reps, warmup_ms, peak_gib, peak_reserved_gib}.
    """
    reset_peak(device)
    t0 = time.perf_counter()
    fn()
    sync(device)
    warm = time.perf_counter() - t0
    reps = 0 if warm > budget_s else int(min(max_reps, max(1, (budget_s - warm) // warm)))
    times = [warm] if reps == 0 else []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - t0)
    return {
        "ms": 1000 * float(np.median(times)),
        "min_ms": 1000 * float(np.min(times)),
        "reps": reps,
        "warmup_ms": 1000 * warm,
        **peak_gib(device),
    }
