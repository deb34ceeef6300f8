"""Feature backends: encoder-decoders mapping a point cloud to per-point features.

Every backend maps ``xyz: (B, N, 3)`` (plus optional ``features: (B, N, C_in)``) to
``(B, N, C_out)``. Each lives in its own module exposing
``build(in_channels, out_channels, size) -> torch.nn.Module``; the registry below names them
and imports a module only when it is built.

``size`` is named like the presets: ``"ci"`` and ``"smoke"`` are narrow for CPU work,
``"paper"`` lands near the paper's parameter counts (Tab. convergenceTrainableParam).
"""

from __future__ import annotations

import importlib

from torch import nn

from rcvbench.errors import ConfigError

# name -> module under rcvbench.backends
REGISTRY: dict[str, str] = {
    "pointnet2": "pointnet2",
    "point_transformer": "point_transformer",
    "dgcnn": "dgcnn",
    "subdivnet": "subdivnet",
    "lppf": "lppf",
    "lfpfh": "lppf",
}
SIZES = ("ci", "smoke", "paper")

# Parameter counts the paper reports (Tab. convergenceTrainableParam), for comparison.
PAPER_PARAMS: dict[str, float] = {
    "pointnet2": 1.8e6,
    "point_transformer": 4.7e6,
    "dgcnn": 10.2e6,
    "subdivnet": 5.8e6,
    "lppf": 9.7e6,
    "lfpfh": 9.8e6,
}


# Backends whose neighbourhoods have a radius in the input's units (ball query); the others
# find neighbours by k nearest or by triangulation, which no scale of the input changes.
RADIUS_BACKENDS = ("pointnet2",)


def build_backend(
    name: str, in_channels: int, out_channels: int, size: str = "paper", radius_scale: float = 1.0
) -> nn.Module:
    """The backend ``name`` mapping (B, N, 3) [+ (B, N, in_channels)] to (B, N, out_channels).

    radius_scale: neighbourhood radii x this, for a cloud normalised otherwise than the
    backend's widths assume (:data:`RADIUS_BACKENDS`; the others are scale-free).
    """
    if name not in REGISTRY:
        raise ConfigError(
            f"model.backend: unknown backend {name!r} (expected one of {', '.join(REGISTRY)})"
        )
    module = importlib.import_module(f"rcvbench.backends.{REGISTRY[name]}")
    if name in ("lppf", "lfpfh"):
        return module.build(in_channels, out_channels, size, descriptor=name[1:])
    if name in RADIUS_BACKENDS:
        return module.build(in_channels, out_channels, size, radius_scale=radius_scale)
    return module.build(in_channels, out_channels, size)


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
