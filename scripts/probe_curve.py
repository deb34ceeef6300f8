"""A probe's validation curve as a CSV, with its trend and the steps it says a score needs.

Reads the ``probe.json`` that ``scripts/probe_network.py`` writes (while it runs, its last
checkpoint's history): one row per epoch, with step, validation score and seconds. Writes
the rows as CSV (``--csv``, atomically) and prints the logit-log trend of
``rcvbench.curves`` fitted to the epochs from ``--from-step`` on, with the steps (and, at
the probe's measured rate, the hours) it needs to reach each target. Within one run the
points share a schedule (the learning rate drops at 2/5 and 4/5), so this trend reads the
run's own curve, not end points of separate budgets as the learning-curve matrix does.
Example::

    python scripts/probe_curve.py runs/probes/edm_lmo_8000 --csv reports/lmo_edm_probe.csv

Several run directories give one table with a ``probe`` column (the directory's name).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import tempfile
from pathlib import Path

import torch

from rcvbench import curves
from rcvbench.errors import InputError

COLUMNS = (
    "epoch",
    "step",
    "score",
    "train_loss",
    "val_loss",
    "val_radius_err_mm",
    "val_vcs_frame_mean",
    "lr",
    "seconds",
)


def read_rows(run: Path) -> list[dict]:
    """probe.json's rows, or while the probe still runs, those of its last checkpoint."""
    path = run / "probe.json"
    lasts = sorted((run / "checkpoints").glob("obj_*/*_last.pt"))
    try:
        if path.exists() or not lasts:
            rows = json.loads(path.read_text())["rows"]
        else:
            path = lasts[-1]
            rows = torch.load(path, map_location="cpu", weights_only=True)["history"]
    except (OSError, ValueError, KeyError, RuntimeError) as e:
        raise InputError(
            f"{path}: expected probe_network.py's probe.json or checkpoint ({e})"
        ) from e
    if not rows:
        raise InputError(f"{path}: no epochs recorded yet")
    return rows


def write_csv(curves_of: dict[str, list[dict]], out: Path) -> None:
    """One row per (probe, epoch); the ``probe`` column is the run directory's name."""
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.")
    with os.fdopen(fd, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(("probe", *COLUMNS))
        for name, rows in curves_of.items():
            for r in rows:
                w.writerow([name, *(r.get(c, "") for c in COLUMNS)])
    os.replace(tmp, out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, nargs="+", help="probe run directories (trend: each)")
    p.add_argument("--csv", type=Path, help="every probe's curve in one table")
    p.add_argument("--from-step", type=int, default=0, help="fit the epochs from this step on")
    p.add_argument("--targets", type=float, nargs="+", default=[0.5, 0.9])
    args = p.parse_args()

    curves_of = {run.name: read_rows(run) for run in args.run}
    if args.csv:
        write_csv(curves_of, args.csv)
    for name, rows in curves_of.items():
        print(f"== {name}")
        report(rows, args.from_step, args.targets)


def report(rows: list[dict], from_step: int, targets: list[float]) -> None:
    seconds = sum(r["seconds"] for r in rows)
    rate = rows[-1]["step"] / seconds  # steps per second, validation included
    for r in rows:
        print(
            f"step {r['step']:6d}  score {r['score']:.3f}  lr {r['lr']:.0e}  {r['seconds']:.0f} s"
        )
    print(f"{rows[-1]['step']} steps in {seconds / 60:.1f} min ({rate:.2f} steps/s)")
    fit = [r for r in rows if r["step"] >= from_step]
    trend = curves.fit_trend([r["step"] for r in fit], [r["score"] for r in fit])
    print(f"trend over {trend.n} epochs: logit(score) = {trend.a:.3f} + {trend.b:.3f} log(steps)")
    for target in targets:
        reach = curves.steps_to_reach(trend, target)
        hours = reach.steps / rate / 3600
        print(
            f"score {target}: {reach.steps:.3g} steps (95 % {reach.low:.3g}-{reach.high:.3g})"
            f", ~{hours:.3g} h at this rate"
        )


if __name__ == "__main__":
    main()
