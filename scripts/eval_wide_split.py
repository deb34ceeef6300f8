"""Evaluate an ablation store's trained networks on a wider test split (an experiment).

A CPU preset's test split is 80 frames of 20 scenes (the older matrices pin 4 scenes of 20
frames): frames of one scene share its layout, so such a split measures few layouts, and on
4 scenes one cell's ADD(S) moved by ~7 points between two trainings whose floats differ
(reports/easy_steps.md). This script generates a test-only
dataset of the matrix's level with more scenes and fewer frames each (seeded apart from the
training scenes), evaluates every cell's networks on it at the cell's own evaluation
settings, and writes one row per (cell, split) with the ADD(S) and its standard error over
scenes (frames of a scene are not independent), the share of frames within 0.02 diameters
after ICP and the ADD(S) AUC after ICP, and beside it (``*_by_miou.csv``) each
cell's ADD(S) on the wide split by the frames' test mIoU, and (``*_paired.csv``) the paired
difference of every two cells that differ in one axis. Example::

    python scripts/eval_wide_split.py runs/easy_steps --test-scenes 40 --test-frames 4 \\
        --out runs/wide/easy_steps --csv reports/easy_steps_wide_split.csv

``--cells ID ...`` evaluates only those cells (e.g. one level of a learning-curve store:
the wide split is generated at the first chosen cell's level). ``--vary KEY=V1,V2,...``
evaluates each cell at every value of one evaluation setting (an ``eval``-scope key, e.g.
``eval.icp_max_corr_rel=0.1,0.2,0.3``: the networks are unchanged), as if it were an axis:
the paired table then compares the values frame by frame. Given again, ``--vary`` makes a
grid of the settings; with one value it sets that setting for every evaluation (e.g.
``--vary eval.fg_gate=0.5 --vary eval.seg_threshold=0.2,0.3``). ``--pair-within seed
eval.icp`` pairs cells that differ in several axes at once (configurations a matrix spells
as a grid with excludes), within each seed and ICP setting.

The dataset goes to ``<out>/dataset`` (generated once), each evaluation to
``<out>/<cell id>/`` (``<cell id>_last/`` with ``--checkpoint last``: every network's last
epoch instead of its best-validated one); a cell already evaluated there is read back.
"""

from __future__ import annotations

import argparse
import json
import math
import time
import tomllib
from dataclasses import replace
from pathlib import Path

import pandas as pd

from rcvbench import atomic, config, evaluate, metrics
from rcvbench import columns as C
from rcvbench.ablation.gathering import axis_columns
from rcvbench.data import synth
from rcvbench.data.bop import BopDataset
from rcvbench.errors import ConfigError

TIGHT = 0.02  # object diameters: the bar of add_s_icp_tight, the precision ICP reaches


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
    error_icp = frames[C.ERR_ADD_OR_ADDS + C.ICP]
    return {
        "cell_id": cell["cell_id"],
        **axis_columns(cell["values"]),
        "split": split,
        "frames": len(frames),
        "scenes": n_scenes,
        "add_s": acc,
        "add_s_se": se,
        "add_s_icp": acc_icp,
        "add_s_icp_se": se_icp,
        "add_s_icp_tight": float((error_icp <= TIGHT * frames[C.DIAMETER]).mean() * 100),
        "auc_add_s_icp": metrics.auc(error_icp.fillna(math.inf).to_numpy()) * 100,
        "miou": float(frames[C.MIOU].mean() * 100),
        "vcs": float(frames[C.VCS].mean() * 100),
        "checkpoint": cell["config"]["eval"].get("checkpoint", "best"),
    }


MIOU_BINS = (0.0, 0.6, 0.7, 0.8, 0.9, 1.0)


