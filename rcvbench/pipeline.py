"""A whole run: train, then evaluate, into one run directory and one recording.

This is what ``rcvbench demo`` and an ablation cell do. The run directory ends up with
``config.toml``, ``checkpoints/``, ``history.json``, ``results.parquet``, ``summary.json``,
``bop_results.csv`` and (recording on) ``recording.rrd`` holding the training curves and
the evaluated frames together. However often it runs (a finished run again, a resumed one,
one killed part way), the recording holds every epoch of the run's training: those of
earlier processes are kept from the previous recording, or else taken from
``history.json`` (:func:`record_history`), and the latest evaluation only.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from rcvbench.config import Config

if TYPE_CHECKING:
    from rcvbench.recording.protocol import RunRecorder


def run_id(cfg: Config) -> str:
    """The recording id of a run: its name and the id of what shaped its weights, so a
    re-evaluation with other settings (ICP, threshold) keeps the recording's training."""
    from rcvbench.runs import training_id

    return f"{cfg.name}-{training_id(cfg)}"


def record_history(
    recorder: RunRecorder, history: dict[Any, dict[str, list[dict[str, Any]]]]
) -> int:
    """Give ``recorder`` every epoch of ``history`` it lacks (:meth:`Recorder.log_history`),
    under the names training logs them (``obj_<id:06d>/<network>``); how many it added.

    history: :attr:`rcvbench.train.TrainResult.history` (int obj ids) or history.json's
    (``"obj_000001"`` keys: :func:`rcvbench.runs.load_history`)."""
    added = 0
    for obj, nets in history.items():
        obj_id = int(str(obj).rsplit("_", 1)[-1])
        for network, rows in nets.items():
            added += recorder.log_history(f"obj_{obj_id:06d}/{network}", rows)
    return added


def run(
    cfg: Config,
    run_dir: str | Path,
    dataset: Any = None,
    record: bool = True,
    progress: bool = True,
    resume: bool = True,
) -> dict[str, Any]:
    """Train every network of ``cfg`` and evaluate them on the test split; the summary.

    Both run on ``train.threads`` torch threads (:func:`rcvbench.runs.threads_of`), the
    caller's count restored after."""
    from rcvbench import evaluate, runs, train
    from rcvbench.recording import open_recorder  # rerun itself loads only if recording

    run_dir = Path(run_dir)
    rec = open_recorder(
        run_dir / "recording.rrd",
        run_id(cfg),
        enabled=record and cfg.record.enabled,
        config=cfg.record,
        keep_training=resume,  # starting over (resume=False) drops the old curves too
    )
    with rec, runs.torch_threads(runs.threads_of(cfg)):
        result = train.train(
            cfg, run_dir, dataset=dataset, resume=resume, progress=progress, recorder=rec
        )
        record_history(rec, result.history)  # epochs trained before this process
        return evaluate.evaluate(run_dir, cfg, dataset=dataset, recorder=rec, progress=progress)
