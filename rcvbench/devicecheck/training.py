"""Phase 3, training one object's cascade at the paper's sizes through
:func:`rcvbench.train.fit`, a step budget per network, steps/s measured on the loop itself."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rcvbench.config import Config
from rcvbench.devicecheck.device import peak_gib, reset_peak
from rcvbench.devicecheck.settings import budgeted_config


class StepTimer:
    """A ``recorder`` for :func:`rcvbench.train.fit`: stamps each step (after its
    ``loss.item()``, which waits for the GPU) and each epoch's end (after validation and
    checkpoints). ``summary`` splits the time into steps and per-epoch overhead."""

    enabled = False  # not a recording: evaluate() would otherwise ask for frame details

    def __init__(self):
        self.events: list[tuple[float, str]] = [(time.perf_counter(), "start")]

    def log_step(self, step: int, network: str, **scalars: float) -> None:
        self.events.append((time.perf_counter(), "step"))

    def log_epoch(self, epoch: int, network: str, **scalars: float) -> None:
        self.events.append((time.perf_counter(), "epoch"))

    def summary(self, warmup: int = 2) -> dict[str, float]:
        """steps, steps_per_s (the steps after the first ``warmup``, which carry CUDA and
        allocator start-up), step_s, epoch_overhead_s (mean end-of-epoch gap), wall_s."""
        steps, overhead = [], []
        for (t_a, _), (t_b, kind) in zip(self.events, self.events[1:]):
            (steps if kind == "step" else overhead).append(t_b - t_a)
        steady = steps[warmup:] if len(steps) > warmup else steps
        step_s = float(np.mean(steady)) if steady else math.nan
        return {
            "steps": len(steps),
            "steps_per_s": 1.0 / step_s if step_s > 0 else math.nan,
            "step_s": step_s,
            "first_step_s": steps[0] if steps else math.nan,
            "epochs": len(overhead),
            "epoch_overhead_s": float(np.mean(overhead)) if overhead else 0.0,
            "wall_s": self.events[-1][0] - self.events[0][0],
        }


class TimedDataset(torch.utils.data.Dataset):
    """``dataset`` that adds up the seconds spent in ``__getitem__`` (data loading)."""

    def __init__(self, dataset):
        self.dataset, self.seconds = dataset, 0.0

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i):
        t0 = time.perf_counter()
        try:
            return self.dataset[i]
        finally:
            self.seconds += time.perf_counter() - t0


def warm_cache(samples, log=print) -> dict[str, float]:
    """Build every sample once (into the cache), then time reading a few back."""
    t0 = time.perf_counter()
    for i in range(len(samples)):
        samples.sample(i)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    k = min(8, len(samples))
    for i in range(k):
        samples[i]
    read = (time.perf_counter() - t0) / max(k, 1)
    log(f"  {len(samples)} {samples.split} samples: built {build:.1f} s, read {read * 1e3:.1f} ms")
    return {"samples": len(samples), "build_s": build, "read_s": read}


def train_object(
    cfg: Config,
    samples,
    work: Path,
    device: torch.device,
    steps: dict[str, int],
    log=print,
) -> dict[str, Any]:
    """Train ED_S then ED_M of ``samples``' object with :func:`rcvbench.train.fit`, each
    for its step budget (:func:`budgeted_config`). Returns per network: the budget, the
    StepTimer summary, data-loading seconds, peak memory and the validation scores."""
    from rcvbench import runs, train, validation
    from rcvbench.models import build_model

    obj_id = cfg.data.objects[0]
    train_set, val_set = train.split_train_val(samples, cfg, obj_id)
    runs.seed_everything(runs.derive_seed(cfg.seed, obj_id, "init"))
    model = build_model(cfg, object_diameter=float(samples.model.diameter)).to(device)
    out: dict[str, Any] = {
        "obj_id": obj_id,
        "train_samples": len(train_set),
        "val_samples": len(val_set),
        "networks": {},
    }
    for network in model.networks():
        ncfg = budgeted_config(cfg, network, steps[network])
        timer, timed = StepTimer(), TimedDataset(train_set)
        reset_peak(device)
        rows = train.fit(
            model,
            network,
            obj_id,
            timed,
            val_set,
            ncfg,
            work,
            device,
            resume=False,
            progress=False,
            recorder=timer,
        )
        s = timer.summary()
        best = validation.best_row(rows) or {}
        last = rows[-1] if rows else {}
        out["networks"][network] = {
            "budget_steps": steps[network],
            "epochs": ncfg.train.epochs,
            "batch": ncfg.train.batch_reg if network == "ed_m" else ncfg.train.batch_seg,
            **s,
            "data_s": timed.seconds,
            "data_share": timed.seconds / max(s["steps"] * s["step_s"], 1e-9),
            "val_s_per_sample": s["epoch_overhead_s"] / max(len(val_set), 1),
            **peak_gib(device),
            "best": {k: best.get(k) for k in ("epoch", "val_loss", "val_miou", "val_vcs")},
            "last": {
                k: last.get(k) for k in ("epoch", "train_loss", "val_loss", "val_miou", "val_vcs")
            },
            "config_budget": {
                "epochs": ncfg.train.epochs,
                "seg_steps": ncfg.train.seg_steps,
                "reg_steps": ncfg.train.reg_steps,
                "lr": ncfg.train.lr,
                "lr_step_epochs": ncfg.train.lr_step_epochs,
                "alpha_beta_switch_epoch": ncfg.loss.alpha_beta_switch_epoch,
            },
        }
        log(
            f"  train {network}: {s['steps']} steps, {s['steps_per_s']:.2f} steps/s, "
            f"wall {s['wall_s']:.1f} s, data {timed.seconds:.1f} s"
        )
    return out
