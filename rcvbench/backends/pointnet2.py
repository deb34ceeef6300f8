"""PointNet++ with multi-scale grouping (Qi et al. 2017), the segmentation encoder-decoder.

RCVPose3D's chosen backend (supplement, "Best 3D Feature Extractor"): set-abstraction (SA)
layers with two scales of multi-scale grouping (MSG) each, then feature propagation (FP)
back to every input point, then a per-point head::

    xyz (B, N, 3) [+ features (B, N, C_in)]
      -> SA_1 .. SA_L   FPS centres, ball query at 2 radii, shared MLP (Linear + BN + ReLU,
                        i.e. the paper's 1x1 convolutions), max pool over each ball,
                        the two scales concatenated
      -> FP_L .. FP_1   inverse-distance 3-NN interpolation + skip features, shared MLP
      -> head           shared MLP, dropout, linear to C_out  -> (B, N, C_out)

The supplement says "three Set Abstraction layers ... four different hierarchy clusters".
We read that as the public 4-level PointNet++ MSG semantic-segmentation network (the input
points plus three SA levels of the supplement, and a fourth, coarsest SA level, which the
authors' own regression network has too); ``size="paper"`` keeps all four SA levels with
the published widths, ~1.9M parameters against the paper's 1.8M. ``"ci"`` and ``"smoke"``
keep three SA levels, narrower.

Adaptation to small N (documented choice): each SA layer keeps a quarter of its input
points as centres, ``S = max(1, n_in // 4)`` (N/4, N/16, N/64, N/256 for the four levels),
never more than it receives; a ball query with fewer than k points in the ball repeats the
first one (PointNet++ semantics), so any N >= 1 works.

Order independence (documented choice): PointNet++'s ball query keeps the *first* k points
of a ball in index order, and FPS starts at point 0, so the original network's output
depends on the order of the input points. We put the points in a canonical pseudo-random
order first (a hash of their coordinates, see :func:`canonical_order`) and undo it at the
end: the first-k subset of a ball stays a pseudo-random subset, as PointNet++ intends, and
permuting the input permutes the output exactly the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import nn

from rcvbench.backends._inputs import check_inputs
from rcvbench.errors import ConfigError
from rcvbench.ops import ball_query, fps, gather, interpolate, max_pool
from rcvbench.ops.dense import Linear, linear

NAME = "pointnet2"


@dataclass(frozen=True)
class SAConfig:
    """One MSG set-abstraction layer: per scale a radius, a neighbour count and MLP widths."""

    radii: tuple[float, ...]
    neighbours: tuple[int, ...]
    mlps: tuple[tuple[int, ...], ...]


@dataclass(frozen=True)
class PointNet2Config:
    """Widths of the whole network; radii are in the normalised [-1, 1] units of the input."""

    sa: tuple[SAConfig, ...]
    fp: tuple[tuple[int, ...], ...]  # FP widths, coarsest level first (len == len(sa))
    head: int
    dropout: float = 0.5
    centre_ratio: int = 4  # each SA layer keeps n_in // centre_ratio centres


# The public 4-level PointNet++ MSG semantic-segmentation widths (radii for a unit scene).
PAPER = PointNet2Config(
    sa=(
        SAConfig((0.05, 0.1), (16, 32), ((16, 16, 32), (32, 32, 64))),
        SAConfig((0.1, 0.2), (16, 32), ((64, 64, 128), (64, 96, 128))),
        SAConfig((0.2, 0.4), (16, 32), ((128, 196, 256), (128, 196, 256))),
        SAConfig((0.4, 0.8), (16, 32), ((256, 256, 512), (256, 384, 512))),
    ),
    fp=((256, 256), (256, 256), (256, 128), (128, 128, 128)),
    head=128,
)
# Three SA levels, as the supplement lists them; fewer neighbours, narrower, larger radii
# because these sizes run on far fewer points (N = 4096 / 1024) than the paper's 2^15.
SMOKE = PointNet2Config(
    sa=(
        SAConfig((0.1, 0.2), (16, 32), ((16, 16, 32), (32, 32, 64))),
        SAConfig((0.2, 0.4), (16, 32), ((64, 64, 128), (64, 96, 128))),
        SAConfig((0.4, 0.8), (16, 32), ((128, 128, 256), (128, 128, 256))),
    ),
    fp=((256, 256), (256, 128), (128, 128)),
    head=128,
)
CI = PointNet2Config(
    sa=(
        SAConfig((0.1, 0.2), (8, 16), ((8, 16), (8, 16))),
        SAConfig((0.2, 0.4), (8, 16), ((32, 32), (32, 32))),
        SAConfig((0.4, 0.8), (8, 16), ((64, 64), (64, 64))),
    ),
    fp=((64,), (64,), (32,)),
    head=32,
)
CONFIGS = {"ci": CI, "smoke": SMOKE, "paper": PAPER}


def canonical_order(xyz: torch.Tensor) -> torch.Tensor:
    """A pseudo-random order of the points that depends only on their coordinates.

    xyz: (B, N, 3). Returns order: (B, N) long, a permutation per batch element, sorting the
    points by a sine hash of their coordinates (the classic shader hash, in float64). Equal
    points get equal keys; otherwise the order is a fixed, spatially unbiased shuffle.
    """
    p = xyz.detach().double()
    key = torch.sin(p @ torch.tensor([12.9898, 78.233, 37.719], dtype=p.dtype, device=p.device))
    key = torch.frac(key * 43758.5453)
    return torch.argsort(key, dim=1, stable=True)


class _NarrowLinear(torch.autograd.Function):
    """``x @ weight.T`` for a narrow input (the 3 coordinates), with the weight gradient as
    ``(x.T @ grad).T``: MKL computes the (C, 3) product ``grad.T @ x`` that autograd asks for
    over 10^5 rows about 6x slower than this (3, C) one on the 2-core development CPU."""

    @staticmethod
    @torch.amp.custom_fwd(device_type="cpu")
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(x, weight)
        return x @ weight.T

    @staticmethod
    @torch.amp.custom_bwd(device_type="cpu")
    def backward(ctx, grad: torch.Tensor):
        x, weight = ctx.saved_tensors
        grad_x = grad @ weight if ctx.needs_input_grad[0] else None
        grad_w = None
        if ctx.needs_input_grad[1]:
            rows = grad.reshape(-1, grad.shape[-1])
            grad_w = (x.reshape(-1, x.shape[-1]).T @ rows).T
        return grad_x, grad_w


def _project(x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """x: (..., C_in) @ weight.T, weight: (C_out, C_in); see :class:`_NarrowLinear`."""
    if x.shape[-1] <= 4:
        return _NarrowLinear.apply(x, weight)
    return linear(x, weight)


class SharedMLP(nn.Module):
    """A shared MLP over the last axis: Linear -> BatchNorm -> ReLU per layer.

    The "1x1 convolution + BN + ReLU" of PointNet++, written channels-last (a matmul over
    every point/group row is faster on CPU than a 1x1 conv). x: (..., widths[0]) ->
    (..., widths[-1]); BatchNorm statistics run over all leading axes. No bias before BN.
    """

    def __init__(self, widths: tuple[int, ...]):
        super().__init__()
        self.linears = nn.ModuleList(
            Linear(c_in, c_out, bias=False) for c_in, c_out in zip(widths[:-1], widths[1:])
        )
        self.norms = nn.ModuleList(nn.BatchNorm1d(c) for c in widths[1:])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.after_first(self.linears[0](x))

    def after_first(self, z: torch.Tensor, pool_dim: int | None = None) -> torch.Tensor:
        """The MLP from the first linear layer's output ``z: (..., widths[1])`` on.

        With ``pool_dim``, also the max over that axis: ``forward(x).amax(pool_dim)``,
        computed as ReLU(max(BN(.))) (ReLU is monotone, so the two are equal): the ReLU
        then runs on the pooled rows only, and :func:`~rcvbench.ops.max_pool`'s backward
        scatters into one element per group instead of masking every one.
        """
        last = len(self.linears) - 1
        for i, norm in enumerate(self.norms):
            if i > 0:
                z = self.linears[i](z)
            shape = z.shape
            z = norm(z.reshape(-1, shape[-1]))
            if i == last and pool_dim is not None:
                return torch.relu(max_pool(z.reshape(shape), dim=pool_dim))
            # In place, on BatchNorm's own output (not a view of it, which autograd would
            # have to copy back): its backward needs its input and statistics, not its output.
            z = torch.relu_(z).reshape(shape)
        return z

    def reference(self, x: torch.Tensor) -> torch.Tensor:
        """Linear -> BN -> ReLU layer by layer, as written (the oracle of the tests)."""
        for layer, norm in zip(self.linears, self.norms):
            x = layer(x)
            x = torch.relu(norm(x.reshape(-1, x.shape[-1])).reshape(x.shape))
        return x


class SetAbstractionMSG(nn.Module):
    """Set abstraction with multi-scale grouping (PointNet++ Sec. 3.3, Fig. 3a).

    Sampling layer: S centres by farthest point sampling. Grouping layer: per scale, the
    first k points within radius r of each centre (ball query). PointNet layer: a shared MLP
    on [p_j - c, f_j] and max pooling over the group; the scales' features are concatenated.

    forward(xyz (B, N, 3), features (B, N, C_in) | None)
      -> centres (B, S, 3), centre features (B, S, sum of the scales' last widths)
    """

    def __init__(self, in_channels: int, config: SAConfig, centre_ratio: int = 4):
        super().__init__()
        self.radii = config.radii
        self.neighbours = config.neighbours
        self.centre_ratio = centre_ratio
        self.mlps = nn.ModuleList(SharedMLP((in_channels + 3, *widths)) for widths in config.mlps)
        self.out_channels = sum(widths[-1] for widths in config.mlps)

    def n_centres(self, n_in: int) -> int:
        """S = n_in // centre_ratio, at least 1 (the small-N adaptation)."""
        return max(1, n_in // self.centre_ratio)

    def forward(
        self, xyz: torch.Tensor, features: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        centres = gather(xyz, fps(xyz, self.n_centres(xyz.shape[1]), start=0))  # (B, S, 3)
        scales = []
        for radius, k, mlp in zip(self.radii, self.neighbours, self.mlps):
            idx = ball_query(centres, xyz, radius, min(k, xyz.shape[1]))  # (B, S, k)
            rel = gather(xyz, idx) - centres[:, :, None]  # (B, S, k, 3)
            weight = mlp.linears[0].weight  # (C_1, 3 + C_in) on [rel, features]
            z = _project(rel, weight[:, :3])
            if features is not None:
                # The first layer is linear: project each point's features once, then gather
                # the projections (k times fewer rows than projecting the gathered features).
                z = z + gather(_project(features, weight[:, 3:]), idx)
            scales.append(mlp.after_first(z, pool_dim=2))  # max pool over the group
        return centres, torch.cat(scales, dim=-1)

    def forward_reference(
        self, xyz: torch.Tensor, features: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The same layer as written in PointNet++: group [p_j - c, f_j], MLP, max pool."""
        centres = gather(xyz, fps(xyz, self.n_centres(xyz.shape[1]), start=0))
        scales = []
        for radius, k, mlp in zip(self.radii, self.neighbours, self.mlps):
            idx = ball_query(centres, xyz, radius, min(k, xyz.shape[1]))
            grouped = gather(xyz, idx) - centres[:, :, None]
            if features is not None:
                grouped = torch.cat([grouped, gather(features, idx)], dim=-1)
            scales.append(mlp.reference(grouped).amax(dim=2))
        return centres, torch.cat(scales, dim=-1)


class FeaturePropagation(nn.Module):
    """Feature propagation (PointNet++ Sec. 3.4): interpolate coarse features to fine points.

    Inverse-distance weighted 3-NN interpolation of the coarse level's features, concatenated
    with the fine level's skip features, through a shared MLP ("unit PointNet").

    forward(fine_xyz (B, N, 3), coarse_xyz (B, S, 3), fine_features (B, N, C_skip) | None,
            coarse_features (B, S, C)) -> (B, N, widths[-1])
    """

    def __init__(self, in_channels: int, widths: tuple[int, ...]):
        super().__init__()
        self.mlp = SharedMLP((in_channels, *widths))
        self.out_channels = widths[-1]

    def forward(
        self,
        fine_xyz: torch.Tensor,
        coarse_xyz: torch.Tensor,
        fine_features: torch.Tensor | None,
        coarse_features: torch.Tensor,
    ) -> torch.Tensor:
        # The first layer is linear and interpolation is a weighted sum: project the coarse
        # features first and interpolate the projections (S rows instead of N).
        weight = self.mlp.linears[0].weight  # (C_1, C + C_skip) on [interpolated, skip]
        c = coarse_features.shape[-1]
        k = min(3, coarse_xyz.shape[1])
        z = interpolate(fine_xyz, coarse_xyz, _project(coarse_features, weight[:, :c]), k=k)
        if fine_features is not None:
            z = z + _project(fine_features, weight[:, c:])
        return self.mlp.after_first(z)

    def forward_reference(
        self,
        fine_xyz: torch.Tensor,
        coarse_xyz: torch.Tensor,
        fine_features: torch.Tensor | None,
        coarse_features: torch.Tensor,
    ) -> torch.Tensor:
        """The same layer as written: interpolate, concatenate the skip, MLP."""
        up = interpolate(fine_xyz, coarse_xyz, coarse_features, k=min(3, coarse_xyz.shape[1]))
        if fine_features is not None:
            up = torch.cat([up, fine_features], dim=-1)
        return self.mlp.reference(up)


class PointNet2(nn.Module):
    """PointNet++ MSG segmentation network: SA encoder, FP decoder, per-point head.

    forward(xyz (B, N, 3) in [-1, 1], features (B, N, C_in) | None) -> (B, N, C_out)
    """

    def __init__(self, in_channels: int, out_channels: int, config: PointNet2Config):
        super().__init__()
        if len(config.fp) != len(config.sa):
            raise ValueError("PointNet2Config: one FP layer per SA layer")
        self.in_channels = in_channels
        self.sa = nn.ModuleList()
        # The finest level's skip carries the raw xyz as well (as PointNet++'s part
        # segmentation does): without it every per-point output is only interpolated
        # from the first level's centres, too coarse to regress radii that vary by a few
        # millimetres from one voter to the next.
        skip_channels = [in_channels + 3]  # channels of each level's skip, finest first
        channels = in_channels
        for sa_config in config.sa:
            layer = SetAbstractionMSG(channels, sa_config, config.centre_ratio)
            self.sa.append(layer)
            channels = layer.out_channels
            skip_channels.append(channels)
        self.fp = nn.ModuleList()
        for level, widths in zip(reversed(range(len(config.sa))), config.fp):
            layer = FeaturePropagation(channels + skip_channels[level], widths)
            self.fp.append(layer)
            channels = layer.out_channels
        self.head = nn.Sequential(
            SharedMLP((channels, config.head)),
            nn.Dropout(config.dropout),
            Linear(config.head, out_channels),
        )

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None = None) -> torch.Tensor:
        features = check_inputs(NAME, xyz, features, self.in_channels)
        order = canonical_order(xyz)  # (B, N)
        xyz, features = gather(xyz, order), None if features is None else gather(features, order)
        levels = [(xyz, features)]
        for sa in self.sa:
            levels.append(sa(*levels[-1]))
        coarse_xyz, coarse_features = levels[-1]
        levels[0] = (xyz, xyz if features is None else torch.cat([xyz, features], dim=-1))
        for fp, (fine_xyz, fine_features) in zip(self.fp, reversed(levels[:-1])):
            coarse_features = fp(fine_xyz, coarse_xyz, fine_features, coarse_features)
            coarse_xyz = fine_xyz
        out = self.head(coarse_features)  # (B, N, C_out)
        inverse = torch.argsort(order, dim=1)
        return gather(out, inverse)


def scaled(config: PointNet2Config, radius_scale: float) -> PointNet2Config:
    """``config`` with every ball-query radius x ``radius_scale``."""
    sa = tuple(
        replace(layer, radii=tuple(r * radius_scale for r in layer.radii)) for layer in config.sa
    )
    return replace(config, sa=sa)


def build(in_channels: int, out_channels: int, size: str, radius_scale: float = 1.0) -> PointNet2:
    """PointNet++ MSG at ``size`` ("ci", "smoke" or "paper"): (B, N, 3) -> (B, N, out);
    ``radius_scale`` multiplies the ball radii (the widths assume a unit scene)."""
    if size not in CONFIGS:
        raise ConfigError(f"model.size: {size!r} is not a pointnet2 size ({', '.join(CONFIGS)})")
    return PointNet2(in_channels, out_channels, scaled(CONFIGS[size], radius_scale))
