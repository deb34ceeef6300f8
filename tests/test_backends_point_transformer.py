"""Point Transformer backend: its attention layer's maths (the contract: tests/test_backends.py)."""

from __future__ import annotations

import copy

import pytest
import torch
from conftest import assert_same_training_step, one_thread, random_cloud

from rcvbench.backends import build_backend, count_parameters
from rcvbench.backends.point_transformer import PointTransformerLayer, TransitionDown
from rcvbench.ops import knn

NAME = "point_transformer"


def _attention_loop(layer: PointTransformerLayer, xyz, x, idx) -> torch.Tensor:
    """Zhao et al. Eq. 3 written point by point, neighbour by neighbour (the oracle)."""
    b, n, c = x.shape
    out = torch.zeros_like(x)
    for bi in range(b):
        for i in range(n):
            logits, values = [], []
            for j in idx[bi, i].tolist():
                delta = layer.delta(xyz[bi, i] - xyz[bi, j])
                logits.append(layer.gamma(layer.phi(x[bi, i]) - layer.psi(x[bi, j]) + delta))
                values.append(layer.alpha(x[bi, j]) + delta)
            weights = torch.softmax(torch.stack(logits), dim=0)  # (k, C / share)
            weights = weights.repeat_interleave(layer.share, dim=1)  # one weight per channel
            out[bi, i] = (weights * torch.stack(values)).sum(0)
    return out


@one_thread
def test_vector_attention_matches_the_per_point_formula():
    torch.manual_seed(0)
    for share in (1, 4):
        layer = PointTransformerLayer(8, share).eval()
        for module in layer.modules():  # non-trivial BatchNorm statistics
            if isinstance(module, torch.nn.BatchNorm1d):
                module.running_mean.uniform_(-0.5, 0.5)
                module.running_var.uniform_(0.5, 2.0)
        xyz, x = random_cloud(2, 12, 8)
        _, idx = knn(xyz, xyz, 5)
        with torch.no_grad():
            expected = _attention_loop(layer, xyz, x, idx)
            assert torch.allclose(layer(xyz, x, idx), expected, atol=1e-5), share


@one_thread
@pytest.mark.parametrize("in_channels", [0, 2])
def test_attention_with_its_maps_before_the_gathers_equals_the_layer_as_written(in_channels):
    # Moving gamma's first layer and theta's last before the gathers is the same maths: in
    # float64, in train mode (batch statistics), outputs, gradients and BatchNorm statistics
    # of the whole network agree to round-off with every layer run as written.
    torch.manual_seed(0)
    fast = build_backend(NAME, in_channels, 3, "ci").double().train()
    written = copy.deepcopy(fast)
    for module in written.modules():
        if isinstance(module, PointTransformerLayer):
            module.forward = module.forward_reference
    assert_same_training_step(fast, written, 150, in_channels)


@one_thread
def test_transition_down_keeps_a_quarter_and_pools_its_neighbourhood():
    torch.manual_seed(0)
    layer = TransitionDown(4, 6, neighbours=5, stride=4).eval()
    xyz, x = random_cloud(1, 40, 4)
    centres, pooled = layer(xyz, x)
    assert centres.shape == (1, 10, 3) and pooled.shape == (1, 10, 6)
    _, idx = knn(centres, xyz, 5)
    grouped = torch.cat([xyz[0, idx[0]] - centres[0, :, None], x[0, idx[0]]], dim=-1)
    with torch.no_grad():
        assert torch.allclose(pooled[0], layer.mlp(grouped).amax(dim=1), atol=1e-6)
    assert layer(xyz[:, :3], x[:, :3])[0].shape == (1, 1, 3)  # small N: one centre


def test_paper_size_is_the_one_block_per_stage_segmentation_network():
    model = build_backend(NAME, 0, 4, "paper")
    assert len(model.encoder) == 5 and all(len(stage) == 1 for stage in model.encoder)
    # Public count of this network: ~4.85M; the paper reports 4.7M.
    assert 4.6e6 < count_parameters(model) < 5.0e6
