"""The training losses of the paper: BCE, L_s, L_eps, L_P, L_r, and the named variants.

Segmentation (ED_S, or the first channel of ED_SM) takes per-point logits::

    bce            L_bce, binary cross-entropy on the sigmoid of the logits
    seg_smooth_l1  L_s (PVNet style), smooth L1 between sigmoid probability and label

Both take ``pos_weight`` w, the weight of a foreground point's term (``loss.seg_pos_weight``;
1, the paper's: every point weighs the same). The mean still divides by the point count, as
``torch``'s ``pos_weight`` does, so w > 1 scales the foreground's gradient by w and moves
the best constant prediction from the share f to w f / (w f + 1 - f).

Regression (ED_M, or the radii channels of ED_SM) takes radii ``r_hat (B, M, K)`` against GT
``r (B, M, K)``, with ``eps = r_hat - r``::

    residual_loss     L_eps = 1/(M K) sum_m sum_i SL1(|eps_mi|)                   (Eq. SL1)
    radial_pair_loss  L_P = 2/(M K (K-1)) sum_m sum_{i<j} SL1(|Delta_mij - Delta_hat_mij|),
                      Delta_mij = |r_mi - r_mj|, Delta_hat_mij = |r_hat_mi - r_hat_mj|  (Eq. RPL)
    regression_loss   L_r = alpha L_eps + beta L_P, alpha/beta from :func:`alpha_beta`

Padding: every loss takes a validity mask. Padded points/voters add nothing, and M (or N)
counts valid entries only. A batch is one pool: the sum runs over every valid voter of every
sample and is divided by the total valid count, so each voter weighs the same (the paper's
equations are per cloud and silent on batching). An all-padding batch gives 0.

Units: the losses are unit-agnostic; the caller picks the units of the radii. ``train``
feeds ED_M radii in the units of the re-normalised foreground cloud (metres / foreground
normalisation scale), so targets are O(1) and SL1's transition at ``sl1_beta = 1`` sits well
above the errors that matter (rho = 5 mm is ~0.1 of a typical object's scale).

Variants for the ablations (Tab. e2evs2s), :data:`VARIANTS`::

    "Lr+Lbce"    seg: L_bce   reg: L_r = alpha L_eps + beta L_P   (the paper's cascade)
    "Leps+Lbce"  seg: L_bce   reg: L_eps alone                     (no radial pair loss)
    "Ls"         seg: L_s     reg: L_eps alone                     (PVNet: smooth L1 on both)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial

import torch
import torch.nn.functional as F

from rcvbench.config import LOSS_VARIANTS, LossConfig
from rcvbench.errors import ConfigError


def smooth_l1(x: torch.Tensor, sl1_beta: float = 1.0) -> torch.Tensor:
    """SL1 elementwise: 0.5 x^2 / beta where |x| < beta, else |x| - 0.5 beta. Any shape."""
    ax = x.abs()
    return torch.where(ax < sl1_beta, 0.5 * ax * ax / sl1_beta, ax - 0.5 * sl1_beta)


def _masked_mean(values: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    """Mean of ``values`` (B, N, ...) over entries whose ``valid`` (B, N) is True."""
    if valid is None:
        return values.mean() if values.numel() else values.sum()
    weight = valid.to(values.dtype)
    while weight.dim() < values.dim():
        weight = weight.unsqueeze(-1)
    weight = weight.expand_as(values)
    # where, not a product: a NaN computed for a padded entry must not leak into the mean.
    return torch.where(weight > 0, values, 0.0).sum() / weight.sum().clamp_min(1.0)


# --- segmentation ------------------------------------------------------------------------


def _class_weight(labels: torch.Tensor, pos_weight: float) -> torch.Tensor | float:
    """Per-point weight (B, N): ``pos_weight`` on the foreground, 1 elsewhere."""
    return 1.0 if pos_weight == 1.0 else 1.0 + (pos_weight - 1.0) * labels


def bce(
    logits: torch.Tensor,
    labels: torch.Tensor,
    valid: torch.Tensor | None = None,
    pos_weight: float = 1.0,
) -> torch.Tensor:
    """L_bce: binary cross-entropy of sigmoid(logits) against 0/1 labels, the foreground's
    terms weighted by ``pos_weight``.

    logits: (B, N) raw scores.  labels: (B, N) float 0/1.  valid: (B, N) bool or None.
    Returns () mean over valid points.
    """
    labels = labels.to(logits.dtype)
    per_point = F.binary_cross_entropy_with_logits(logits, labels, reduction="none")
    return _masked_mean(per_point * _class_weight(labels, pos_weight), valid)


def seg_smooth_l1(
    logits: torch.Tensor,
    labels: torch.Tensor,
    valid: torch.Tensor | None = None,
    sl1_beta: float = 1.0,
    pos_weight: float = 1.0,
) -> torch.Tensor:
    """L_s for segmentation (PVNet style): SL1(sigmoid(logits) - labels), the foreground's
    terms weighted by ``pos_weight``.

    logits: (B, N).  labels: (B, N) float 0/1.  valid: (B, N) bool or None.
    Returns () mean over valid points.
    """
    labels = labels.to(logits.dtype)
    per_point = smooth_l1(torch.sigmoid(logits) - labels, sl1_beta)
    return _masked_mean(per_point * _class_weight(labels, pos_weight), valid)


# --- regression --------------------------------------------------------------------------


def residual_loss(
    radii_pred: torch.Tensor,
    radii_gt: torch.Tensor,
    valid: torch.Tensor | None = None,
    sl1_beta: float = 1.0,
) -> torch.Tensor:
    """L_eps (Eq. SL1): mean over valid voters m and keypoints i of SL1(|r_hat_mi - r_mi|).

    radii_pred, radii_gt: (B, M, K).  valid: (B, M) bool or None.  Returns ().
    """
    return _masked_mean(smooth_l1((radii_pred - radii_gt).abs(), sl1_beta), valid)


def _pair_differences(radii: torch.Tensor) -> torch.Tensor:
    """Delta_mij = |r_mi - r_mj| for every pair i < j: (B, M, K) -> (B, M, K(K-1)/2)."""
    k = radii.shape[-1]
    i, j = torch.triu_indices(k, k, offset=1, device=radii.device)
    return (radii[..., i] - radii[..., j]).abs()


def radial_pair_loss(
    radii_pred: torch.Tensor,
    radii_gt: torch.Tensor,
    valid: torch.Tensor | None = None,
    sl1_beta: float = 1.0,
) -> torch.Tensor:
    """L_P (Eq. RPL): 2/(M K(K-1)) sum_m sum_{i<j} SL1(|Delta_mij - Delta_hat_mij|).

    radii_pred, radii_gt: (B, M, K), K >= 2.  valid: (B, M) bool or None; M counts valid
    voters over the whole batch. Returns ().
    """
    delta = _pair_differences(radii_gt)
    delta_hat = _pair_differences(radii_pred)
    # mean over the K(K-1)/2 pairs == the 2/(K(K-1)) factor of the equation.
    return _masked_mean(smooth_l1((delta - delta_hat).abs(), sl1_beta), valid)


def radial_pair_loss_reference(
    radii_pred: torch.Tensor,
    radii_gt: torch.Tensor,
    valid: torch.Tensor | None = None,
    sl1_beta: float = 1.0,
) -> torch.Tensor:
    """Eq. RPL written as its triple sum, loop by loop (the test oracle; slow)."""
    b, m, k = radii_gt.shape
    total, count = 0.0, 0
    for s in range(b):
        for p in range(m):
            if valid is not None and not bool(valid[s, p]):
                continue
            count += 1
            for i in range(k):
                for j in range(i + 1, k):
                    d = abs(float(radii_gt[s, p, i]) - float(radii_gt[s, p, j]))
                    d_hat = abs(float(radii_pred[s, p, i]) - float(radii_pred[s, p, j]))
                    total += float(smooth_l1(torch.tensor(abs(d - d_hat)), sl1_beta))
    return torch.tensor(2.0 * total / (max(count, 1) * k * (k - 1)))


def regression_loss(
    radii_pred: torch.Tensor,
    radii_gt: torch.Tensor,
    valid: torch.Tensor | None,
    alpha: float,
    beta: float,
    sl1_beta: float = 1.0,
) -> torch.Tensor:
    """L_r = alpha L_eps + beta L_P. Shapes as :func:`residual_loss`. Returns ()."""
    return alpha * residual_loss(radii_pred, radii_gt, valid, sl1_beta) + beta * radial_pair_loss(
        radii_pred, radii_gt, valid, sl1_beta
    )


def alpha_beta(epoch: int, loss_cfg: LossConfig) -> tuple[float, float]:
    """The paper's schedule of L_r's weights at 0-based ``epoch``.

    Epochs ``0 .. alpha_beta_switch_epoch - 1`` use ``alpha_beta_before`` (paper: 0.8, 0.2
    for the first 100 epochs), later epochs ``alpha_beta_after`` (0.2, 0.8).
    """
    before, after = loss_cfg.alpha_beta_before, loss_cfg.alpha_beta_after
    alpha, beta = before if epoch < loss_cfg.alpha_beta_switch_epoch else after
    return float(alpha), float(beta)


# --- named variants ----------------------------------------------------------------------

SegLoss = Callable[[torch.Tensor, torch.Tensor, torch.Tensor | None], torch.Tensor]


@dataclass(frozen=True)
class LossVariant:
    """One row of the loss ablation: which segmentation loss, and whether L_P is used.

    seg: ``(logits (B,N), labels (B,N), valid (B,N)) -> ()``, :func:`bce` or
        :func:`seg_smooth_l1`.
    pair: True -> regression is L_r = alpha L_eps + beta L_P; False -> L_eps alone.
    """

    name: str
    seg: SegLoss
    pair: bool

    def reg_weights(self, alpha: float, beta: float) -> tuple[float, float]:
        """Weights (w_eps, w_P) of L_eps and L_P at the schedule's (alpha, beta)."""
        return (alpha, beta) if self.pair else (1.0, 0.0)

    def reg(
        self,
        radii_pred: torch.Tensor,
        radii_gt: torch.Tensor,
        valid: torch.Tensor | None,
        alpha: float,
        beta: float,
    ) -> torch.Tensor:
        """The variant's regression loss (B, M, K) x2 + (B, M) -> ()."""
        if self.pair:
            return regression_loss(radii_pred, radii_gt, valid, alpha, beta)
        return residual_loss(radii_pred, radii_gt, valid)