def by_miou(frames: pd.DataFrame, cell: dict) -> pd.DataFrame:
    """ADD(S) after ICP, VCS and keypoint error by each frame's test mIoU (where frames are
    lost: segmentation or radii)."""
    bins = pd.cut(frames[C.MIOU], MIOU_BINS, include_lowest=True)
    out = frames.groupby(bins, observed=True).agg(
        frames=(C.CORRECT + C.ICP, "size"),
        add_s_icp=(C.CORRECT + C.ICP, "mean"),
        vcs=(C.VCS, "mean"),
        kp_err_mm_median=(C.KP_ERR_MM, "median"),
    )
    out["add_s_icp"] *= 100
    out["vcs"] *= 100
    out = out.reset_index().rename(columns={C.MIOU: "miou_bin"})
    out["miou_bin"] = out["miou_bin"].astype(str)
    return out.assign(cell_id=cell["cell_id"], **axis_columns(cell["values"]))


def paired(
    frames: dict[str, pd.DataFrame], cells: list[dict], same: list[str] | None = None
) -> pd.DataFrame:
    """ADD(S) after and before ICP of every two cells that differ in one axis (with ``same``:
    every two that agree on those axes, however many others differ; ``axis`` then names the
    differing ones, joined by ``+``), paired frame by frame on the wide split: the mean
    difference (b - a, points) and its standard error over scenes."""
    rows = []
    for i, a in enumerate(cells):
        for b in cells[i + 1 :]:
            changed = [k for k in a["values"] if a["values"][k] != b["values"][k]]
            if same is None and len(changed) != 1:
                continue
            if same is not None and (not changed or set(changed) & set(same)):
                continue
            row = {
                "a": a["cell_id"],
                "b": b["cell_id"],
                **{k: "" if k in changed else v for k, v in a["values"].items()},
                "axis": "+".join(changed),
                "from": "/".join(str(a["values"][k]) for k in changed),
                "to": "/".join(str(b["values"][k]) for k in changed),
            }
            for name, column in (("diff_add_s_icp", C.CORRECT + C.ICP), ("diff_add_s", C.CORRECT)):
                mean, se = _paired_diff(frames[a["cell_id"]], frames[b["cell_id"]], column)
                row[name], row[name.replace("diff", "se")] = mean, se
            rows.append(row)
    return pd.DataFrame(rows)


def parse_vary(text: str, cfg: config.Config) -> tuple[str, list]:
    """``"eval.icp_max_corr_rel=0.1,0.2"`` -> (key, [0.1, 0.2]); the key must be a setting
    that leaves the networks alone (config.EVAL scope), each value valid for it."""
    key, _, values = text.partition("=")
    key = key.strip()
    if config.EVAL not in config.scopes_of(key) or not values:
        raise SystemExit(f"--vary: expected KEY=V1,V2,... with an evaluation setting, got {text!r}")
    out = [_value(v.strip()) for v in values.split(",")]
    for v in out:
        try:
            config.validate(_with(cfg, key, v), f"--vary {key}={v}")
        except ConfigError as e:
            raise SystemExit(str(e)) from None
    return key, out


def _value(text: str):
    """A TOML value (``0.1``, ``true``, ``"best"``), or a bare word as a string (``best``)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _with(cfg: config.Config, key: str, value) -> config.Config:
    return config.from_dict(config.nest({key: value}), "--vary", base=cfg)


def _with_checkpoint(cell: dict, checkpoint: str) -> dict:
    """The cell's config (a dict) evaluating ``checkpoint`` (``--checkpoint``)."""
    cfg = config.from_dict(cell["config"], "cells.json")
    return config.to_dict(_with(cfg, "eval.checkpoint", checkpoint))


def variants(cells: list[dict], vary: tuple[str, list] | None) -> list[dict]:
    """Each cell at each value of the varied setting (its id suffixed ``@key=value``)."""
    if vary is None:
        return cells
    key, values = vary
    out = []
    for cell in cells:
        for v in values:
            cfg = config.validate(config.from_dict(cell["config"], "cells.json"))
            out.append(
                {
                    **cell,
                    "cell_id": f"{cell['cell_id']}@{key}={v}",
                    "values": {**cell["values"], key: v},
                    "config": config.to_dict(_with(cfg, key, v)),
                }
            )
    return out


