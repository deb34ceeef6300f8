"""Rigid fit and ICP: exact on clean pairs, proper rotations, stable with noise, ICP improves."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from rcvbench import metrics, pose
from rcvbench.errors import InputError


def _random_pose(rng: np.random.Generator):
    return Rotation.random(random_state=rng).as_matrix(), rng.normal(0, 0.3, 3)


@pytest.mark.parametrize("k", [3, 4, 9])
def test_fit_exact_on_noise_free_pairs(k):
    rng = np.random.default_rng(k)
    for _ in range(20):
        R, t = _random_pose(rng)
        src = rng.normal(0, 0.1, (k, 3))
        R_fit, t_fit = pose.fit_rigid(src, src @ R.T + t)
        np.testing.assert_allclose(R_fit, R, atol=1e-10)
        np.testing.assert_allclose(t_fit, t, atol=1e-10)


def test_fit_never_returns_a_reflection():
    # The trap: dst is a mirror image of src. The unconstrained least-squares orthogonal
    # map is the reflection (det -1); a proper rotation must come back instead.
    rng = np.random.default_rng(1)
    src = rng.normal(0, 0.1, (6, 3))
    dst = src * np.array([-1.0, 1.0, 1.0])
    R_fit, _ = pose.fit_rigid(src, dst)
    assert np.linalg.det(R_fit) == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(R_fit.T @ R_fit, np.eye(3), atol=1e-9)
    # planar keypoints (K = 3 is always planar) also reach the proper rotation exactly
    R, t = _random_pose(rng)
    R_fit, t_fit = pose.fit_rigid(src[:3], src[:3] @ R.T + t)
    np.testing.assert_allclose(R_fit, R, atol=1e-10)


def test_fit_stable_with_noise():
    rng = np.random.default_rng(2)
    R, t = _random_pose(rng)
    src = rng.normal(0, 0.1, (50, 3))
    dst = src @ R.T + t + rng.normal(0, 0.001, src.shape)  # 1 mm noise on a 10 cm spread
    R_fit, t_fit = pose.fit_rigid(src, dst)
    angle = np.degrees(Rotation.from_matrix(R_fit @ R.T).magnitude())
    assert angle < 0.5
    assert np.linalg.norm(t_fit - t) < 0.002


def test_weights_ignore_an_outlier():
    rng = np.random.default_rng(3)
    R, t = _random_pose(rng)
    src = rng.normal(0, 0.1, (5, 3))
    dst = src @ R.T + t
    dst[4] += 0.5
    w = np.array([1.0, 2.0, 1.0, 3.0, 0.0])
    R_fit, t_fit = pose.fit_rigid(src, dst, weights=w)
    np.testing.assert_allclose(R_fit, R, atol=1e-10)
    np.testing.assert_allclose(t_fit, t, atol=1e-10)


def test_fit_torch_in_torch_out():
    rng = np.random.default_rng(4)
    R, t = _random_pose(rng)
    src = torch.tensor(rng.normal(0, 0.1, (4, 3)), dtype=torch.float32)
    dst = src @ torch.tensor(R, dtype=torch.float32).T + torch.tensor(t, dtype=torch.float32)
    R_fit, t_fit = pose.fit_rigid(src, dst)
    assert isinstance(R_fit, torch.Tensor) and R_fit.dtype == torch.float32
    assert torch.allclose(R_fit, torch.tensor(R, dtype=torch.float32), atol=1e-5)
    assert torch.allclose(t_fit, torch.tensor(t, dtype=torch.float32), atol=1e-5)


@pytest.mark.parametrize(
    "src, dst, match",
    [
        (np.zeros((2, 3)), np.zeros((2, 3)), "K >= 3"),
        (np.eye(3), np.eye(4, 3), "does not match"),
        (np.ones((4, 3)), np.eye(4, 3), "coincident or collinear"),
        (np.outer(np.arange(4.0), [1, 2, 3]), np.eye(4, 3), "coincident or collinear"),
        (np.eye(4, 3), np.outer(np.arange(4.0), [1, 0, 0]), "dst: keypoints are"),
        (np.full((3, 3), np.nan), np.eye(3), "NaN"),
        (np.eye(3, 2), np.eye(3, 2), r"\(N, 3\)"),
    ],
)
def test_fit_bad_input_raises(src, dst, match):
    with pytest.raises(InputError, match=match):
        pose.fit_rigid(src, dst)


def test_fit_bad_weights_raise():
    with pytest.raises(InputError, match="weights"):
        pose.fit_rigid(np.eye(3), np.eye(3), weights=np.array([1.0, -1.0, 1.0]))


# --- ICP --------------------------------------------------------------------------------------


def _l_shape_points(n: int, rng: np.random.Generator) -> np.ndarray:
    """Points on the surface of an asymmetric 'L' of two boxes (metres), a mesh sampled."""
    boxes = [
        (np.array([0.0, 0.0, 0.0]), np.array([0.10, 0.03, 0.04])),
        (np.array([0.0, 0.03, 0.0]), np.array([0.03, 0.08, 0.04])),
    ]
    pts = []
    for lo, size in boxes:
        face = rng.integers(0, 6, n // 2)
        p = rng.random((n // 2, 3))
        axis, side = face % 3, face // 3
        p[np.arange(p.shape[0]), axis] = side
        pts.append(lo + p * size)
    return np.concatenate(pts) - np.array([0.04, 0.04, 0.02])


def _l_shape_view(rng: np.random.Generator):
    """The L model (2000 points), its GT pose 0.6 m away, and the near side of it as seen
    by a depth camera with 0.5 mm noise: (model, scene, R_gt, t_gt)."""
    model = _l_shape_points(2000, rng)
    R_gt = Rotation.from_euler("xyz", [20, -30, 45], degrees=True).as_matrix()
    t_gt = np.array([0.05, -0.02, 0.6])
    scene = model @ R_gt.T + t_gt
    scene = scene[scene[:, 2] < np.median(scene[:, 2]) + 0.01]  # partial view: the near side
    return model, scene + rng.normal(0, 0.0005, scene.shape), R_gt, t_gt


@pytest.mark.parametrize("mode", pose.ICP_MODES)
def test_icp_improves_a_perturbed_pose(mode):
    rng = np.random.default_rng(5)
    model, scene, R_gt, t_gt = _l_shape_view(rng)
    R0 = Rotation.from_euler("xyz", [4, -3, 5], degrees=True).as_matrix() @ R_gt
    t0 = t_gt + np.array([0.006, -0.004, 0.005])
    diameter = 0.13
    before = metrics.add(R0, t0, R_gt, t_gt, model)
    res = pose.icp(model, scene, R0, t0, diameter, mode=mode)
    after = metrics.add(res.R, res.t, R_gt, t_gt, model)
    assert after < 0.5 * before
    assert after < 0.1 * diameter
    assert 0.0 < res.fitness <= 1.0 and res.rmse >= 0.0
    assert np.linalg.det(res.R) == pytest.approx(1.0, abs=1e-6)


def test_a_robust_icp_is_not_pulled_by_points_off_the_model():
    # a flat patch of false-positive foreground beside the object's near side (a third as
    # many points as the object): least squares pulls the pose towards it, Tukey's biweight
    # at 0.03 diameters gives those residuals no weight; without the patch both agree
    rng = np.random.default_rng(5)
    model, scene, R_gt, t_gt = _l_shape_view(rng)
    n = len(scene) // 3
    patch = scene.mean(0) + np.c_[rng.uniform(-0.05, 0.05, (n, 2)), np.zeros(n)] + [0, 0.06, 0.008]
    diameter = 0.13

    def error(points, robust_rel):
        res = pose.icp(model, points, R_gt, t_gt, diameter, robust_rel=robust_rel)
        return metrics.add(res.R, res.t, R_gt, t_gt, model) / diameter

    with_patch = np.vstack([scene, patch])
    assert error(with_patch, 0.0) > 5 * error(with_patch, 0.03)
    assert error(scene, 0.03) < 2e-3 and error(scene, 0.0) < 2e-3


def test_icp_repeats_its_pose_bit_for_bit():
    # point-to-plane (evaluate's default) on open3d's threads gave poses ~1e-16 apart
    # within 100 calls in each of 3 tries; point-to-point's never differed here
    rng = np.random.default_rng(0)
    model = rng.normal(0.0, 0.05, (3000, 3))
    R_gt = Rotation.from_euler("xyz", [10, 5, 3], degrees=True).as_matrix()
    scene = model[:800] @ R_gt.T + [0.01, 0.02, 0.5] + rng.normal(0.0, 0.001, (800, 3))
    poses = [pose.icp(model, scene, np.eye(3), np.array([0.0, 0.0, 0.5]), 0.2) for _ in range(100)]
    for res in poses[1:]:
        assert np.array_equal(res.R, poses[0].R) and np.array_equal(res.t, poses[0].t)


def test_icp_bad_input_raises():
    pts = np.random.default_rng(0).random((10, 3))
    with pytest.raises(InputError, match="empty"):
        pose.icp(np.zeros((0, 3)), pts, np.eye(3), np.zeros(3), 0.1)
    with pytest.raises(InputError, match="mode"):
        pose.icp(pts, pts, np.eye(3), np.zeros(3), 0.1, mode="plane")
    with pytest.raises(InputError, match="diameter"):
        pose.icp(pts, pts, np.eye(3), np.zeros(3), 0.0)
    with pytest.raises(InputError, match="R0"):
        pose.icp(pts, pts, np.eye(4), np.zeros(3), 0.1)
    with pytest.raises(InputError, match="robust_rel"):
        pose.icp(pts, pts, np.eye(3), np.zeros(3), 0.1, mode="point_to_point", robust_rel=0.05)
