"""Phase 4, the test split through :func:`rcvbench.evaluate.evaluate_sample` with ICP off:
per-stage ms, fps beside the paper's 15, mIoU, VCS, ADD(S)."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rcvbench import columns as C
from rcvbench.config import Config, validate
from rcvbench.devicecheck.settings import EVAL_GRID_DIAMETERS, PAPER_FPS, budgeted_config


def eval_config(cfg: Config, diameter: float) -> Config:
    """``cfg`` with voting.voxel_budget capped at a cube of :data:`EVAL_GRID_DIAMETERS`
    object diameters. A prediction that could be right never needs more (voters span one
    diameter, radii reach keypoints at most ~1.5 diameters away), while an undertrained
    network's scene-wide voters ask for up to the preset's 64 M voxels, which took 2-200 s
    a frame on the CPU where evaluate votes (measured here, 2 busy cores): the frame then
    fails at once instead of eating the device's minutes."""
    cap = math.ceil(EVAL_GRID_DIAMETERS * diameter / cfg.voting.rho) ** 3
    voting = replace(cfg.voting, voxel_budget=min(cfg.voting.voxel_budget, cap))
    return validate(replace(cfg, voting=voting), "devicecheck evaluation")


def evaluate_object(
    cfg: Config,
    samples,
    work: Path,
    device: torch.device,
    steps: dict[str, int],
    seconds: float,
    min_frames: int = 3,
) -> dict[str, Any]:
    """The trained cascade (each network's ``_best.pt``) over ``samples`` (the test split)
    with :func:`rcvbench.evaluate.evaluate_sample`, ICP off, voxels capped (:func:`eval_config`).

    One frame is run first and dropped (CUDA warm-up); then frames in order until
    ``seconds`` are spent (at least ``min_frames``). Returns the summary of those rows,
    stage timings over all of them and over the frames that gave a pose (``*_posed``).
    """
    from collections import Counter

    from rcvbench import evaluate, runs
    from rcvbench.models import build_model

    obj_id, obj = cfg.data.objects[0], samples.model
    cfg = eval_config(cfg, float(obj.diameter))
    model = build_model(cfg, object_diameter=float(obj.diameter))
    for network in model.networks():
        ncfg = budgeted_config(cfg, network, steps[network])
        path = runs.checkpoint_path(work, obj_id, network, "best")
        runs.load_network(model, network, runs.load_checkpoint(path, ncfg, network, device))
    model = model.to(device).eval()
    gen = torch.Generator(device=device).manual_seed(
        runs.derive_seed(cfg.seed, obj_id, "eval") % 2**63
    )
    t0 = time.perf_counter()
    warm = evaluate.evaluate_sample(samples[0], model, obj, cfg, gen).row
    warm_s = time.perf_counter() - t0
    rows, t0 = [], time.perf_counter()
    for i in range(len(samples)):
        if len(rows) >= min_frames and time.perf_counter() - t0 > seconds:
            break
        rows.append(evaluate.evaluate_sample(samples[i], model, obj, cfg, gen).row)
    summary = evaluate.summarise(rows)["mean"]
    posed = [r for r in rows if not r[C.FAILED]]

    def mean_ms(rs, key):
        return 1000 * float(np.mean([r[key] for r in rs])) if rs else math.nan

    total_posed = mean_ms(posed, C.T_TOTAL)
    return {
        "frames": len(rows),
        "frames_available": len(samples),
        "icp": cfg.eval.icp,
        "voxel_budget": cfg.voting.voxel_budget,
        "warmup_frame_ms": 1000 * warm_s,
        "warmup_t_total_ms": 1000 * warm[C.T_TOTAL],
        "stage_ms": {s: summary.get(C.stage_ms(s)) for s in C.STAGES},
        "stage_ms_posed": {s: mean_ms(posed, C.stage_seconds(s)) for s in C.STAGES},
        "t_total_ms": mean_ms(rows, C.T_TOTAL),
        "t_total_ms_posed": total_posed,
        "fps": summary.get(C.FPS),
        "fps_posed": 1000 / total_posed if posed else math.nan,
        "paper_fps": PAPER_FPS,
        "miou": summary.get(C.MIOU),
        "vcs": summary.get(C.VCS),
        # ADD(S) accuracy and AUC before ICP (this check runs none), under the keys this
        # file has always had
        "add_s_acc": summary.get(C.ACC_ADD_OR_ADDS),
        "add_s_auc": summary.get(C.AUC_ADD_OR_ADDS),
        "kp_err_mm": summary.get(C.KP_ERR_MM),
        "failed": summary.get(C.FAILED),
        "failures": dict(Counter(r[C.FAILURE].split(":")[0] for r in rows if r[C.FAILED])),
    }
