"""Back-projection against known geometry, sampling, labels and the normalisation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rcvbench.data.cloud import (
    Normalisation,
    backproject,
    labels_from_mask,
    normalise,
    project,
    sample_indices,
)
from rcvbench.errors import InputError

# LINEMOD intrinsics (the synthetic dataset uses the same camera).
K_LM = np.array(
    [[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]], np.float32
)


def test_fronto_parallel_plane_backprojects_per_pinhole_model():
    d = 0.85
    depth = np.full((48, 64), d, np.float32)
    points, pixels = backproject(depth, K_LM)
    assert points.shape == (48 * 64, 3) and points.dtype == np.float32
    assert pixels.shape == (48 * 64, 2) and pixels.dtype == np.int32
    np.testing.assert_allclose(points[:, 2], d, rtol=1e-6)
    u, v = pixels[:, 0].astype(np.float64), pixels[:, 1].astype(np.float64)
    np.testing.assert_allclose(points[:, 0], (u - K_LM[0, 2]) * d / K_LM[0, 0], atol=1e-6)
    np.testing.assert_allclose(points[:, 1], (v - K_LM[1, 2]) * d / K_LM[1, 1], atol=1e-6)
    # Row-major order: the first row of the image comes first, u = column.
    np.testing.assert_array_equal(pixels[:3], [[0, 0], [1, 0], [2, 0]])


def test_backproject_then_project_returns_to_the_pixel():
    gen = np.random.default_rng(3)
    depth = gen.uniform(0.4, 1.5, (30, 40)).astype(np.float32)
    K = K_LM.copy()
    K[0, 1] = 0.7  # skew too: the inverse must be K^-1, not fx/fy alone
    points, pixels = backproject(depth, K)
    np.testing.assert_allclose(project(points, K), pixels, atol=1e-3)
    np.testing.assert_allclose(points[:, 2], depth[pixels[:, 1], pixels[:, 0]], rtol=1e-6)


def test_backproject_skips_invalid_depth_and_keeps_pixel_coordinates():
    depth = np.zeros((5, 7), np.float32)
    depth[1, 2] = 0.5
    depth[4, 6] = 1.0
    depth[3, 3] = np.nan
    depth[0, 0] = -1.0
    points, pixels = backproject(depth, K_LM)
    np.testing.assert_array_equal(pixels, [[2, 1], [6, 4]])
    np.testing.assert_allclose(points[:, 2], [0.5, 1.0])


def test_backproject_rejects_bad_shapes():
    with pytest.raises(InputError, match="depth"):
        backproject(np.zeros((4, 4, 1)), K_LM)
    with pytest.raises(InputError, match="K"):
        backproject(np.zeros((4, 4)), np.eye(4))


def test_sample_indices_without_replacement_and_deterministic():
    idx = sample_indices(10_000, 500, np.random.default_rng(0))
    assert idx.shape == (500,) and idx.dtype == np.int64
    assert len(np.unique(idx)) == 500 and np.all(np.diff(idx) > 0)
    assert idx.min() >= 0 and idx.max() < 10_000
    np.testing.assert_array_equal(idx, sample_indices(10_000, 500, np.random.default_rng(0)))
    assert not np.array_equal(idx, sample_indices(10_000, 500, np.random.default_rng(1)))


def test_sample_indices_returns_everything_when_too_few():
    np.testing.assert_array_equal(sample_indices(7, 10, np.random.default_rng(0)), np.arange(7))
    assert sample_indices(0, 10, np.random.default_rng(0)).shape == (0,)


def test_labels_from_mask_reads_row_v_column_u():
    mask = np.zeros((4, 6), bool)
    mask[1, 4] = True  # row 1, column 4
    labels = labels_from_mask(np.array([[4, 1], [1, 4 - 1], [0, 0]]), mask)
    np.testing.assert_array_equal(labels, [True, False, False])
    with pytest.raises(InputError, match="outside"):
        labels_from_mask(np.array([[6, 0]]), mask)


def test_normalise_range_center_and_round_trip():
    gen = np.random.default_rng(0)
    pts = gen.normal([0.1, -0.2, 0.9], [0.2, 0.1, 0.3], (1000, 3)).astype(np.float32)
    pts_n, norm = normalise(pts)
    assert pts_n.dtype == np.float32 and pts_n.shape == pts.shape
    assert np.abs(pts_n).max() == pytest.approx(1.0, abs=1e-6)
    assert np.abs(pts_n).max() <= 1.0
    # Bounding box centred: min and max are symmetric about 0 on every axis.
    np.testing.assert_allclose(pts_n.min(axis=0), -pts_n.max(axis=0), atol=1e-6)
    np.testing.assert_allclose(norm.invert(pts_n), pts, atol=1e-6)
    np.testing.assert_allclose(norm.apply(pts), pts_n, atol=1e-6)
    # Lengths scale like coordinates: distances are preserved up to the scale.
    d_n = np.linalg.norm(pts_n[0] - pts_n[1])
    assert norm.invert_length(d_n) == pytest.approx(np.linalg.norm(pts[0] - pts[1]), rel=1e-5)
    assert norm.apply_length(norm.invert_length(0.3)) == pytest.approx(0.3)


def test_normalise_ignores_padding_rows():
    pts = np.array([[1.0, 2, 3], [2, 2, 5], [100, 100, 100], [0, 0, 0]], np.float32)
    valid = np.array([True, True, False, False])
    pts_n, norm = normalise(pts, valid)
    np.testing.assert_allclose(norm.center, [1.5, 2, 4])
    assert norm.scale == pytest.approx(1.0)
    np.testing.assert_array_equal(pts_n[2:], 0.0)
    with pytest.raises(InputError, match="no valid"):
        normalise(pts, np.zeros(4, bool))


def test_normalisation_works_on_torch_tensors():
    norm = Normalisation(center=np.array([1.0, 2.0, 3.0], np.float32), scale=2.0)
    x = torch.tensor([[3.0, 2.0, 1.0]])
    y = norm.apply(x)
    assert isinstance(y, torch.Tensor)
    torch.testing.assert_close(y, torch.tensor([[1.0, 0.0, -1.0]]))
    torch.testing.assert_close(norm.invert(y), x)
