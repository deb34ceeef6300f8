"""Recording overhead: the same evaluation with recording on and off.

A small run is trained once (ci networks, seconds) and its test split evaluated at the
smoke preset's point and voter counts, so the per-frame work is the smoke evaluation's.
Compare the two benchmarks' means: recording on / off - 1 is the overhead (the issue's
target is <= 10 %; measured +6 %, 5.67 s off vs 6.01 s on, 12 frames, 2 cores).
"""

from __future__ import annotations

from dataclasses import replace

import pandas as pd
import pytest

from rcvbench import config, evaluate, pipeline, train
from rcvbench.data import synth
from rcvbench.data.bop import BopDataset
from rcvbench.recording import open_recorder


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    smoke = config.preset("medium")
    cfg = config.preset("ci")
    cfg = replace(
        cfg,
        data=replace(cfg.data, n_points=smoke.data.n_points, n_foreground=smoke.data.n_foreground),
        eval=replace(cfg.eval, seg_threshold=0.0),
    )  # every frame votes
    base = tmp_path_factory.mktemp("overhead")
    synth_cfg = replace(cfg.synth, test_frames_per_scene=12)
    synth.generate(base / "dataset", synth_cfg, seed=0, progress=False)
    cfg = replace(cfg, synth=synth_cfg)
    dataset = BopDataset(base / "dataset")
    train.train(cfg, base / "run", dataset=dataset, progress=False)
    return cfg, base / "run", dataset


def _evaluate(cfg, run_dir, dataset, record: bool, tmp_path):
    rec = open_recorder(tmp_path / "r.rrd", pipeline.run_id(cfg), enabled=record, config=cfg.record)
    with rec:
        evaluate.evaluate(
            run_dir, cfg, dataset=dataset, recorder=rec, progress=False, out_dir=tmp_path
        )


@pytest.mark.parametrize("record", [False, True], ids=["off", "on"])
def test_bench_evaluation_with_recording(benchmark, trained, tmp_path, record):
    cfg, run_dir, dataset = trained
    import rerun  # noqa: F401  imported once up front: the import is not per evaluation

    benchmark.pedantic(_evaluate, args=(cfg, run_dir, dataset, record, tmp_path), rounds=3)
    benchmark.extra_info["frames"] = len(pd.read_parquet(tmp_path / "results.parquet"))
