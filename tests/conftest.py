"""Shared fixtures and stand-ins: small, deterministic, CPU only.

Test modules import the helpers by name (``from conftest import PointMLP``): pytest puts
this folder on ``sys.path`` for its rootdir conftest.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import functools
import os
import select
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from torch import nn

from rcvbench._open3d import preload_libusb

# Some tests import open3d themselves: give it libusb as rcvbench does (libusb-package).
preload_libusb()

# Two cores: keep torch from oversubscribing them with OpenMP threads.
torch.set_num_threads(min(2, os.cpu_count() or 1))


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(0)


# --- a backend stand-in ------------------------------------------------------------------------


class PointMLP(nn.Module):
    """Test stand-in for a backend: per-point MLP plus a max-pooled global feature.

    xyz (B, N, 3) [+ features (B, N, in_channels)] -> (B, N, out_channels)."""

    def __init__(self, in_channels: int, out_channels: int, width: int = 16):
        super().__init__()
        self.local = nn.Sequential(nn.Linear(3 + in_channels, width), nn.ReLU())
        self.head = nn.Sequential(
            nn.Linear(2 * width, width), nn.ReLU(), nn.Linear(width, out_channels)
        )

    def forward(self, xyz, features=None):
        x = xyz if features is None else torch.cat([xyz, features], -1)
        h = self.local(x)
        g = h.amax(dim=1, keepdim=True).expand_as(h)
        return self.head(torch.cat([h, g], -1))


@pytest.fixture
def mlp_backend(monkeypatch):
    """Every network build_model builds is a :class:`PointMLP` (whatever the backend, size and
    radius scale asked for), so training tests take seconds."""
    from rcvbench import models

    monkeypatch.setattr(
        models, "build_backend", lambda name, cin, cout, *a, **k: PointMLP(cin, cout)
    )


# --- point clouds and threads for backend tests ------------------------------------------------


def random_cloud(
    batch: int, n_points: int, channels: int = 0, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Uniform points in [-1, 1]^3, ``xyz: (B, N, 3)``, and features ``(B, N, C)`` or None."""
    gen = torch.Generator().manual_seed(seed)
    xyz = torch.rand(batch, n_points, 3, generator=gen) * 2 - 1
    features = torch.randn(batch, n_points, channels, generator=gen) if channels else None
    return xyz, features


def one_thread(check):
    """Run ``check`` with ``torch.set_num_threads(1)``, restoring the previous count after: on
    tensors this small intra-op threads buy nothing, and on a shared, loaded 2-core machine
    two OpenMP threads made a train step 10-25x slower."""

    @functools.wraps(check)
    def wrapper(*args, **kwargs):
        previous = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            return check(*args, **kwargs)
        finally:
            torch.set_num_threads(previous)

    return wrapper


def assert_same_training_step(
    fast: nn.Module, written: nn.Module, n_points: int, in_channels: int, scale: float = 1.0
):
    """One float64 forward and backward of two copies of a backend (3 outputs), on the same
    cloud of ``scale`` x [-1, 1]^3: their outputs, parameter gradients and buffers
    (BatchNorm statistics) agree to round-off. Both in train mode, so BatchNorm uses batch
    statistics; ``written`` runs the layers as their paper writes them, ``fast`` as
    restructured."""
    xyz, features = random_cloud(2, n_points, in_channels, seed=1)
    xyz, features = xyz.double() * scale, None if features is None else features.double()
    gen = torch.Generator().manual_seed(2)
    target = torch.randn(2, n_points, 3, generator=gen, dtype=xyz.dtype)
    outs = []
    for model in (fast, written):
        out = model(xyz, features)
        ((out - target) ** 2).mean().backward()
        outs.append(out)
    torch.testing.assert_close(outs[0], outs[1], rtol=1e-10, atol=1e-10)
    for (name, p), q in zip(fast.named_parameters(), written.parameters()):
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-8, atol=1e-10, msg=name)
    for a, b in zip(fast.buffers(), written.buffers()):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