def grid(cells: list[dict], varies: list[tuple[str, list]]) -> list[dict]:
    """Each cell at every combination of the varied settings (one ``--vary`` each)."""
    for vary in varies:
        cells = variants(cells, vary)
    return cells


def _paired_diff(fa: pd.DataFrame, fb: pd.DataFrame, column: str) -> tuple[float, float]:
    """Mean of b - a of a per-frame 0/1 column over the frames both have (points), and its
    standard error over scenes."""
    key = [C.SCENE_ID, C.IM_ID, C.OBJ_ID]
    a = fa.set_index(key)[column].astype(float)
    b = fb.set_index(key)[column].astype(float)
    d = (b - a.reindex(b.index)) * 100
    per_scene = d.groupby(level=C.SCENE_ID).mean()
    return float(d.mean()), float(per_scene.std(ddof=1) / math.sqrt(len(per_scene)))


def write_csv(table: pd.DataFrame, path: Path) -> None:
    atomic.atomic_write_text(path, table.to_csv(index=False, float_format="%.4g"))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("store", type=Path, help="an ablation run store, e.g. runs/easy_steps")
    p.add_argument("--test-scenes", type=int, default=40)
    p.add_argument("--test-frames", type=int, default=4, help="frames per test scene")
    p.add_argument("--seed", type=int, default=1, help="dataset seed (not the training one)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument(
        "--checkpoint", choices=config.CHECKPOINTS, default="best", help="eval.checkpoint"
    )
    p.add_argument("--cells", nargs="+", help="only these cell ids (default: every cell)")
    p.add_argument(
        "--vary",
        action="append",
        help="KEY=V1,V2,...: evaluate each cell at every value (repeat it for a grid; a single "
        "value sets that setting for every evaluation)",
    )
    p.add_argument(
        "--pair-within",
        nargs="+",
        metavar="AXIS",
        help="pair every two cells that agree on these axes (e.g. seed eval.icp), not only "
        "those that differ in one axis",
    )
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--csv", type=Path, required=True, help="the table to write")
    args = p.parse_args()

    cells = json.loads((args.store / "cells.json").read_text())
    if args.cells:
        unknown = set(args.cells) - {c["cell_id"] for c in cells}
        if unknown:
            raise SystemExit(f"--cells: not cells of {args.store}: {', '.join(sorted(unknown))}")
        cells = [c for c in cells if c["cell_id"] in args.cells]
    if args.checkpoint != "best":  # before the --vary grid, which may vary it again
        cells = [{**c, "config": _with_checkpoint(c, args.checkpoint)} for c in cells]
    base = config.validate(config.from_dict(cells[0]["config"], "cells.json"))
    cells = grid(cells, [parse_vary(text, base) for text in args.vary or []])
    wide = replace(
        base.synth,
        train_scenes=0,
        test_scenes=args.test_scenes,
        test_frames_per_scene=args.test_frames,
    )
    root = args.out / "dataset"
    synth.ensure(root, wide, seed=args.seed, progress=False)
    dataset = BopDataset(root)
    rows, bins, wide_frames = [], [], {}
    for cell in cells:
        if args.checkpoint == "best" and not args.vary:  # what the matrix evaluated
            own = pd.read_parquet(args.store / "cells" / cell["cell_id"] / "results.parquet")
            rows.append(row_of(own, "own", cell))
        suffix = "" if args.checkpoint == "best" else f"_{args.checkpoint}"
        out = args.out / (cell["cell_id"].replace("@", "_").replace("=", "_") + suffix)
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
        frames = pd.read_parquet(out / "results.parquet")
        rows.append(row_of(frames, "wide", cell))
        bins.append(by_miou(frames, cell))
        wide_frames[cell["cell_id"]] = frames
    table = pd.DataFrame(rows)
    write_csv(table, args.csv)
    write_csv(pd.concat(bins), args.csv.with_name(args.csv.stem + "_by_miou.csv"))
    pairs = paired(wide_frames, cells, args.pair_within)
    write_csv(pairs, args.csv.with_name(args.csv.stem + "_paired.csv"))
    print(table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))  # 0.05 stays 0.05


if __name__ == "__main__":
    main()
