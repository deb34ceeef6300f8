"""L-PPF and L-FPFH: the kernel-f descriptor convolution (contract: tests/test_backends.py)."""

from __future__ import annotations

import pytest
import torch
from conftest import random_cloud

from rcvbench.backends import PAPER_PARAMS, build_backend, count_parameters, lppf
from rcvbench.errors import ConfigError
from rcvbench.ops import fpfh, gather, knn

NAMES = ["lppf", "lfpfh"]


@pytest.mark.parametrize("descriptor", ["ppf", "fpfh"])
def test_descriptor_matmul_equals_the_kernel_f_conv1d(descriptor):
    torch.manual_seed(0)
    block = lppf.DescriptorBlock(3, lppf.SIZES["ci"].blocks[0], descriptor).train()
    f = lppf.DESCRIPTOR_DIMS[descriptor]
    desc = torch.randn(2, 5, 7, f)
    torch.testing.assert_close(
        block.descriptor_features(desc), block.descriptor_features_reference(desc)
    )


def test_ppf_descriptor_is_scale_free_and_finite():
    # Self pairs (a centre is its own nearest neighbour) must not produce NaN, and scaling
    # the cloud leaves the descriptor unchanged (distance divided by the block radius).
    torch.manual_seed(0)
    xyz, _ = random_cloud(1, 128)
    block = lppf.DescriptorBlock(0, lppf.SIZES["ci"].blocks[0], "ppf").eval()
    captured = []
    block.descriptor_features = lambda d: captured.append(d) or d.new_zeros(*d.shape[:2], 16)
    for scale in (1.0, 0.25):
        points = xyz * scale
        block(points, lppf.point_normals(points), None)
    assert torch.isfinite(captured[0]).all()
    torch.testing.assert_close(captured[0], captured[1], rtol=1e-4, atol=1e-4)


def test_fpfh_descriptor_is_each_neighbours_histogram_over_100():
    torch.manual_seed(0)
    xyz, _ = random_cloud(1, 160)
    normals = lppf.point_normals(xyz)
    spec = lppf.SIZES["ci"].blocks[0]
    block = lppf.DescriptorBlock(0, spec, "fpfh").eval()
    captured = []
    block.descriptor_features = lambda d: captured.append(d) or d.new_zeros(*d.shape[:2], 16)
    block(xyz, normals, None)
    # The block's neighbourhoods, recomputed: FPS from the farthest point, k nearest.
    centres = gather(xyz, lppf._farthest_from_centroid_fps(xyz, 160 // spec.ratio))
    dist2, idx = knn(centres, xyz, spec.k)
    radius = float(dist2[..., -1].sqrt().median())
    expected = gather(fpfh(xyz, normals, radius, spec.k) / 100.0, idx)
    torch.testing.assert_close(captured[0], expected)
    assert captured[0].shape == (1, 40, spec.k, 33)


def test_normals_face_the_camera():
    xyz, _ = random_cloud(2, 200)
    normals = lppf.point_normals(xyz)
    torch.testing.assert_close(normals.norm(dim=-1), torch.ones(2, 200), rtol=1e-4, atol=1e-4)
    far_camera = torch.tensor([0.0, 0.0, -1e3])
    assert ((far_camera - xyz) * normals).sum(-1).ge(0).all()


def test_a_cloud_gives_the_same_output_alone_or_in_a_batch():
    torch.manual_seed(0)
    model = build_backend("lfpfh", 2, 4, "ci").eval()
    xyz, features = random_cloud(3, 200, 2)
    with torch.no_grad():
        batched = model(xyz, features)
        alone = model(xyz[1:2], features[1:2])
    torch.testing.assert_close(batched[1:2], alone, rtol=1e-4, atol=1e-5)


def test_fpfh_and_ppf_differ_only_in_the_descriptor_kernel():
    ppf_params = count_parameters(build_backend("lppf", 0, 4, "paper"))
    fpfh_params = count_parameters(build_backend("lfpfh", 0, 4, "paper"))
    widths = sum(spec.descriptor for spec in lppf.SIZES["paper"].blocks)
    assert fpfh_params - ppf_params == (33 - 4) * widths
    for name, params in (("lppf", ppf_params), ("lfpfh", fpfh_params)):
        assert abs(params - PAPER_PARAMS[name]) / PAPER_PARAMS[name] < 0.05


def test_unknown_size_or_descriptor_is_a_config_error():
    with pytest.raises(ConfigError, match="size"):
        build_backend("lppf", 0, 2, "huge")
    with pytest.raises(ConfigError, match="descriptor"):
        lppf.build(0, 2, "ci", descriptor="shot")
