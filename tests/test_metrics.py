"""Metrics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from rcvbench import metrics
from rcvbench.errors import InputError

I3, Z3 = np.eye(3), np.zeros(3)


def _points(n=500, seed=0):
    return np.random.default_rng(seed).normal(0, 0.05, (n, 3))


def test_identity_pose_has_zero_error():
    pts = _points()
    R = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    t = np.array([0.1, 0.0, 0.7])
    assert metrics.add(R, t, R, t, pts) == 0.0
    assert metrics.adds(R, t, R, t, pts) == 0.0


def test_translation_offset_gives_exactly_that_add():
    pts = _points()
    t_gt = np.array([0.0, 0.0, 0.5])
    t_est = t_gt + np.array([0.003, -0.004, 0.0])  # |offset| = 5 mm
    assert metrics.add(I3, t_est, I3, t_gt, pts) == pytest.approx(0.005, abs=1e-12)
    assert metrics.adds(I3, t_est, I3, t_gt, pts) <= 0.005 + 1e-12


def test_adds_never_exceeds_add():
    rng = np.random.default_rng(1)
    pts = _points(300, 1)
    for _ in range(10):
        R_est, R_gt = Rotation.random(2, random_state=rng).as_matrix()
        t_est, t_gt = rng.normal(0, 0.02, 3), rng.normal(0, 0.02, 3)
        assert metrics.adds(R_est, t_est, R_gt, t_gt, pts) <= metrics.add(
            R_est, t_est, R_gt, t_gt, pts
        )


def test_symmetric_object_under_its_symmetry():
    # 12 points on a ring about z: rotating by 30 degrees maps the object onto itself.
    a = np.arange(12) * np.pi / 6
    pts = np.stack([0.05 * np.cos(a), 0.05 * np.sin(a), np.zeros(12)], 1)
    R_sym = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    t = np.array([0.0, 0.0, 0.6])
    assert metrics.adds(R_sym, t, I3, t, pts) == pytest.approx(0.0, abs=1e-12)
    expected_add = 2 * 0.05 * np.sin(np.pi / 12)  # chord of 30 degrees
    assert metrics.add(R_sym, t, I3, t, pts) == pytest.approx(expected_add, rel=1e-12)
    assert metrics.adds_or_add(R_sym, t, I3, t, pts, symmetric=True) == pytest.approx(
        0.0, abs=1e-12
    )
    assert metrics.add_s_auto(R_sym, t, I3, t, pts, symmetric=False) == pytest.approx(expected_add)


def test_adds_direction_is_gt_to_estimate():
    rng = np.random.default_rng(3)
    pts = rng.normal(0, 0.05, (40, 3))
    R_est = Rotation.from_euler("xy", [40, 10], degrees=True).as_matrix()
    t_est = np.array([0.01, 0.0, 0.0])
    est, gt = pts @ R_est.T + t_est, pts
    pair = np.linalg.norm(gt[:, None, :] - est[None, :, :], axis=2)  # (gt, est)
    gt_to_est, est_to_gt = pair.min(1).mean(), pair.min(0).mean()
    assert abs(gt_to_est - est_to_gt) > 1e-4  # the example tells the directions apart
    assert metrics.adds(R_est, t_est, I3, Z3, pts) == pytest.approx(gt_to_est, rel=1e-12)


def test_torch_inputs_and_column_translation_accepted():
    pts = torch.tensor(_points(50))
    t = torch.tensor([[0.01], [0.0], [0.0]])
    assert metrics.add(torch.eye(3), t, torch.eye(3), torch.zeros(3), pts) == pytest.approx(0.01)


def test_is_correct_is_strict():
    assert metrics.is_correct(0.0099, 0.1)
    assert not metrics.is_correct(0.1 * 0.1, 0.1)  # exactly at the threshold: wrong
    np.testing.assert_array_equal(
        metrics.is_correct(np.array([0.001, 0.02, 0.05]), 0.2, frac=0.2), [True, True, False]
    )


def test_auc_worked_example():
    # errors 0.02, 0.05, 0.05 and 0.2 m (above 0.1: counts in n = 4, adds no area).
    # sorted finite: 0.02 (acc 1/4), 0.05 (acc 2/4), 0.05 (acc 3/4); VOCap's rectangles:
    #   (0, 0.02]   x 1/4 = 0.005
    #   (0.02, 0.05] x 2/4 = 0.015   (the tie adds its rectangle once, at the first 0.05)
    #   (0.05, 0.1] x 3/4 = 0.0375
    # sum 0.0575, normalised by 0.1 -> 0.575
    assert metrics.auc([0.05, 0.2, 0.02, 0.05]) == pytest.approx(0.575, abs=1e-12)


def test_auc_edge_cases():
    assert metrics.auc([]) == 0.0
    assert metrics.auc([0.5, 0.2]) == 0.0  # all above the threshold
    assert metrics.auc([0.0, 0.0]) == pytest.approx(1.0)
    assert metrics.auc([0.05]) == pytest.approx(1.0)  # right-endpoint rectangle
    # at the threshold: kept, but the tie adds (0, 0.1] once at the first accuracy, 1/2
    assert metrics.auc([0.1, 0.1]) == pytest.approx(0.5)
    assert metrics.auc([0.02, 0.04], max_threshold=0.05) == pytest.approx(
        (0.02 * 0.5 + 0.02 * 1.0 + 0.01 * 1.0) / 0.05
    )
    for errors in (np.random.default_rng(0).random(100) * 0.2,):
        assert 0.0 <= metrics.auc(errors) <= 1.0
    with pytest.raises(InputError):
        metrics.auc([0.01, float("nan")])
    with pytest.raises(InputError):
        metrics.auc([-0.01])


def test_vcs_hand_example():
    rho = 0.25  # exact in binary, so |r - r_hat| == rho is exact
    r = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    r_hat = np.array([[1.25, 2.5], [3.0, 3.75], [9.0, 9.0]])
    # valid voters 0 and 1: |.25| ok (<=), |.5| no, 0 ok, .25 ok -> 3 of 4 pairs
    assert metrics.vcs(r, r_hat, rho, mask=np.array([True, True, False])) == 0.75
    assert metrics.vcs(r, r_hat, rho) == 0.5  # all 6 pairs: 3 correct
    assert metrics.vcs(torch.tensor(r[:, 0]), torch.tensor(r_hat[:, 0]), rho) == pytest.approx(
        2 / 3
    )
    assert np.isnan(metrics.vcs(r, r_hat, rho, mask=np.zeros(3, dtype=bool)))
    assert np.isnan(metrics.vcs(np.zeros((0, 3)), np.zeros((0, 3)), rho))
    with pytest.raises(InputError, match="shape"):
        metrics.vcs(r, r_hat[:2], rho)


def test_iou_and_miou_hand_example():
    pred = np.array([1, 1, 0, 0, 1], dtype=bool)
    gt = np.array([1, 0, 0, 1, 1], dtype=bool)
    # foreground: |{0,4}| / |{0,1,3,4}| = 1/2; background: |{2}| / |{1,2,3}| = 1/3
    assert metrics.iou(pred, gt) == pytest.approx(0.5)
    assert metrics.miou(pred, gt) == pytest.approx((0.5 + 1 / 3) / 2)
    assert metrics.miou(torch.tensor(gt), torch.tensor(gt)) == 1.0
    assert metrics.iou(np.zeros(3, bool), np.zeros(3, bool)) == 1.0
    with pytest.raises(InputError):
        metrics.miou(pred, gt[:4])
    with pytest.raises(InputError):
        metrics.miou(pred.astype(int), gt)


def test_keypoint_error_mm():
    est = np.array([[0.0, 0.0, 0.0], [0.003, 0.004, 0.0]])
    np.testing.assert_allclose(metrics.keypoint_error_mm(est, np.zeros((2, 3))), [0.0, 5.0])
    with pytest.raises(InputError):
        metrics.keypoint_error_mm(est, np.zeros((3, 3)))


def test_pose_metric_bad_input():
    with pytest.raises(InputError, match="pts"):
        metrics.add(I3, Z3, I3, Z3, np.zeros((0, 3)))
    with pytest.raises(InputError, match="R_est"):
        metrics.adds(np.eye(4), Z3, I3, Z3, _points(5))
    with pytest.raises(InputError, match="diameter"):
        metrics.is_correct(0.1, 0.0)