# --- waiting on another process ----------------------------------------------------------------


def wait_until(
    condition: Callable[[], bool],
    watch: Path,
    timeout: float,
    proc: subprocess.Popen | None = None,
    what: str = "the condition",
) -> None:
    """Return as soon as ``condition()`` holds. It is checked again whenever a file or folder
    is created, written or renamed into place anywhere under ``watch`` (inotify, every folder
    watched as it appears; every 0.1 s where there is no inotify), so the wait ends with the
    event, without a sleep between checks. Fails the test, with ``what`` and the process's
    output, when ``proc`` exits first or ``timeout`` seconds pass."""
    assert Path(watch).is_dir(), f"{watch}: nothing to watch"
    deadline = time.monotonic() + timeout
    with _FileEvents(watch) as events, _Exit(proc) as exited:
        while True:
            events.watch_new_folders()  # before checking: nothing created after is missed
            if condition():
                return
            if proc is not None and proc.poll() is not None:
                out = proc.stdout.read().decode(errors="replace") if proc.stdout else ""
                pytest.fail(f"{what}: the process exited ({proc.returncode}) first\n{out}")
            left = deadline - time.monotonic()
            if left <= 0:
                pytest.fail(f"{what}: not within {timeout:.0f} s")
            select.select([*events.fds, *exited.fds], [], [], left if events.fds else 0.1)
            events.drain()


def wait_for_exit(pids: list[int], timeout: float) -> list[int]:
    """Wait until every process in ``pids`` has exited (not necessarily our children: a
    pidfd of each wakes the wait when it ends) or ``timeout`` seconds pass; the pids still
    running then."""
    deadline = time.monotonic() + timeout
    fds = {}
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            fds[os.pidfd_open(pid)] = pid
    try:
        while fds and (left := deadline - time.monotonic()) > 0:
            ready, _, _ = select.select(list(fds), [], [], left)
            for fd in ready:
                os.close(fd)
                del fds[fd]
        return sorted(fds.values())
    finally:
        for fd in fds:
            os.close(fd)


class _FileEvents:
    """inotify on every folder under a root (Linux); an empty ``fds`` elsewhere."""

    MASK = 0x100 | 0x80 | 0x8  # IN_CREATE | IN_MOVED_TO | IN_CLOSE_WRITE

    def __init__(self, root: Path):
        self.root, self.watched, self.fds = Path(root), set(), []
        try:
            self.libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
            fd = self.libc.inotify_init1(0o4000 | 0o2000000)  # IN_NONBLOCK | IN_CLOEXEC
        except (OSError, AttributeError):
            fd = -1
        self.fds = [fd] if fd >= 0 else []

    def watch_new_folders(self) -> None:
        if not self.fds:
            return
        for folder, _, _ in os.walk(self.root):
            if folder not in self.watched:
                self.libc.inotify_add_watch(self.fds[0], os.fsencode(folder), self.MASK)
                self.watched.add(folder)

    def drain(self) -> None:
        with contextlib.suppress(BlockingIOError):
            while self.fds and os.read(self.fds[0], 1 << 16):
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        for fd in self.fds:
            os.close(fd)


class _Exit:
    """A pidfd of ``proc`` (readable once it exits), so a wait also ends when it dies."""

    def __init__(self, proc: subprocess.Popen | None):
        self.fds = []
        if proc is not None:
            with contextlib.suppress(ProcessLookupError, OSError, AttributeError):
                self.fds = [os.pidfd_open(proc.pid)]

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        for fd in self.fds:
            os.close(fd)


@pytest.fixture(params=[1, 2], ids=["1thread", "2threads"])
def threads(request):
    """Torch intra-op threads of the caller (restored afterwards): the benchmarks' axis."""
    before = torch.get_num_threads()
    torch.set_num_threads(request.param)
    yield request.param
    torch.set_num_threads(before)
