"""Keypoint selection: non-collinear, outside the box (disperse), deterministic, errors."""

from __future__ import annotations

import numpy as np
import pytest

from rcvbench.data.keypoints import is_collinear, select_keypoints
from rcvbench.data.types import ObjectModel, Symmetry
from rcvbench.errors import ConfigError, InputError

STRATEGIES = ("disperse", "fps", "bbox")


def box_model(extent=(0.12, 0.08, 0.05), offset=(0.01, -0.02, 0.005), n=2000, seed=0):
    """An ObjectModel whose vertices cover the surface of an off-centre box."""
    gen = np.random.default_rng(seed)
    extent = np.asarray(extent, np.float64)
    lo = np.asarray(offset) - extent / 2
    pts = lo + gen.random((n, 3)) * extent
    axis = gen.integers(0, 3, n)
    side = gen.integers(0, 2, n)
    pts[np.arange(n), axis] = lo[axis] + side * extent[axis]  # push each onto a face
    return ObjectModel(
        obj_id=7,
        points=pts.astype(np.float32),
        faces=None,
        normals=None,
        diameter=float(np.linalg.norm(extent)),
        extent=extent.astype(np.float32),
        min_corner=lo.astype(np.float32),
        symmetry=Symmetry(),
    )


@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("k", [3, 4, 8])
def test_keypoints_are_not_collinear_and_distinct(strategy, k):
    kp = select_keypoints(box_model(), k=k, strategy=strategy)
    assert kp.shape == (k, 3) and kp.dtype == np.float32
    assert not is_collinear(kp)
    d = np.linalg.norm(kp[:, None] - kp[None], axis=2)
    assert d[~np.eye(k, dtype=bool)].min() > 1e-3


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_keypoints_are_deterministic(strategy):
    a = select_keypoints(box_model(), k=5, strategy=strategy)
    b = select_keypoints(box_model(), k=5, strategy=strategy)
    np.testing.assert_array_equal(a, b)


def test_fps_generator_changes_only_the_start():
    m = box_model()
    a = select_keypoints(m, k=4, strategy="fps", gen=np.random.default_rng(1))
    b = select_keypoints(m, k=4, strategy="fps", gen=np.random.default_rng(1))
    c = select_keypoints(m, k=4, strategy="fps", gen=np.random.default_rng(2))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("k", [3, 6, 12])
def test_disperse_keypoints_lie_outside_the_bounding_box(k):
    m = box_model()
    kp = select_keypoints(m, k=k, strategy="disperse", scale=2.0)
    lo, hi = m.min_corner, m.min_corner + m.extent
    inside = np.all((kp >= lo) & (kp <= hi), axis=1)
    assert not inside.any()
    # RCVPose-style: far from the object, beyond its surface points.
    nearest = np.linalg.norm(kp[:, None] - m.points[None], axis=2).min(axis=1)
    assert nearest.min() > 0.02


def test_disperse_three_keypoints_span_the_box():
    m = box_model(extent=(0.1, 0.1, 0.1), offset=(0, 0, 0))
    kp = select_keypoints(m, k=3, strategy="disperse", scale=2.0)
    # Corners of the doubled box: every coordinate at +-0.1.
    np.testing.assert_allclose(np.abs(kp), 0.1, atol=1e-6)
    d = np.linalg.norm(kp[:, None] - kp[None], axis=2)
    assert d[0, 1] == pytest.approx(np.sqrt(3) * 0.2, rel=1e-5)  # first two: a diagonal


def test_fps_keypoints_are_model_vertices():
    m = box_model()
    kp = select_keypoints(m, k=6, strategy="fps")
    nearest = np.linalg.norm(kp[:, None] - m.points[None], axis=2).min(axis=1)
    np.testing.assert_array_equal(nearest, 0.0)


def test_bbox_starts_with_the_centre():
    m = box_model()
    kp = select_keypoints(m, k=3, strategy="bbox", scale=1.0)
    np.testing.assert_allclose(kp[0], m.min_corner + m.extent / 2, atol=1e-7)
    lo, hi = m.min_corner, m.min_corner + m.extent
    corner = np.isclose(kp[1:], lo, atol=1e-7) | np.isclose(kp[1:], hi, atol=1e-7)
    assert corner.all()


def test_flat_object_still_gets_non_collinear_keypoints():
    m = box_model(extent=(0.1, 0.06, 0.0))
    for strategy in STRATEGIES:
        assert not is_collinear(select_keypoints(m, k=3, strategy=strategy))


def test_bad_strategy_or_k_raise_config_error():
    m = box_model()
    with pytest.raises(ConfigError, match="keypoint_strategy"):
        select_keypoints(m, strategy="random")
    with pytest.raises(ConfigError, match="n_keypoints"):
        select_keypoints(m, k=2)
    with pytest.raises(ConfigError, match="n_keypoints"):
        select_keypoints(m, k=10, strategy="bbox")
    with pytest.raises(ConfigError, match="keypoint_scale"):
        select_keypoints(m, scale=0.0)


def test_rod_shaped_object_is_refused():
    with pytest.raises(InputError, match="degenerate"):
        select_keypoints(box_model(extent=(0.2, 0.0, 0.0)), k=3)


def test_is_collinear():
    assert is_collinear(np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2.0]]))
    assert not is_collinear(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]))
