"""A whole run: train, then evaluate, into one run directory and one recording.

This is what ``rcvbench demo`` and an ablation cell do. The run directory ends up with
``config.toml``, ``checkpoints/``, ``history.json``, ``results.parquet``, ``summary.json``,
``bop_results.csv`` and (recording on) ``recording.rrd`` holding the training curves and
the evaluated frames together.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rcvbench.config import Config


def run_id(cfg: Config) -> str:
    """The recording id of a run: its name and the id of what shaped its weights, so a
    re-evaluation with other settings (ICP, threshold) appends to the same recording."""
    from rcvbench.train import training_id

    return f"{cfg.name}-{training_id(cfg)}"


def run(
    cfg: Config,
    run_dir: str | Path,
    dataset: Any = None,
    record: bool = True,
    progress: bool = True,
    resume: bool = True,
) -> dict[str, Any]:
    """Train every network of ``cfg`` and evaluate them on the test split; the summary."""
    from rcvbench import evaluate, train
    from rcvbench.recording import open_recorder  # rerun itself loads only if recording

    run_dir = Path(run_dir)
    rec = open_recorder(
        run_dir / "recording.rrd",
        run_id(cfg),
        enabled=record and cfg.record.enabled,
        config=cfg.record,
    )
    with rec:
        train.train(cfg, run_dir, dataset=dataset, resume=resume, progress=progress, recorder=rec)
        return evaluate.evaluate(run_dir, cfg, dataset=dataset, recorder=rec, progress=progress)
