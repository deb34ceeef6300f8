"""Shared fixtures: small, deterministic, CPU only."""

from __future__ import annotations

import os

import pytest
import torch

from rcvbench._open3d import preload_libusb

# Some tests import open3d themselves: give it libusb as rcvbench does (libusb-package).
preload_libusb()

# Two cores: keep torch from oversubscribing them with OpenMP threads.
torch.set_num_threads(min(2, os.cpu_count() or 1))


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(0)
