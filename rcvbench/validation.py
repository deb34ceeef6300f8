"""Validation of one network during training, how its epochs are ranked, and BatchNorm's
statistics re-estimated at the weights being validated.

:func:`validate` scores a network on the held-out share of the training split with the
step's own loss (:mod:`rcvbench.steps`): the loss and mIoU (ED_S) or VCS at
``train.val_rho`` and its baselines (ED_M; :func:`radius_scores`), both for ED_SM, which
is ranked by their mean. :func:`best_row` picks the epoch kept as ``<network>_best.pt``
(:func:`rank_key`: higher score, then lower validation loss, then the earlier epoch).
:func:`recompute_batch_norm` resets every BatchNorm's running statistics and averages the
batch statistics of a few training batches at the current weights (``train.bn_batches``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from rcvbench import losses, runs
from rcvbench.config import Config
from rcvbench.data.samples import collate
from rcvbench.models import Cascade, Parallel
from rcvbench.steps import STEP_LOSSES


@torch.no_grad()
def recompute_batch_norm(
    module: torch.nn.Module, forward: Callable[[Any], Any], batches: Any
) -> None:
    """Re-estimate every BatchNorm's running mean and variance in ``module`` at its current
    weights: reset, then the cumulative average (each batch weighing the same) of the batch
    statistics of ``forward(batch)`` over ``batches``, in train mode and without gradient.
    The parameters do not change; each layer's momentum is restored after."""
    norms = [m for m in module.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    if not norms:
        return
    momenta = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # None: a cumulative average over the forward passes
    module.train()
    try:
        for batch in batches:
            forward(batch)
    finally:
        for m, momentum in zip(norms, momenta):
            m.momentum = momentum


@torch.no_grad()
def validate(
    model: Cascade | Parallel,
    network: str,
    val_set: Dataset,
    cfg: Config,
    device: torch.device,
    variant: losses.LossVariant,
    alpha: float,
    beta: float,
    batch_size: int,
) -> dict[str, float]:
    """Validation loss and score of one network on ``val_set`` (in eval mode).

    Returns ``val_loss`` and ``score``, plus ``val_miou`` (ED_S, ED_SM; mean over samples)
    and/or :func:`radius_scores` (ED_M, ED_SM: ``val_vcs``, the mean over samples with voters
    at ``train.val_rho`` metres, the median radius error and two baselines).
    """
    from rcvbench import metrics

    module = model.networks()[network]
    module.eval()
    step_loss = STEP_LOSSES[network]
    loader = DataLoader(
        val_set, batch_size=batch_size, shuffle=False, collate_fn=collate, num_workers=0
    )
    total, count, mious = 0.0, 0, []
    pairs: list[tuple[torch.Tensor, torch.Tensor]] = []  # ED_M: (GT, predicted) radii per sample
    for batch in loader:
        batch = runs.to_device(batch, device)
        outputs: dict[str, torch.Tensor] = {}
        loss, _ = step_loss(model, batch, variant, alpha, beta, outputs)
        total, count = total + loss.item() * len(batch["points"]), count + len(batch["points"])
        if network in ("ed_s", "ed_sm"):
            probs = torch.sigmoid(outputs["logits"])
            pred = (probs >= cfg.train.val_threshold).cpu().numpy()
            gt = (batch["labels"] > 0.5).cpu().numpy()
            valid = batch["point_valid"].bool().cpu().numpy()
            mious += [
                float(metrics.miou(pred[b][valid[b]], gt[b][valid[b]])) for b in range(len(pred))
            ]
        if network in ("ed_m", "ed_sm"):
            radii_m = outputs["radii_m"]
            for b in range(len(radii_m)):
                mask = batch["fg_valid"][b].bool().cpu()
                if bool(mask.any()):
                    pairs.append((batch["radii"][b].cpu()[mask], radii_m[b].cpu()[mask]))
    module.train()
    out = {"val_loss": total / max(count, 1)}
    scores = []
    if network in ("ed_s", "ed_sm"):
        out["val_miou"] = _nanmean(mious)
        scores.append(out["val_miou"])
    if network in ("ed_m", "ed_sm"):
        out.update(radius_scores(pairs, cfg.train.val_rho))
        scores.append(out["val_vcs"])
    out["score"] = _nanmean(scores)
    return out


def radius_scores(pairs: list[tuple[torch.Tensor, torch.Tensor]], rho: float) -> dict[str, float]:
    """ED_M's validation numbers from per-sample (GT, predicted) radii, each (M_b, K) metres.

    val_vcs: mean over samples of the VCS at ``rho``. val_radius_err_mm: median |error| over
    every (voter, keypoint). Two baselines that learn no shape, so an ED_M at or below them
    has learned nothing but distance: val_vcs_const, one constant radius per keypoint (the
    mean over the validation voters: the best such constant, a little optimistic), and
    val_vcs_frame_mean, each frame's own mean GT radius per keypoint (knowing how far the
    object is, exactly). NaN without a voter.
    """
    from rcvbench import metrics

    if not pairs:
        keys = ("val_vcs", "val_radius_err_mm", "val_vcs_const", "val_vcs_frame_mean")
        return dict.fromkeys(keys, math.nan)
    const = torch.cat([gt for gt, _ in pairs]).double().mean(dim=0)
    err = torch.cat([(gt - pred).abs().flatten() for gt, pred in pairs])
    vcs = [metrics.vcs(gt, pred, rho) for gt, pred in pairs]
    base_const = [metrics.vcs(gt, const.expand_as(gt), rho) for gt, _ in pairs]
    base_frame = [metrics.vcs(gt, gt.double().mean(0).expand_as(gt), rho) for gt, _ in pairs]
    return {
        "val_vcs": _nanmean(vcs),
        "val_radius_err_mm": float(err.median()) * 1000.0,
        "val_vcs_const": _nanmean(base_const),
        "val_vcs_frame_mean": _nanmean(base_frame),
    }


def rank_key(row: dict[str, float]) -> list[float]:
    """Order of epochs for ``_best.pt``: higher score, then lower validation loss (NaN last)."""
    return [_finite_or(row["score"], -math.inf), -_finite_or(row["val_loss"], math.inf)]


def best_row(rows: list[dict[str, float]]) -> dict[str, float] | None:
    """The history row of the epoch kept as ``_best.pt`` (the earliest among equals)."""
    best = None
    for row in rows:
        if best is None or rank_key(row) > rank_key(best):
            best = row
    return best


def _nanmean(values: list[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return float(np.mean(finite)) if finite else math.nan


def _finite_or(x: float, default: float) -> float:
    return x if math.isfinite(x) else default


__all__ = ["validate", "radius_scores", "rank_key", "best_row", "recompute_batch_norm"]