_SEG_LOSSES: dict[str, SegLoss] = {"bce": bce, "smooth_l1": seg_smooth_l1}
VARIANTS: dict[str, LossVariant] = {
    name: LossVariant(name, seg=_SEG_LOSSES[seg], pair=pair)
    for name, (seg, pair) in LOSS_VARIANTS.items()
}


def loss_variant(name: str) -> LossVariant:
    """The variant called ``name`` (``loss.name`` of the config)."""
    if name not in VARIANTS:
        raise ConfigError(
            f"loss.name: unknown loss {name!r} (expected one of {', '.join(VARIANTS)})"
        )
    return VARIANTS[name]


def variant_of(loss_cfg: LossConfig) -> LossVariant:
    """The loss variant a config's ``loss`` section names, its segmentation loss weighting
    the foreground by ``loss.seg_pos_weight`` (at 1, the named variant itself)."""
    variant = loss_variant(loss_cfg.name)
    if loss_cfg.seg_pos_weight == 1.0:
        return variant
    return replace(variant, seg=partial(variant.seg, pos_weight=loss_cfg.seg_pos_weight))


__all__ = [
    "smooth_l1",
    "bce",
    "seg_smooth_l1",
    "residual_loss",
    "radial_pair_loss",
    "radial_pair_loss_reference",
    "regression_loss",
    "alpha_beta",
    "variant_of",
    "LossVariant",
    "VARIANTS",
    "loss_variant",
]
