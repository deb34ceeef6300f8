"""The loss of one training step, per network: what :mod:`rcvbench.train` minimises and
:mod:`rcvbench.validation` scores, the same function for both.

    ed_s   seg_step       L_bce (or L_s) of ED_S's logits of the N scene points
    ed_m   reg_step       w_eps L_eps + w_P L_P of ED_M's radii on the GT voters (its units)
    ed_sm  parallel_step  both, ED_SM's radii in the scene normalisation's units

Each takes ``(model, batch, variant, alpha, beta[, outputs])`` and returns the loss and its
detached parts for logging.
"""

from __future__ import annotations

import torch

from rcvbench import losses
from rcvbench.models import Cascade, Parallel, gather_points
from rcvbench.runs import Batch

# Each step's ``outputs``, when given a dict, receives what validation scores: ED_S's
# ``logits`` (B, N) and ED_M's ``radii_m`` (B, M, K), the GT voters' radii in metres, so a
# validation batch needs one forward for its loss and its score.


def seg_step(
    model: Cascade,
    batch: Batch,
    variant: losses.LossVariant,
    alpha: float,
    beta: float,
    outputs: dict[str, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """ED_S: L_bce (or L_s) of the logits of the N scene points against the GT labels."""
    logits = model.segment(batch["points"])
    loss = variant.seg(logits, batch["labels"], batch["point_valid"])
    if outputs is not None:
        outputs["logits"] = logits
    return loss, {"seg": loss.detach()}


def reg_step(
    model: Cascade,
    batch: Batch,
    variant: losses.LossVariant,
    alpha: float,
    beta: float,
    outputs: dict[str, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """ED_M on the GT foreground: L_r (or L_eps) in foreground-normalised units."""
    pred, scale = model.regress_voters(batch["fg_points"], batch["fg_valid"])
    target = batch["radii"] / scale[:, None, None]
    if outputs is not None:
        outputs["radii_m"] = pred * scale[:, None, None]
    return _reg_loss(pred, target, batch["fg_valid"], variant, alpha, beta)


def parallel_step(
    model: Parallel,
    batch: Batch,
    variant: losses.LossVariant,
    alpha: float,
    beta: float,
    outputs: dict[str, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """ED_SM: seg loss on all N points + reg loss on the GT voters, in scene units."""
    logits, radii_all = model(batch["points"])
    seg = variant.seg(logits, batch["labels"], batch["point_valid"])
    pred = gather_points(radii_all, batch["fg_index"])
    target = batch["radii"] / batch["norm_scale"].reshape(-1, 1, 1)
    if outputs is not None:
        outputs["logits"] = logits
        outputs["radii_m"] = pred * batch["norm_scale"].reshape(-1, 1, 1)
    reg, parts = _reg_loss(pred, target, batch["fg_valid"], variant, alpha, beta)
    return seg + reg, {"seg": seg.detach(), **parts}


def _reg_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    valid: torch.Tensor,
    variant: losses.LossVariant,
    alpha: float,
    beta: float,
):
    """w_eps L_eps + w_P L_P (the variant's weights); both terms are returned for logging."""
    l_eps = losses.residual_loss(pred, target, valid)
    l_p = losses.radial_pair_loss(pred, target, valid)
    w_eps, w_p = variant.reg_weights(alpha, beta)
    return w_eps * l_eps + w_p * l_p, {"l_eps": l_eps.detach(), "l_p": l_p.detach()}


STEP_LOSSES = {"ed_s": seg_step, "ed_m": reg_step, "ed_sm": parallel_step}


__all__ = ["seg_step", "reg_step", "parallel_step", "STEP_LOSSES"]
