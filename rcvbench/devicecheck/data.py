"""The check's dataset: generated beforehand where open3d is (``--prepare-data``), opened on
the GPU machine with the BOP reader alone."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from rcvbench.config import preset
from rcvbench.devicecheck.settings import Mode
from rcvbench.errors import DatasetError


def synth_config(mode: Mode):
    """What ``--prepare-data`` generates: the paper preset's synth settings cut to 140
    training and 16 test frames (37.5 MiB measured, so the working tree that travels stays
    well under 64 MiB); the dry run takes the ci preset's handful of frames."""
    if mode.dry:
        return preset("ci").synth
    return replace(
        preset("paper").synth,
        train_scenes=28,
        train_frames_per_scene=5,
        test_scenes=2,
        test_frames_per_scene=8,
    )


def prepare_data(root: Path, mode: Mode, seed: int = 0, progress: bool = True) -> dict[str, Any]:
    """Generate the dataset this check trains and evaluates on (needs open3d: CPU side)."""
    from rcvbench.data import synth  # the only open3d user here, never on the GPU path

    report = synth.generate(root, synth_config(mode), seed=seed, progress=progress)
    return {
        "root": str(root),
        "frames": report.frames,
        "seconds": report.seconds,
        "mb": folder_mb(root),
    }


def open_data(root: Path):
    """The prepared dataset, or DatasetError saying how to make it."""
    from rcvbench.data.bop import BopDataset

    if not (Path(root) / "synth_info.json").exists() and not (Path(root) / "models").is_dir():
        raise DatasetError(
            f"{root}: no dataset (expected the folder written by "
            f"'python -m rcvbench.devicecheck --prepare-data --data {root}')"
        )
    return BopDataset(root)


def folder_mb(root: Path) -> float:
    return sum(f.stat().st_size for f in Path(root).rglob("*") if f.is_file()) / 2**20
