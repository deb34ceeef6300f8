"""Losses against numbers worked out by hand, the loop oracle, masks and the schedule."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from rcvbench import losses
from rcvbench.config import LossConfig, preset
from rcvbench.errors import ConfigError

# One cloud, K = 3 keypoints, three voters; the third is padding and must not count.
# voter 0: r = (1, 2, 4), r_hat = (1.5, 2, 2)    voter 1: r = (3, 1, 2), r_hat = (3, 1.2, 2)
R_GT = torch.tensor([[[1.0, 2.0, 4.0], [3.0, 1.0, 2.0], [100.0, 0.0, 0.0]]])
R_HAT = torch.tensor([[[1.5, 2.0, 2.0], [3.0, 1.2, 2.0], [0.0, 0.0, 0.0]]])
VALID = torch.tensor([[True, True, False]])


def test_smooth_l1_is_quadratic_below_beta_and_linear_above():
    x = torch.tensor([0.0, 0.5, -0.5, 1.0, 2.5, -3.0])
    expected = torch.tensor([0.0, 0.125, 0.125, 0.5, 2.0, 2.5])
    assert torch.allclose(losses.smooth_l1(x), expected)
    assert torch.allclose(
        losses.smooth_l1(x),
        torch.nn.functional.smooth_l1_loss(x, torch.zeros_like(x), reduction="none"),
    )


def test_residual_loss_matches_hand_computation():
    # |eps|: voter 0 (0.5, 0, 2) -> SL1 0.125 + 0 + 1.5; voter 1 (0, 0.2, 0) -> 0.02.
    # L_eps = (1.625 + 0.02) / (M K) with M = 2 valid voters, K = 3.
    expected = (1.625 + 0.02) / 6
    got = losses.residual_loss(R_HAT, R_GT, VALID)
    assert got.item() == pytest.approx(expected, rel=1e-6)


def test_radial_pair_loss_matches_hand_computation():
    # voter 0: Delta (01, 02, 12) = (1, 3, 2), Delta_hat = (0.5, 0.5, 0)
    #   |Delta - Delta_hat| = (0.5, 2.5, 2) -> SL1 0.125 + 2.0 + 1.5 = 3.625
    # voter 1: Delta = (2, 1, 1), Delta_hat = (1.8, 1, 0.8) -> (0.2, 0, 0.2) -> 0.02 + 0 + 0.02
    # L_P = 2 / (M K (K - 1)) * sum = 2 / (2 * 3 * 2) * 3.665
    expected = 2.0 / 12.0 * (3.625 + 0.04)
    got = losses.radial_pair_loss(R_HAT, R_GT, VALID)
    assert got.item() == pytest.approx(expected, rel=1e-6)
    assert losses.radial_pair_loss_reference(R_HAT, R_GT, VALID).item() == pytest.approx(
        expected, rel=1e-6
    )


def test_regression_loss_weights_residual_and_pair_terms():
    l_eps, l_p = 1.645 / 6, 3.665 / 6
    got = losses.regression_loss(R_HAT, R_GT, VALID, alpha=0.8, beta=0.2)
    assert got.item() == pytest.approx(0.8 * l_eps + 0.2 * l_p, rel=1e-6)


def test_padded_voters_change_nothing():
    other_pad = R_HAT.clone()
    other_pad[0, 2] = torch.tensor([-7.0, 9.0, 1e3])
    for fn in (losses.residual_loss, losses.radial_pair_loss):
        assert fn(other_pad, R_GT, VALID).item() == fn(R_HAT, R_GT, VALID).item()
        # the same two voters with no padding row at all
        assert fn(R_HAT[:, :2], R_GT[:, :2]).item() == pytest.approx(
            fn(R_HAT, R_GT, VALID).item(), rel=1e-6
        )


def test_all_padding_gives_zero_not_nan():
    none = torch.zeros(1, 3, dtype=torch.bool)
    assert losses.residual_loss(R_HAT, R_GT, none).item() == 0.0
    assert losses.radial_pair_loss(R_HAT, R_GT, none).item() == 0.0
    assert losses.bce(torch.zeros(1, 4), torch.ones(1, 4), torch.zeros(1, 4, dtype=bool)) == 0


def test_radial_pair_loss_matches_loop_oracle_on_random_batches():
    g = torch.Generator().manual_seed(0)
    for k in (2, 3, 5):
        gt = torch.rand(3, 7, k, generator=g) * 3
        pred = gt + torch.randn(3, 7, k, generator=g)
        valid = torch.rand(3, 7, generator=g) > 0.3
        fast = losses.radial_pair_loss(pred, gt, valid, sl1_beta=0.5)
        slow = losses.radial_pair_loss_reference(pred, gt, valid, sl1_beta=0.5)
        assert fast.item() == pytest.approx(slow.item(), rel=1e-5)


def test_radial_pair_loss_is_zero_for_equal_residuals():
    # The same offset on every keypoint keeps every pair difference: L_P cannot see it.
    gt = torch.rand(2, 5, 3)
    assert losses.radial_pair_loss(gt + 0.3, gt).item() == pytest.approx(0.0, abs=1e-6)
    assert losses.residual_loss(gt + 0.3, gt).item() > 0


def test_bce_matches_hand_computation():
    # sigmoid(0) = 1/2 with label 1 -> ln 2; sigmoid(ln 3) = 3/4 with label 0 -> ln 4.
    logits = torch.tensor([[0.0, math.log(3.0), 50.0]])
    labels = torch.tensor([[1.0, 0.0, 0.0]])
    valid = torch.tensor([[True, True, False]])
    assert losses.bce(logits, labels, valid).item() == pytest.approx(1.5 * math.log(2), rel=1e-6)


def test_seg_smooth_l1_matches_hand_computation():
    # |1/2 - 1| = 0.5 -> 0.125; |3/4 - 0| = 0.75 -> 0.28125; mean 0.203125.
    logits = torch.tensor([[0.0, math.log(3.0), 50.0]])
    labels = torch.tensor([[1.0, 0.0, 0.0]])
    valid = torch.tensor([[True, True, False]])
    assert losses.seg_smooth_l1(logits, labels, valid).item() == pytest.approx(0.203125)


def test_foreground_weight_scales_the_foreground_terms_only():
    # w = 4 on the label-1 point: (4 ln 2 + ln 4) / 2 valid points; L_s: (4 * 0.125 + 0.28125) / 2.
    logits = torch.tensor([[0.0, math.log(3.0), 50.0]])
    labels = torch.tensor([[1.0, 0.0, 1.0]])
    valid = torch.tensor([[True, True, False]])
    assert losses.bce(logits, labels, valid, pos_weight=4.0).item() == pytest.approx(
        3.0 * math.log(2), rel=1e-6
    )
    assert losses.seg_smooth_l1(logits, labels, valid, pos_weight=4.0).item() == pytest.approx(
        (4 * 0.125 + 0.28125) / 2
    )


def test_foreground_weight_is_torchs_pos_weight():
    gen = torch.Generator().manual_seed(0)
    logits = torch.randn(3, 50, generator=gen)
    labels = (torch.rand(3, 50, generator=gen) < 0.1).float()
    expected = F.binary_cross_entropy_with_logits(logits, labels, pos_weight=torch.tensor(20.0))
    assert losses.bce(logits, labels, pos_weight=20.0).item() == pytest.approx(expected.item())


def test_a_config_variant_carries_its_foreground_weight():
    logits, labels = torch.tensor([[0.0, 1.0]]), torch.tensor([[1.0, 0.0]])
    paper = losses.variant_of(LossConfig())
    assert paper is losses.VARIANTS["Lr+Lbce"]  # w = 1 is the paper's loss itself
    weighted = losses.variant_of(LossConfig(name="Ls", seg_pos_weight=10.0))
    assert not weighted.pair and weighted.name == "Ls"
    assert weighted.seg(logits, labels, None).item() == pytest.approx(
        losses.seg_smooth_l1(logits, labels, None, pos_weight=10.0).item()
    )


def test_alpha_beta_follows_the_paper_schedule():
    cfg = preset("paper").loss
    assert losses.alpha_beta(0, cfg) == (0.8, 0.2)
    assert losses.alpha_beta(99, cfg) == (0.8, 0.2)  # "during the first 100 epochs"
    assert losses.alpha_beta(100, cfg) == (0.2, 0.8)
    assert losses.alpha_beta(249, cfg) == (0.2, 0.8)
    custom = LossConfig(
        alpha_beta_switch_epoch=2, alpha_beta_before=(1.0, 0.0), alpha_beta_after=(0.5, 0.5)
    )
    assert [losses.alpha_beta(e, custom) for e in range(4)] == [
        (1.0, 0.0),
        (1.0, 0.0),
        (0.5, 0.5),
        (0.5, 0.5),
    ]


def test_variants_pick_their_losses():
    v = losses.VARIANTS
    assert set(v) == {"Lr+Lbce", "Leps+Lbce", "Ls"}
    assert v["Lr+Lbce"].seg is losses.bce and v["Lr+Lbce"].pair
    assert v["Leps+Lbce"].seg is losses.bce and not v["Leps+Lbce"].pair
    assert v["Ls"].seg is losses.seg_smooth_l1 and not v["Ls"].pair
    lr = v["Lr+Lbce"].reg(R_HAT, R_GT, VALID, 0.2, 0.8)
    assert lr.item() == pytest.approx(losses.regression_loss(R_HAT, R_GT, VALID, 0.2, 0.8).item())
    assert v["Leps+Lbce"].reg(R_HAT, R_GT, VALID, 0.2, 0.8).item() == pytest.approx(
        losses.residual_loss(R_HAT, R_GT, VALID).item()
    )
    assert v["Leps+Lbce"].reg_weights(0.2, 0.8) == (1.0, 0.0)
    assert v["Lr+Lbce"].reg_weights(0.2, 0.8) == (0.2, 0.8)


def test_unknown_variant_is_a_config_error():
    with pytest.raises(ConfigError, match="loss.name"):
        losses.loss_variant("L2")


def test_losses_have_gradients_through_masked_entries_only():
    pred = R_HAT.clone().requires_grad_(True)
    losses.regression_loss(pred, R_GT, VALID, 0.8, 0.2).backward()
    assert torch.all(pred.grad[0, 2] == 0)
    assert pred.grad[0, :2].abs().sum() > 0
