"""The dense layers' matrix products: ``linear`` (``F.linear``), on CPU through oneDNN.

Every backend's shared MLPs are ``x @ W^T`` over 10^4-10^5 rows of 16-512 channels, and on a
CPU in float32 those products are most of a training step. PyTorch sends them to MKL's
sgemm; oneDNN (also inside every CPU build of PyTorch) generates its kernels for the ISA it
finds. On the development VM (AMD EPYC, AVX-512) MKL reached 31-81 GFLOP/s on one core and
oneDNN 39-185 on the same products (docs/profile.md, item 12): the forward ``x @ W^T`` and
the input gradient ``g @ W`` are up to 2.6x faster there; the weight gradient ``g^T @ x``
(a long reduction over the rows) is not, and stays with MKL.

``linear`` is ``F.linear`` to float32 rounding (the sums run in another order) and takes
oneDNN only where that is what it would compute: float32 CPU tensors outside autocast (under
``model.seg_precision = "bfloat16"`` autocast's own bfloat16 product is the faster one),
not while ``torch.compile`` traces. Elsewhere, and with ``RCVBENCH_DENSE=torch`` in the
environment or ``set_onednn(False)``, it is ``F.linear``. :class:`Linear` is ``nn.Linear``
through it (the same parameters and state dict).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from rcvbench.ops.dispatch import env_flag


def _onednn_available() -> bool:
    return torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise")


HAS_ONEDNN = _onednn_available()
_enabled = env_flag("RCVBENCH_DENSE", off=("torch",))


def onednn() -> bool:
    """True when :func:`linear` takes oneDNN for float32 CPU tensors."""
    return HAS_ONEDNN and _enabled


def set_onednn(on: bool) -> bool:
    """Turn the oneDNN path on or off; returns the previous setting."""
    global _enabled
    previous, _enabled = _enabled, bool(on)
    return previous


def _product(rows: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """rows: (R, C_in) @ weight.T (C_out, C_in) [+ bias (C_out,)] -> (R, C_out) by oneDNN.

    Both operands contiguous: with a strided weight (a column slice) oneDNN falls back to a
    reference kernel ~1,000x slower."""
    return torch.ops.mkldnn._linear_pointwise(
        rows.contiguous(), weight.contiguous(), bias, "none", [], ""
    )


class _OneDnnLinear(torch.autograd.Function):
    """``F.linear`` with the forward and the input gradient by oneDNN, the weight gradient by
    ``torch.mm`` (MKL)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None):
        ctx.save_for_backward(x, weight)
        ctx.has_bias = bias is not None
        out = _product(x.reshape(-1, x.shape[-1]), weight, bias)
        return out.reshape(*x.shape[:-1], weight.shape[0])

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: torch.Tensor):
        x, weight = ctx.saved_tensors
        rows = grad.reshape(-1, grad.shape[-1])
        grad_x = grad_w = grad_b = None
        if ctx.needs_input_grad[0]:
            grad_x = _product(rows, weight.t(), None).reshape(x.shape)
        if ctx.needs_input_grad[1]:
            grad_w = rows.t() @ x.reshape(-1, x.shape[-1])
        if ctx.has_bias and ctx.needs_input_grad[2]:
            grad_b = rows.sum(0)
        return grad_x, grad_w, grad_b


def _takes_onednn(x: torch.Tensor, weight: torch.Tensor) -> bool:
    return (
        onednn()
        and x.device.type == "cpu"
        and x.dtype == torch.float32
        and weight.dtype == torch.float32
        and x.numel() > 0
        and not torch.is_autocast_enabled("cpu")
        and not torch.compiler.is_compiling()
    )


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """x: (..., C_in), weight: (C_out, C_in), bias: (C_out,) | None -> (..., C_out).

    ``F.linear(x, weight, bias)``; on CPU in float32 by oneDNN (see the module's docstring)."""
    if _takes_onednn(x, weight):
        return _OneDnnLinear.apply(x, weight, bias)
    return F.linear(x, weight, bias)


class Linear(nn.Linear):
    """``nn.Linear`` whose product is :func:`linear`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return linear(x, self.weight, self.bias)
