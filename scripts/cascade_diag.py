"""Where a trained cascade loses its frames: ED_S's foreground by threshold, and ADD(S) by mIoU.

For one run directory (``rcvbench train`` / ``demo``'s ``run/``, or an ablation cell's
training) and one object, on the first ``--frames`` frames of a split (evenly spaced):

- ED_S alone: mean precision, recall and foreground IoU of ``sigmoid >= t`` for a few
  thresholds t, and the *voter purity* of the cascade's own sampling (the share of the M
  sampled voters that are on the object, per frame);
- with ``results.parquet`` in the run directory (what evaluation wrote): ADD(S) after
  ICP, VCS and the median keypoint error of the frames binned by their test mIoU.

Example (the numbers of reports/README.md, "The easy level")::

    python scripts/cascade_diag.py demo-easy/run --obj 1

after ``nox -s demo -- --preset easy --out demo-easy``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from rcvbench import config, metrics, runs
from rcvbench.data.bop import BopDataset
from rcvbench.data.open import sample_source

THRESHOLDS = (0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 0.9)
MIOU_BINS = [0.0, 0.6, 0.7, 0.8, 0.9, 1.0]


def foreground_by_threshold(
    model, samples, frames: np.ndarray, gate_radius: float = 0.0
) -> tuple[pd.DataFrame, np.ndarray]:
    """Per threshold: mean precision / recall / IoU over ``frames`` (valid points only, as
    evaluation counts them); and each frame's voter purity (voters drawn as evaluation
    draws them: through the foreground gate of ``gate_radius`` metres when it is > 0)."""
    rows, purity = [], []
    for i in frames:
        x = samples[int(i)]
        with torch.no_grad():
            pred = model.predict(x, torch.Generator().manual_seed(0), gate_radius=gate_radius)
        valid = x["point_valid"].numpy()
        p = pred.probs[0].numpy()[valid]
        y = x["labels"].numpy()[valid] > 0.5
        for t in THRESHOLDS:
            hit = p >= t
            tp = np.count_nonzero(hit & y)
            rows.append(
                {
                    "threshold": t,
                    "precision": tp / max(np.count_nonzero(hit), 1),
                    "recall": tp / max(np.count_nonzero(y), 1),
                    "fg_iou": metrics.iou(hit, y),
                    "predicted": int(hit.sum()),
                }
            )
        voters = pred.voter_index[0][pred.voter_valid[0]].numpy()
        purity.append(x["labels"].numpy()[voters].mean() if len(voters) else np.nan)
    table = (
        pd.DataFrame(rows)
        .groupby("threshold")
        .agg(
            precision=("precision", "mean"),
            recall=("recall", "mean"),
            fg_iou=("fg_iou", "mean"),
            predicted_median=("predicted", "median"),
        )
    )
    return table, np.array(purity)


def adds_by_miou(results: pd.DataFrame) -> pd.DataFrame:
    """ADD(S) after ICP, VCS and median keypoint error of the frames, binned by test mIoU."""
    bins = pd.cut(results["miou"], MIOU_BINS, include_lowest=True)
    return results.groupby(bins, observed=True).agg(
        frames=("correct_icp", "size"),
        adds_icp=("correct_icp", "mean"),
        vcs=("vcs", "mean"),
        kp_err_mm=("kp_err_mm", "median"),
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="a run directory with config.toml and checkpoints/")
    p.add_argument("--obj", type=int, default=1)
    p.add_argument("--split", default="test")
    p.add_argument("--frames", type=int, default=80)
    p.add_argument(
        "--data",
        type=Path,
        help="the BOP root (default: the run's data.root; an ablation group's synthetic "
        "dataset is <runs>/datasets/<id>)",
    )
    args = p.parse_args()
    torch.set_num_threads(1)

    cfg = config.load(args.run / "config.toml")
    model = runs.load_trained(cfg, args.run, args.obj, device="cpu")
    root = args.data or Path(cfg.data.root)
    if not str(root) or str(root) == ".":
        p.error(f"{args.run}: its data.root is empty (a synthetic dataset): pass --data ROOT")
    source = sample_source(cfg, args.run, BopDataset(root), progress=False)
    samples = source(args.split, args.obj)
    frames = np.linspace(0, len(samples) - 1, min(len(samples), args.frames)).astype(int)
    gate = cfg.eval.fg_gate * float(samples.model.diameter)
    table, purity = foreground_by_threshold(model, samples, frames, gate)
    print(f"ED_S on {len(frames)} {args.split} frames of obj {args.obj}:")
    print(table.round(3).to_string())
    print(
        f"voter purity: mean {np.nanmean(purity):.3f}, median {np.nanmedian(purity):.3f}; "
        f"frames below 0.9: {(purity < 0.9).sum()}, below 0.7: {(purity < 0.7).sum()}"
    )
    results_path = args.run / "results.parquet"
    if results_path.exists():
        results = pd.read_parquet(results_path)
        results = results[results["obj_id"] == args.obj]
        print("\nframes by test mIoU (results.parquet):")
        print(adds_by_miou(results).round(3).to_string())


if __name__ == "__main__":
    main()
