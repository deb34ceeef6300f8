"""Point Transformer (Zhao et al., ICCV 2021), the semantic-segmentation encoder-decoder.

A U-Net of vector self-attention over kNN neighbourhoods (Zhao et al. Fig. 3/4)::

    xyz (B, N, 3) [+ features (B, N, C_in)]
      -> stage 1   MLP on [xyz, features] (no sampling), Point Transformer block(s)
      -> stage 2-5 TransitionDown (FPS to 1/4 of the points, kNN, Linear+BN+ReLU, max pool),
                   Point Transformer block(s)
      -> bottleneck MLP (with the mean-pooled global feature), block(s)
      -> 4x        TransitionUp (coarse Linear+BN+ReLU, 3-NN interpolation, + skip
                   Linear+BN+ReLU), block(s)
      -> head      Linear+BN+ReLU, Linear to C_out                          -> (B, N, C_out)

The Point Transformer layer (Zhao et al. Eq. 3) is vector attention over the k nearest
neighbours X(i) of each point::

    y_i = sum_{j in X(i)} rho(gamma(phi(x_i) - psi(x_j) + delta_ij)) * (alpha(x_j) + delta_ij)
    delta_ij = theta(p_i - p_j),   rho = softmax over j

with phi, psi, alpha linear maps (query, key, value), theta the position-encoding MLP and
gamma the attention-weight MLP; the softmax runs over the k neighbours separately for every
channel (vector, not scalar, attention). ``share`` lets groups of ``share`` adjacent
channels use one weight, as the authors' code does with 8 (gamma then outputs C / 8
weights); ``share = 1`` is the fully per-channel form of the equation.

Sizes: ``"paper"`` is the segmentation network with channels (32, 64, 128, 256, 512), one
block per stage (encoder and decoder), k = 16, share = 8: 4.85M parameters (the public
count of this network) against the paper's 4.7M; with share = 1 it would be 6.15M.
``"ci"`` and ``"smoke"`` are narrower and shallower (3 and 4 stages), same semantics.

Adaptation to small N (documented choice): a TransitionDown keeps ``max(1, n_in // 4)``
points, and every kNN asks for ``min(k, n)`` neighbours, so any N >= 1 works. FPS starts at
point 0, so the output is equivariant to permutations that keep point 0 first.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from rcvbench.backends._inputs import check_inputs
from rcvbench.errors import ConfigError
from rcvbench.ops import fps, gather, interpolate, knn, max_pool
from rcvbench.ops.dense import Linear, linear

NAME = "point_transformer"


@dataclass(frozen=True)
class PointTransformerConfig:
    """Widths and depths; one entry per encoder stage (finest first)."""

    channels: tuple[int, ...]
    neighbours: tuple[int, ...]  # k of the attention and the transition down, per stage
    encoder_blocks: tuple[int, ...]
    decoder_blocks: tuple[int, ...]
    share: int = 8  # channels sharing one attention weight; 1 = per-channel vector attention
    stride: int = 4  # each TransitionDown keeps n_in // stride points


PAPER = PointTransformerConfig(
    channels=(32, 64, 128, 256, 512),
    neighbours=(16, 16, 16, 16, 16),
    encoder_blocks=(1, 1, 1, 1, 1),
    decoder_blocks=(1, 1, 1, 1, 1),
)
SMOKE = PointTransformerConfig(
    channels=(32, 64, 128, 256),
    neighbours=(16, 16, 16, 16),
    encoder_blocks=(1, 1, 1, 1),
    decoder_blocks=(1, 1, 1, 1),
)
CI = PointTransformerConfig(
    channels=(16, 32, 64),
    neighbours=(8, 8, 8),
    encoder_blocks=(1, 1, 1),
    decoder_blocks=(1, 1, 1),
)
CONFIGS = {"ci": CI, "smoke": SMOKE, "paper": PAPER}


class BatchNormLast(nn.BatchNorm1d):
    """BatchNorm over the last axis of a (..., C) tensor (statistics over all other axes)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.reshape(-1, x.shape[-1])).reshape(x.shape)


