"""DGCNN (Wang et al., TOG 2019), the semantic-segmentation variant, built from EdgeConv.

A dynamic graph CNN: each EdgeConv layer links every point to its k = 20 nearest
neighbours and max-pools an MLP of the edge features; the graph of every layer after the
first is rebuilt in that layer's input *feature* space (the "dynamic" graph)::

    xyz (B, N, 3) [+ features (B, N, C_in)]
      -> EdgeConv_1  graph: kNN on xyz;        input [xyz, features]    -> x1 (B, N, c)
      -> EdgeConv_2  graph: kNN on x1 features                          -> x2 (B, N, c)
      -> EdgeConv_3  graph: kNN on x2 features                          -> x3 (B, N, c)
      -> global      Linear+BN+LeakyReLU on [x1, x2, x3] to E, max over the N points
      -> head        [global, x1, x2, x3] -> Linear+BN+LeakyReLU x2, dropout, Linear
                                                                        -> (B, N, C_out)

EdgeConv (Wang et al. Eq. 7-8): x'_i = max_{j in kNN(i)} h(x_i, x_j - x_i), h an MLP on the
concatenation [x_j - x_i, x_i] (2 layers in EdgeConv_1 and _2, one in _3).

Sizes. ``"standard"`` is the published segmentation width (EdgeConv widths 64, E = 1024,
head 512 -> 256): ~0.98M parameters. The paper reports 10.2M for its DGCNN, so
``"paper"`` is a widened variant, every width x3.25 (EdgeConv 208, E = 3328, head
1664 -> 832): ~10.3M. ``"ci"`` and ``"smoke"`` are narrower; all sizes use k = 20.

Adaptation to small N (documented choice): k is ``min(20, N)``, so any N >= 1 works. There
is no sampling, so the output is equivariant to every permutation of the points (up to
ties between equal distances).

Memory: the feature-space kNN is brute force, computed in blocks of query rows
(:func:`knn_features`), so the (N, N) distance matrix of N = 2^15 points is never held at
once. The first Linear of each EdgeConv is split as W [x_j - x_i, x_i] = W_d x_j + (W_c -
W_d) x_i and applied per point before gathering, which never forms the (B, N, k, 2C) edge
tensor (:meth:`EdgeConv.forward`; :meth:`EdgeConv.forward_reference` builds it, for tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from rcvbench.backends._inputs import check_inputs
from rcvbench.errors import ConfigError
from rcvbench.ops import gather, knn, max_pool
from rcvbench.ops.dense import Linear, linear

NAME = "dgcnn"
NEGATIVE_SLOPE = 0.2  # LeakyReLU slope of the authors' code


@dataclass(frozen=True)
class DGCNNConfig:
    """Widths of the three EdgeConv MLPs, the global feature E and the head."""

    edge: tuple[tuple[int, ...], ...]
    embedding: int
    head: tuple[int, ...]
    neighbours: int = 20
    dropout: float = 0.5


STANDARD = DGCNNConfig(edge=((64, 64), (64, 64), (64,)), embedding=1024, head=(512, 256))
PAPER = DGCNNConfig(edge=((208, 208), (208, 208), (208,)), embedding=3328, head=(1664, 832))
SMOKE = DGCNNConfig(edge=((32, 32), (32, 32), (32,)), embedding=512, head=(256, 128))
CI = DGCNNConfig(edge=((16, 16), (16, 16), (16,)), embedding=64, head=(32, 32))
CONFIGS = {"ci": CI, "smoke": SMOKE, "paper": PAPER, "standard": STANDARD}
KNN_BLOCK_ELEMS = 2**24  # distances held at once by knn_features (64 MB in float32)


@torch.no_grad()
def knn_features(x: torch.Tensor, k: int, block_elems: int = KNN_BLOCK_ELEMS) -> torch.Tensor:
    """The k nearest points of every point in feature space (itself included, as in DGCNN).

    x: (B, N, C) -> idx: (B, N, k) long, nearest first. Brute force by the expansion
    -2 x_i.x_j + |x_j|^2 (|x_i|^2 does not change the ranking) after centring the features,
    over blocks of query rows so that at most ``block_elems`` distances exist at once.
    No gradient (the graph is a constant of each forward pass, as in DGCNN).
    ``rcvbench.ops.knn`` serves the 3-D first layer; this one takes any C.
    """
    b, n, _ = x.shape
    x = (x - x.mean(dim=1, keepdim=True)).float()
    norms = (x * x).sum(-1)  # (B, N)
    rows = max(1, block_elems // max(1, b * n))
    blocks = []
    for start in range(0, n, rows):
        query = x[:, start : start + rows]
        dist = torch.baddbmm(norms[:, None], query, x.transpose(1, 2), alpha=-2.0)
        blocks.append(dist.topk(k, dim=-1, largest=False, sorted=True).indices)
    return torch.cat(blocks, dim=1)


def knn_features_reference(x: torch.Tensor, k: int) -> torch.Tensor:
    """Oracle for :func:`knn_features`: full pairwise distances by direct differences."""
    dist = ((x[:, :, None] - x[:, None]) ** 2).sum(-1)  # (B, N, N)
    return dist.topk(k, dim=-1, largest=False, sorted=True).indices


class BatchNormLast(nn.BatchNorm1d):
    """BatchNorm over the last axis of a (..., C) tensor (statistics over all other axes)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.reshape(-1, x.shape[-1])).reshape(x.shape)


