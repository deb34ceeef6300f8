"""Phase 5, the paper preset's training time on this GPU, from the training loop's step
times and each backend's benchmarked step, under a stated training-set size."""

from __future__ import annotations

import math
from typing import Any

from rcvbench.config import Config, preset
from rcvbench.devicecheck.settings import (
    PAPER_HOURS,
    PAPER_TRAIN_SAMPLES,
    PAPER_TRAIN_SAMPLES_SMALL,
)


def paper_hours(
    step_s: dict[str, float],
    n_train: int,
    cfg: Config | None = None,
    val_s_per_sample: dict[str, float] | None = None,
) -> dict[str, float]:
    """Hours to train ED_S and ED_M with the paper preset on ``n_train`` samples per object.

    step_s: seconds per optimiser step of ``ed_s`` (batch train.batch_seg) and ``ed_m``
    (batch train.batch_reg). Each of train.epochs epochs takes ceil(n_train / batch) steps
    plus, if ``val_s_per_sample`` is given, validation of train.val_fraction * n_train
    samples (and the checkpoints, which that per-sample time also carries).
    """
    cfg = cfg or preset("paper")
    t = cfg.train
    n_val = max(1, round(t.val_fraction * n_train))
    out = {}
    for network, batch in (("ed_s", t.batch_seg), ("ed_m", t.batch_reg)):
        per_epoch = math.ceil((n_train - n_val) / batch) * step_s[network]
        if val_s_per_sample:
            per_epoch += n_val * val_s_per_sample[network]
        out[network] = t.epochs * per_epoch / 3600
    out["total"] = out["ed_s"] + out["ed_m"]
    return out


def extrapolate(train_result: dict[str, Any], bench_rows: list[dict]) -> dict[str, Any]:
    """The paper preset (250 epochs, batch 8 / 32) on this GPU, from the training loop's
    measured step times (data loading and validation included) and, per backend, from the
    benchmark's training steps (GPU work only), for :data:`PAPER_TRAIN_SAMPLES` samples."""
    cfg = preset("paper")
    out: dict[str, Any] = {
        "epochs": cfg.train.epochs,
        "batch_seg": cfg.train.batch_seg,
        "batch_reg": cfg.train.batch_reg,
        "train_samples": PAPER_TRAIN_SAMPLES,
        "train_samples_small": PAPER_TRAIN_SAMPLES_SMALL,
        "paper_hours": PAPER_HOURS,
        "assumption": (
            f"{PAPER_TRAIN_SAMPLES} training samples per object (about a LINEMOD object "
            f"sequence; {PAPER_TRAIN_SAMPLES_SMALL} for the usual ~15 % split), "
            f"{cfg.train.val_fraction:.0%} of them held out for validation every epoch, "
            "one object; the paper (three RTX6000 GPUs) does not say its training-set size"
        ),
    }
    nets = (train_result or {}).get("networks", {})
    if all(n in nets and math.isfinite(nets[n]["step_s"]) for n in ("ed_s", "ed_m")):
        step_s = {n: nets[n]["step_s"] for n in ("ed_s", "ed_m")}
        val = {n: nets[n]["val_s_per_sample"] for n in ("ed_s", "ed_m")}
        out["training_loop"] = {
            "backend": train_result.get("backend"),
            "hours": paper_hours(step_s, PAPER_TRAIN_SAMPLES, cfg, val),
            "hours_small": paper_hours(step_s, PAPER_TRAIN_SAMPLES_SMALL, cfg, val),
            "hours_per_1000": paper_hours(step_s, 1000, cfg, val)["total"],
        }
    per_backend = {}
    for row in bench_rows or []:
        items = [row.get("ed_s_train", {}), row.get("ed_m_train", {})]
        if all("ms" in it for it in items):
            step_s = {"ed_s": items[0]["ms"] / 1000, "ed_m": items[1]["ms"] / 1000}
            per_backend[row["backend"]] = paper_hours(step_s, PAPER_TRAIN_SAMPLES, cfg)["total"]
        else:
            per_backend[row["backend"]] = None
    out["bench_hours"] = per_backend
    return out
