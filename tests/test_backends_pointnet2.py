"""PointNet++ MSG backend: its own documented choices (the contract: tests/test_backends.py)."""

from __future__ import annotations

import copy

import pytest
import torch
from conftest import assert_same_training_step, one_thread, random_cloud

from rcvbench.backends import build_backend, count_parameters
from rcvbench.backends.pointnet2 import PAPER, SetAbstractionMSG, canonical_order

NAME = "pointnet2"


@one_thread
def test_canonical_order_depends_only_on_coordinates():
    xyz, _ = random_cloud(2, 100)
    perm = torch.randperm(100, generator=torch.Generator().manual_seed(3))
    order, order_perm = canonical_order(xyz), canonical_order(xyz[:, perm])
    assert torch.equal(
        xyz.gather(1, order[..., None].expand(-1, -1, 3)),
        xyz[:, perm].gather(1, order_perm[..., None].expand(-1, -1, 3)),
    )
    assert sorted(order[0].tolist()) == list(range(100))


@one_thread
def test_set_abstraction_keeps_a_quarter_of_the_points_at_least_one():
    layer = SetAbstractionMSG(0, PAPER.sa[0])
    assert [layer.n_centres(n) for n in (4096, 10, 3, 1)] == [1024, 2, 1, 1]
    xyz, _ = random_cloud(2, 40)
    centres, features = layer.eval()(xyz, None)
    assert centres.shape == (2, 10, 3)
    assert features.shape == (2, 10, 32 + 64)


def test_paper_size_has_four_msg_levels_and_about_the_published_parameter_count():
    model = build_backend(NAME, 0, 4, "paper")
    assert len(model.sa) == 4 and all(len(sa.radii) == 2 for sa in model.sa)
    # Public 4-level PointNet++ MSG segmentation net: ~1.88M; the paper reports 1.8M.
    assert 1.7e6 < count_parameters(model) < 2.0e6


def _as_written(model):
    """A copy of ``model`` whose SA/FP layers and head MLP run as the paper writes them."""
    model = copy.deepcopy(model)
    for layer in [*model.sa, *model.fp]:
        layer.forward = layer.forward_reference
    model.head[0].forward = model.head[0].reference
    return model


@one_thread
@pytest.mark.parametrize("in_channels", [0, 2])
def test_projected_and_pooled_layers_equal_the_layers_as_written(in_channels):
    # Project-then-gather/interpolate and ReLU-after-max are the same maths as the layers as
    # written: in float64 (dropout off) outputs, gradients and BatchNorm statistics agree to
    # round-off; a small cloud so balls are padded by repeats (ties in the max pool).
    torch.manual_seed(0)
    fast = build_backend(NAME, in_channels, 3, "ci").double().train()
    fast.head[1].p = 0.0
    written = _as_written(fast)
    assert_same_training_step(fast, written, 200, in_channels, scale=0.5)
