"""rcvbench.ops.dense: the dense layers' products through oneDNN are F.linear's, forward and
backward, to float32 rounding, and F.linear itself wherever oneDNN is not what it computes."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch
import torch.nn.functional as F
from conftest import one_thread
from torch import nn

from rcvbench.ops import dense

needs_onednn = pytest.mark.skipif(not dense.HAS_ONEDNN, reason="this torch has no oneDNN")


def _grads(fn, x, weight, bias, grad):
    leaves = [t.detach().clone().requires_grad_() for t in (x, weight)]
    b = None if bias is None else bias.detach().clone().requires_grad_()
    out = fn(*leaves, b)
    out.backward(grad)
    return out, [t.grad for t in leaves] + ([] if b is None else [b.grad])


@needs_onednn
@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize(
    "shape", [(7, 3), (2, 33, 16), (2, 5, 9, 64)], ids=["rows", "points", "groups"]
)
def test_linear_is_f_linear_forward_and_backward(shape, bias):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(shape, generator=g)
    weight = torch.randn(24, shape[-1], generator=g)
    b = torch.randn(24, generator=g) if bias else None
    grad = torch.randn(*shape[:-1], 24, generator=g)
    out, grads = _grads(dense.linear, x, weight, b, grad)
    ref, ref_grads = _grads(F.linear, x, weight, b, grad)
    torch.testing.assert_close(out, ref)  # float32 tolerance: the sums' order differs
    for got, want in zip(grads, ref_grads):
        torch.testing.assert_close(got, want)


@needs_onednn
def test_linear_takes_a_weight_slice_and_a_strided_input():
    # the backends project a column block of one weight (pointnet2's [rel, features] split)
    g = torch.Generator().manual_seed(1)
    weight = torch.randn(32, 70, generator=g)
    x = torch.randn(4, 50, 80, generator=g)[..., 5:72]  # (4, 50, 67), strided rows
    grad = torch.randn(4, 50, 32, generator=g)

    def sliced(fn):
        return lambda x_, w_, b_: fn(x_, w_[:, 3:], b_)

    out, grads = _grads(sliced(dense.linear), x, weight, None, grad)
    ref, ref_grads = _grads(sliced(F.linear), x, weight, None, grad)
    torch.testing.assert_close(out, ref)
    for got, want in zip(grads, ref_grads):
        torch.testing.assert_close(got, want)


def test_linear_is_f_linear_bit_for_bit_where_onednn_does_not_apply(monkeypatch):
    calls = []
    monkeypatch.setattr(dense, "_product", lambda *a: calls.append(1) or F.linear(*a))
    g = torch.Generator().manual_seed(2)
    x, weight = torch.randn(10, 16, generator=g), torch.randn(8, 16, generator=g)
    with torch.autocast("cpu", dtype=torch.bfloat16):  # autocast's own bfloat16 product
        out = dense.linear(x, weight)
    assert out.dtype == torch.bfloat16
    assert torch.equal(
        dense.linear(x.double(), weight.double()), F.linear(x.double(), weight.double())
    )
    assert dense.linear(x[:0], weight).shape == (0, 8)
    previous = dense.set_onednn(False)
    try:
        assert torch.equal(dense.linear(x, weight), F.linear(x, weight))
    finally:
        dense.set_onednn(previous)
    assert calls == []


def test_the_environment_turns_onednn_off():
    code = "from rcvbench.ops import dense; print(dense.onednn())"
    env = {**os.environ, "RCVBENCH_DENSE": "torch"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_linear_module_has_nn_linear_parameters_and_state():
    torch.manual_seed(0)
    ours = dense.Linear(6, 4)
    torch.manual_seed(0)
    theirs = nn.Linear(6, 4)
    assert isinstance(ours, nn.Linear)
    assert ours.state_dict().keys() == theirs.state_dict().keys()
    assert all(torch.equal(a, b) for a, b in zip(ours.parameters(), theirs.parameters()))
    x = torch.randn(3, 6)
    torch.testing.assert_close(ours(x), theirs(x))


@needs_onednn
@pytest.mark.parametrize("backend", ["pointnet2", "dgcnn", "point_transformer"])
@one_thread
def test_a_training_step_has_the_mkl_gradients_to_float32_rounding(backend):
    """All of a step's parameter gradients, as one vector, within 1e-5 of MKL's (relative
    norm; 2e-6 at most here). One thread: some biases' exact gradients are 0 (Point
    Transformer's query, key and value biases cancel in its softmax and BatchNorm), and at
    two threads their float32 round-off, summed in another order, differs by ~1e-3 of the
    whole gradient's norm, with F.linear alone as well as between the two paths."""
    from rcvbench.backends import build_backend

    g = torch.Generator().manual_seed(3)
    xyz = torch.rand(2, 512, 3, generator=g) * 2 - 1
    labels = (xyz[..., 2] > 0.3).float()

    def gradient(onednn: bool) -> torch.Tensor:
        previous = dense.set_onednn(onednn)
        try:
            torch.manual_seed(0)
            model = build_backend(backend, 0, 1, "ci").train()
            torch.manual_seed(1)  # the same dropout masks
            logits = model(xyz, None).squeeze(-1)
            F.binary_cross_entropy_with_logits(logits, labels).backward()
        finally:
            dense.set_onednn(previous)
        return torch.cat([p.grad.flatten() for p in model.parameters()])

    ours, mkl = gradient(True), gradient(False)
    assert not torch.equal(ours, mkl)  # the oneDNN path ran
    assert ((ours - mkl).norm() / mkl.norm()).item() < 1e-5
