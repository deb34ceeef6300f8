"""DGCNN backend: EdgeConv, the feature-space kNN, its sizes (contract: tests/test_backends.py)."""

from __future__ import annotations

import pytest
import torch
from conftest import one_thread, random_cloud

from rcvbench.backends import build_backend, count_parameters
from rcvbench.backends.dgcnn import EdgeConv, knn_features, knn_features_reference

NAME = "dgcnn"


@one_thread
def test_the_standard_size_maps_every_point_with_and_without_features():
    torch.manual_seed(0)
    for channels in (0, 4):
        model = build_backend(NAME, channels, 5, "standard").eval()
        xyz, features = random_cloud(1, 64, channels)
        with torch.no_grad():
            out = model(xyz, features)
        assert out.shape == (1, 64, 5) and torch.isfinite(out).all(), channels


@one_thread
def test_blockwise_feature_knn_matches_the_full_distance_matrix():
    x, _ = random_cloud(2, 200)
    features = torch.randn(2, 200, 16, generator=torch.Generator().manual_seed(1)) + 5.0
    for points in (x, features):
        expected = knn_features_reference(points, 7)
        # 1000 distances per block: 2 query rows at a time, 100 blocks per cloud.
        assert torch.equal(knn_features(points, 7, block_elems=1000), expected)
        assert torch.equal(knn_features(points, 7), expected)
        assert torch.equal(expected[..., 0], torch.arange(200).expand(2, -1))  # itself first


@one_thread
@pytest.mark.parametrize("widths", [(8, 6), (8,)])
def test_edge_conv_split_weights_match_explicit_edge_features(widths):
    # projecting before the gather is the same maths: in float64 (train mode) outputs and
    # input gradients agree to round-off
    torch.manual_seed(0)
    conv = EdgeConv(5, widths).double().train()
    x = torch.randn(2, 30, 5, dtype=torch.float64)
    idx = knn_features(x, 4)
    grads = []
    for forward in (conv, conv.forward_reference):
        xi = x.clone().requires_grad_()
        out = forward(xi, idx)
        out.pow(2).sum().backward()
        grads.append((out.detach(), xi.grad))
    torch.testing.assert_close(grads[0][0], grads[1][0], rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(grads[0][1], grads[1][1], rtol=1e-8, atol=1e-10)


def test_paper_size_is_widened_and_standard_is_the_published_width():
    standard = build_backend(NAME, 6, 13, "standard")  # the published S3DIS setting (9 in)
    assert 0.95e6 < count_parameters(standard) < 1.0e6
    paper = build_backend(NAME, 0, 4, "paper")  # the paper reports 10.2M
    assert 10.0e6 < count_parameters(paper) < 10.5e6
    assert all(conv.neighbours == 20 for conv in (standard, paper))
