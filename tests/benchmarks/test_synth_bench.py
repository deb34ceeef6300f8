"""Synthetic BOP generation speed at the LINEMOD resolution (640x480), frames per second.

One scene of 10 frames per split at the smoke preset's scene contents (5 objects, 4
distractors, sensor noise on), written to a fresh folder each round. The figure is in
``extra_info["frames_per_s"]`` (target: >= 20 frames/s on 2 free cores).
"""

from __future__ import annotations

import shutil
from dataclasses import replace

import pytest

from rcvbench.config import preset
from rcvbench.data import synth


@pytest.mark.parametrize("split", ["train", "test"])
def test_synth_frames_per_second(benchmark, tmp_path, split):
    base = preset("lmo").synth
    frames = 10
    cfg = replace(
        base,
        train_scenes=1 if split == "train" else 0,
        train_frames_per_scene=frames,
        test_scenes=1 if split == "test" else 0,
        test_frames_per_scene=frames,
    )
    out = tmp_path / "ds"
    synth.make_object(1)  # warm imports and open3d before timing

    def run():
        shutil.rmtree(out, ignore_errors=True)
        return synth.generate(out, cfg, seed=0, progress=False)

    report = benchmark.pedantic(run, rounds=3, iterations=1)
    assert report.frames == frames
    benchmark.extra_info["frames_per_s"] = frames / benchmark.stats.stats.median
    benchmark.extra_info["resolution"] = f"{synth.WIDTH}x{synth.HEIGHT}"
