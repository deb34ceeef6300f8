"""Evaluate an ablation store's trained networks on a wider test split (an experiment).

A CPU preset's test split is 80 frames of 4 scenes: frames of one scene share its layout,
so the split measures 4 layouts, and one cell's ADD(S) moves by ~7 points between two
trainings whose floats differ (reports/easy_steps.md). This script generates a test-only
dataset of the matrix's level with more scenes and fewer frames each (seeded apart from the
training scenes), evaluates every cell's networks on it at the cell's own evaluation
settings, and writes one row per (cell, split) with the ADD(S) and its standard error over
scenes (frames of a scene are not independent). Example::

    python scripts/eval_wide_split.py runs/easy_steps --test-scenes 40 --test-frames 4 \\
        --out runs/wide/easy_steps --csv reports/easy_steps_wide_split.csv

The dataset goes to ``<out>/dataset`` (generated once), each evaluation to
``<out>/<cell id>/``; a cell already evaluated there is read back, not run again.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import pandas as pd

from rcvbench import columns as C
from rcvbench import config, evaluate
from rcvbench.data import synth
from rcvbench.data.bop import BopDataset


def scene_stats(frames: pd.DataFrame, column: str) -> tuple[float, float, int]:
    """Mean of a per-frame 0/1 column in %, its standard error over scenes (the scene means'
    spread / sqrt(scenes), frames weighted by scene), and the number of scenes."""
    per_scene = frames.groupby(C.SCENE_ID)[column].mean() * 100
    n = len(per_scene)
    se = float(per_scene.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    return float(frames[column].mean() * 100), se, n


def row_of(frames: pd.DataFrame, split: str, cell: dict) -> dict:
    acc, se, n_scenes = scene_stats(frames, C.CORRECT)
    acc_icp, se_icp, _ = scene_stats(frames, C.CORRECT + C.ICP)
    return {
        "cell_id": cell["cell_id"],
        **cell["values"],
        "split": split,
        "frames": len(frames),
        "scenes": n_scenes,
        "add_s": acc,
        "add_s_se": se,
        "add_s_icp": acc_icp,
        "add_s_icp_se": se_icp,
        "miou": float(frames[C.MIOU].mean() * 100),
        "vcs": float(frames[C.VCS].mean() * 100),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("store", type=Path, help="an ablation run store, e.g. runs/easy_steps")
    p.add_argument("--test-scenes", type=int, default=40)
    p.add_argument("--test-frames", type=int, default=4, help="frames per test scene")
    p.add_argument("--seed", type=int, default=1, help="dataset seed (not the training one)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--csv", type=Path, required=True, help="the table to write")
    args = p.parse_args()

    cells = json.loads((args.store / "cells.json").read_text())
    base = config.validate(config.from_dict(cells[0]["config"], "cells.json"))
    wide = replace(
        base.synth,
        train_scenes=0,
        test_scenes=args.test_scenes,
        test_frames_per_scene=args.test_frames,
    )
    root = args.out / "dataset"
    synth.ensure(root, wide, seed=args.seed, progress=False)
    dataset = BopDataset(root)
    rows = []
    for cell in cells:
        own = pd.read_parquet(args.store / "cells" / cell["cell_id"] / "results.parquet")
        rows.append(row_of(own, "own", cell))
        out = args.out / cell["cell_id"]
        if not (out / "results.parquet").is_file():
            cfg = config.validate(config.from_dict(cell["config"], "cells.json"))
            cfg = replace(cfg, train=replace(cfg.train, threads=args.threads))
            start = time.perf_counter()
            evaluate.evaluate(
                args.store / "train" / cell["group"],
                cfg,
                dataset=dataset,
                progress=False,
                out_dir=out,
                cache_dir=args.out / "cache",
            )
            print(f"{cell['cell_id']} {cell['values']}: {time.perf_counter() - start:.0f} s")
        rows.append(row_of(pd.read_parquet(out / "results.parquet"), "wide", cell))
    table = pd.DataFrame(rows)
    args.csv.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.csv.with_suffix(".tmp")
    table.to_csv(tmp, index=False, float_format="%.2f")
    tmp.replace(args.csv)
    print(table.to_string(index=False, float_format=lambda v: f"{v:.1f}"))


if __name__ == "__main__":
    main()
