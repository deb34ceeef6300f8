"""Two index kernels of the peak search, on CPU faster than torch's own.

On one CPU thread (the 2-core development VM), ``torch.nonzero`` of a bool tensor costs ~5
ns an element where numpy's ``flatnonzero`` costs ~0.7, and ``index_select`` along the
second dim of a (R, P) tensor takes ~1.7x numpy's ``take`` (0.19 vs 0.11 s over the 198
column gathers, 20 M columns, of one noisy voting frame; one-dimensional selects row by row
gain nothing). The search runs both over millions of voter-box pairs at every level. Other
devices use torch.
"""

from __future__ import annotations

import numpy as np
import torch


def flatnonzero(mask: torch.Tensor) -> torch.Tensor:
    """(N,) int64 flat indices of the True elements of a bool tensor (any shape), ascending."""
    if mask.device.type == "cpu":
        return torch.from_numpy(np.flatnonzero(mask.numpy()))
    return mask.reshape(-1).nonzero().squeeze(1)


def index_select(t: torch.Tensor, dim: int, idx: torch.Tensor) -> torch.Tensor:
    """``t.index_select(dim, idx)`` as a new tensor: idx (Q,) int64, the result t's shape with
    Q at ``dim``."""
    if t.device.type != "cpu":
        return t.index_select(dim, idx)
    return torch.from_numpy(np.take(t.numpy(), idx.numpy(), axis=dim))