def linear_bn_relu(c_in: int, c_out: int) -> nn.Sequential:
    """Linear (no bias: BN follows) -> BatchNorm -> ReLU, channels last."""
    return nn.Sequential(Linear(c_in, c_out, bias=False), BatchNormLast(c_out), nn.ReLU())


class PointTransformerLayer(nn.Module):
    """Vector self-attention over the k nearest neighbours (Zhao et al. Eq. 3, Fig. 4a).

    forward(xyz (B, N, 3), x (B, N, C), idx (B, N, k)) -> y (B, N, C), where ``idx`` holds
    each point's k nearest neighbours (itself included, from :func:`rcvbench.ops.knn`; one
    search per stage serves all its blocks): weights gamma(phi(x_i) - psi(x_j) + delta_ij),
    softmax over j per channel group, applied to alpha(x_j) + delta_ij.
    """

    def __init__(self, channels: int, share: int = 1):
        super().__init__()
        if channels % share:
            raise ValueError(f"channels {channels} not divisible by share {share}")
        self.share = share
        self.phi = Linear(channels, channels)  # query
        self.psi = Linear(channels, channels)  # key
        self.alpha = Linear(channels, channels)  # value
        # theta: position encoding delta, two linear layers and one ReLU (hidden width 3)
        self.delta = nn.Sequential(
            Linear(3, 3, bias=False), BatchNormLast(3), nn.ReLU(), Linear(3, channels)
        )
        # gamma: attention-weight MLP, two linear layers and one ReLU
        groups = channels // share
        self.gamma = nn.Sequential(
            Linear(channels, groups, bias=False),
            BatchNormLast(groups),
            nn.ReLU(),
            Linear(groups, groups, bias=False),  # a bias would cancel in the softmax
        )

    def forward(self, xyz: torch.Tensor, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """Eq. 3 with its linear maps moved before the (B, N, k, .) gathers, same maths as
        :meth:`forward_reference` (the layer as written):

        - gamma's first layer W is linear, so W(phi(x_i) - psi(x_j) + delta_ij) =
          (W phi)(x_i) - (W psi)(x_j) + (W theta_2)(h_ij) with h_ij theta's hidden 3-vector:
          per point, C / share wide, gathered; never C wide per neighbour;
        - delta_ij = theta_2(h_ij) enters the output as sum_j w_ij theta_2(h_ij) =
          theta_2's weight applied to sum_j w_ij h_ij, plus its bias (the weights sum to 1).

        Only alpha(x_j) is gathered C wide: the (B, N, k, C) tensors of the written layer
        (delta, the gathered keys, their sum, delta added to the values) were most of its
        memory traffic."""
        b, n, c = x.shape
        k, groups = idx.shape[-1], c // self.share
        theta_1, theta_bn, theta_relu, theta_2 = self.delta
        w_in, gamma_bn, gamma_relu, w_out = self.gamma
        hidden = theta_relu(theta_bn(theta_1(xyz[:, :, None] - gather(xyz, idx))))  # (B,N,k,3)
        w = w_in.weight  # (C / share, C), no bias
        query = linear(x, w @ self.phi.weight, w @ self.phi.bias)  # (B, N, C / share)
        key = linear(x, w @ self.psi.weight, w @ self.psi.bias)
        position = linear(hidden, w @ theta_2.weight, w @ theta_2.bias)  # (B, N, k, C / s)
        logits = w_out(gamma_relu(gamma_bn(query[:, :, None] - gather(key, idx) + position)))
        weights = torch.softmax(logits, dim=2)  # over the k neighbours, per channel group
        value = gather(self.alpha(x), idx).reshape(b, n, k, groups, self.share)
        # autocast's softmax is float32, its linears bfloat16: one dtype for the product
        # (a mixed-dtype broadcast runs torch's slow path; a no-op in float32)
        weights = weights.to(value.dtype)
        out = (weights[..., None] * value).sum(dim=2)  # (B, N, C / share, share)
        pooled = torch.einsum("bnkg,bnkt->bngt", weights, hidden)  # sum_j w_ij h_ij
        theta = theta_2.weight.reshape(groups, self.share, 3)
        out = out + torch.einsum("bngt,gst->bngs", pooled, theta)
        return out.reshape(b, n, c) + theta_2.bias

    def forward_reference(
        self, xyz: torch.Tensor, x: torch.Tensor, idx: torch.Tensor
    ) -> torch.Tensor:
        """Eq. 3 as written, vectorised over (B, N, k): the layer :meth:`forward` equals."""
        b, n, c = x.shape
        k = idx.shape[-1]
        delta = self.delta(xyz[:, :, None] - gather(xyz, idx))  # theta(p_i - p_j): (B, N, k, C)
        query, key, value = self.phi(x), self.psi(x), self.alpha(x)
        weights = self.gamma(query[:, :, None] - gather(key, idx) + delta)  # (B, N, k, C/s)
        weights = torch.softmax(weights, dim=2)  # over the k neighbours, per channel group
        value = (gather(value, idx) + delta).reshape(b, n, k, c // self.share, self.share)
        return (weights[..., None] * value).sum(dim=2).reshape(b, n, c)


class PointTransformerBlock(nn.Module):
    """Residual block around a Point Transformer layer (Zhao et al. Fig. 4a).

    Linear -> BN -> ReLU -> PointTransformerLayer -> BN -> ReLU -> Linear -> BN, plus the input,
    then ReLU. forward(xyz (B, N, 3), x (B, N, C), idx (B, N, k) kNN of xyz) -> (B, N, C).
    """

    def __init__(self, channels: int, share: int = 1):
        super().__init__()
        self.linear_in = linear_bn_relu(channels, channels)
        self.attention = PointTransformerLayer(channels, share)
        self.norm = BatchNormLast(channels)
        self.linear_out = nn.Sequential(
            Linear(channels, channels, bias=False), BatchNormLast(channels)
        )

    def forward(self, xyz: torch.Tensor, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.norm(self.attention(xyz, self.linear_in(x), idx)))
        return torch.relu(x + self.linear_out(y))


class TransitionDown(nn.Module):
    """Transition down (Zhao et al. Fig. 4b): FPS, kNN grouping, Linear+BN+ReLU, max pool.

    forward(xyz (B, N, 3), x (B, N, C_in)) -> centres (B, S, 3), (B, S, C_out) with
    S = max(1, N // stride); each centre pools [p_j - p_centre, x_j] over its k nearest points.
    """

    def __init__(self, in_channels: int, out_channels: int, neighbours: int, stride: int):
        super().__init__()
        self.neighbours, self.stride = neighbours, stride
        self.mlp = linear_bn_relu(3 + in_channels, out_channels)

    def forward(self, xyz: torch.Tensor, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n = xyz.shape[1]
        centres = gather(xyz, fps(xyz, max(1, n // self.stride), start=0))  # (B, S, 3)
        _, idx = knn(centres, xyz, min(self.neighbours, n))  # (B, S, k)
        grouped = torch.cat([gather(xyz, idx) - centres[:, :, None], gather(x, idx)], dim=-1)
        return centres, max_pool(self.mlp(grouped), dim=2)


class TransitionUp(nn.Module):
    """Transition up (Zhao et al. Fig. 4c): coarse features mapped, interpolated, plus skip.

    forward(fine_xyz (B, N, 3), fine_x (B, N, C_out), coarse_xyz (B, S, 3),
            coarse_x (B, S, C_in)) -> (B, N, C_out), by trilinear (inverse-distance 3-NN)
    interpolation of Linear+BN+ReLU(coarse_x), summed with Linear+BN+ReLU(fine_x).
    """

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.coarse = linear_bn_relu(in_channels, out_channels)
        self.skip = linear_bn_relu(out_channels, out_channels)

    def forward(self, fine_xyz, fine_x, coarse_xyz, coarse_x) -> torch.Tensor:
        up = interpolate(fine_xyz, coarse_xyz, self.coarse(coarse_x), k=3)
        return self.skip(fine_x) + up


class Bottleneck(nn.Module):
    """The MLP between encoder and decoder: each point's feature with the cloud's mean.

    As in the authors' segmentation code: x_i <- Linear+BN+ReLU([x_i, ReLU(Linear(mean_i x_i))]).
    forward(x (B, S, C)) -> (B, S, C).
    """

    def __init__(self, channels: int):
        super().__init__()
        self.global_mlp = nn.Sequential(Linear(channels, channels), nn.ReLU())
        self.mlp = linear_bn_relu(2 * channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        context = self.global_mlp(x.mean(dim=1, keepdim=True)).expand_as(x)
        return self.mlp(torch.cat([x, context], dim=-1))


class PointTransformer(nn.Module):
    """Point Transformer segmentation network (Zhao et al. Fig. 3, top).

    forward(xyz (B, N, 3) in [-1, 1], features (B, N, C_in) | None) -> (B, N, C_out)
    """

    def __init__(self, in_channels: int, out_channels: int, config: PointTransformerConfig):
        super().__init__()
        self.in_channels = in_channels
        widths, self.neighbours = config.channels, config.neighbours

        def blocks(c: int, count: int) -> nn.ModuleList:
            return nn.ModuleList(PointTransformerBlock(c, config.share) for _ in range(count))

        self.stem = linear_bn_relu(3 + in_channels, widths[0])
        self.down = nn.ModuleList(
            TransitionDown(widths[i - 1], widths[i], config.neighbours[i], config.stride)
            for i in range(1, len(widths))
        )
        self.encoder = nn.ModuleList(blocks(c, n) for c, n in zip(widths, config.encoder_blocks))
        self.bottleneck = Bottleneck(widths[-1])
        self.up = nn.ModuleList(
            TransitionUp(widths[i + 1], widths[i]) for i in reversed(range(len(widths) - 1))
        )
        self.decoder = nn.ModuleList(
            blocks(c, n) for c, n in reversed(list(zip(widths, config.decoder_blocks)))
        )
        self.head = nn.Sequential(
            linear_bn_relu(widths[0], widths[0]), Linear(widths[0], out_channels)
        )

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None = None) -> torch.Tensor:
        features = check_inputs(NAME, xyz, features, self.in_channels)
        x = self.stem(xyz if features is None else torch.cat([xyz, features], dim=-1))
        levels = []  # (xyz, kNN of xyz, x) per encoder stage, finest first
        for stage, stage_blocks in enumerate(self.encoder):
            if stage > 0:
                xyz, x = self.down[stage - 1](xyz, x)
            _, idx = knn(xyz, xyz, min(self.neighbours[stage], xyz.shape[1]))  # (B, N_s, k)
            for block in stage_blocks:
                x = block(xyz, x, idx)
            levels.append((xyz, idx, x))
        x = self.bottleneck(x)
        for block in self.decoder[0]:
            x = block(xyz, x, idx)
        for up, stage_blocks, (fine_xyz, idx, fine_x) in zip(
            self.up, self.decoder[1:], reversed(levels[:-1])
        ):
            x = up(fine_xyz, fine_x, xyz, x)
            xyz = fine_xyz
            for block in stage_blocks:
                x = block(xyz, x, idx)
        return self.head(x)


def build(in_channels: int, out_channels: int, size: str) -> PointTransformer:
    """Point Transformer at ``size`` ("ci", "smoke" or "paper"): (B, N, 3) -> (B, N, out)."""
    if size not in CONFIGS:
        raise ConfigError(
            f"model.size: {size!r} is not a point_transformer size ({', '.join(CONFIGS)})"
        )
    return PointTransformer(in_channels, out_channels, CONFIGS[size])
