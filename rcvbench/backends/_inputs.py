"""The input contract every backend checks before touching its data."""

from __future__ import annotations

import torch

from rcvbench.errors import InputError


def check_inputs(name: str, xyz: object, features: object, in_channels: int) -> torch.Tensor | None:
    """``xyz: (B, N >= 1, 3)`` finite floats; ``features: (B, N, in_channels)`` finite, or
    None when the backend was built with ``in_channels = 0`` (a (B, N, 0) tensor counts as
    None). Returns the features to use; raises InputError naming ``name`` and the argument.
    """
    if not isinstance(xyz, torch.Tensor) or xyz.ndim != 3 or xyz.shape[-1] != 3:
        got = tuple(xyz.shape) if isinstance(xyz, torch.Tensor) else type(xyz).__name__
        raise InputError(f"{name}: xyz must have shape (B, N, 3), got {got}")
    if not xyz.is_floating_point():
        raise InputError(f"{name}: xyz must be a floating tensor, got {xyz.dtype}")
    b, n, _ = xyz.shape
    if n == 0:
        raise InputError(f"{name}: xyz has no points, expected shape (B, N >= 1, 3)")
    if not bool(torch.isfinite(xyz).all()):
        raise InputError(f"{name}: xyz contains NaN or infinite coordinates")
    if in_channels == 0:
        if isinstance(features, torch.Tensor) and features.shape[-1] == 0:
            return None
        if features is not None:
            raise InputError(f"{name}: features given, but in_channels = 0 (expected None)")
        return None
    expected = (b, n, in_channels)
    if not isinstance(features, torch.Tensor) or tuple(features.shape) != expected:
        got = tuple(features.shape) if isinstance(features, torch.Tensor) else None
        raise InputError(f"{name}: features must have shape {expected}, got {got}")
    if not bool(torch.isfinite(features).all()):
        raise InputError(f"{name}: features contain NaN or infinite values")
    return features