def linear_bn_lrelu(c_in: int, c_out: int) -> nn.Sequential:
    """Linear (no bias: BN follows) -> BatchNorm -> LeakyReLU(0.2), channels last."""
    return nn.Sequential(
        Linear(c_in, c_out, bias=False), BatchNormLast(c_out), nn.LeakyReLU(NEGATIVE_SLOPE)
    )


class EdgeConv(nn.Module):
    """EdgeConv (Wang et al. Sec. 3.1): max over the k edges of an MLP on [x_j - x_i, x_i].

    forward(x (B, N, C), idx (B, N, k)) -> (B, N, widths[-1]), ``idx`` the graph: each
    point's k neighbours. The MLP is Linear+BN+LeakyReLU per width.
    """

    def __init__(self, in_channels: int, widths: tuple[int, ...]):
        super().__init__()
        self.in_channels = in_channels
        self.first = Linear(2 * in_channels, widths[0], bias=False)  # on [x_j - x_i, x_i]
        self.first_norm = BatchNormLast(widths[0])
        self.rest = nn.Sequential(*(linear_bn_lrelu(a, b) for a, b in zip(widths[:-1], widths[1:])))
        self.activation = nn.LeakyReLU(NEGATIVE_SLOPE)

    def forward(self, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        # W [x_j - x_i, x_i] = W_d x_j + (W_c - W_d) x_i: project per point, then gather.
        w_diff, w_centre = self.first.weight.split(self.in_channels, dim=1)
        neighbour = linear(x, w_diff)  # (B, N, c)
        centre = linear(x, w_centre - w_diff)  # (B, N, c)
        h = gather(neighbour, idx) + centre[:, :, None]  # (B, N, k, c)
        h = self.rest(self.activation(self.first_norm(h)))
        return max_pool(h, dim=2)

    def forward_reference(self, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """The same, building the edge features [x_j - x_i, x_i] (B, N, k, 2C) explicitly."""
        neighbours = gather(x, idx)
        centre = x[:, :, None].expand_as(neighbours)
        h = self.first(torch.cat([neighbours - centre, centre], dim=-1))
        h = self.rest(self.activation(self.first_norm(h)))
        return h.amax(dim=2)


class DGCNN(nn.Module):
    """DGCNN segmentation network (Wang et al. Fig. 3, bottom branch).

    forward(xyz (B, N, 3) in [-1, 1], features (B, N, C_in) | None) -> (B, N, C_out)
    """

    def __init__(self, in_channels: int, out_channels: int, config: DGCNNConfig):
        super().__init__()
        self.in_channels = in_channels
        self.neighbours = config.neighbours
        channels = 3 + in_channels
        self.edge_convs = nn.ModuleList()
        for widths in config.edge:
            self.edge_convs.append(EdgeConv(channels, widths))
            channels = widths[-1]
        local = sum(widths[-1] for widths in config.edge)
        self.embedding = linear_bn_lrelu(local, config.embedding)
        head: list[nn.Module] = []
        c_in = config.embedding + local
        for width in config.head:
            head.append(linear_bn_lrelu(c_in, width))
            c_in = width
        head += [nn.Dropout(config.dropout), Linear(c_in, out_channels)]
        self.head = nn.Sequential(*head)

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None = None) -> torch.Tensor:
        features = check_inputs(NAME, xyz, features, self.in_channels)
        k = min(self.neighbours, xyz.shape[1])
        x = xyz if features is None else torch.cat([xyz, features], dim=-1)
        local = []
        for layer, edge_conv in enumerate(self.edge_convs):
            # The first graph is spatial (kNN on xyz); later ones live in feature space.
            idx = knn(xyz, xyz, k)[1] if layer == 0 else knn_features(x, k)
            x = edge_conv(x, idx)
            local.append(x)
        local = torch.cat(local, dim=-1)  # (B, N, sum of EdgeConv widths)
        pooled = max_pool(self.embedding(local), dim=1).unsqueeze(1)  # (B, 1, E)
        return self.head(torch.cat([pooled.expand(-1, local.shape[1], -1), local], dim=-1))


def build(in_channels: int, out_channels: int, size: str) -> DGCNN:
    """DGCNN at ``size`` ("ci", "smoke", "paper" = widened to ~10.3M, or "standard" = the
    published ~1M width): (B, N, 3) -> (B, N, out)."""
    if size not in CONFIGS:
        raise ConfigError(f"model.size: {size!r} is not a dgcnn size ({', '.join(CONFIGS)})")
    return DGCNN(in_channels, out_channels, CONFIGS[size])
