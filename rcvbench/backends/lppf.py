"""L-PPF and L-FPFH backends: learnable classical descriptors on FPS + kNN neighbourhoods.

The supplement ("Best 3D Feature Extractor", 5) L-PPF & L-FPFH) stacks hybrid blocks. Each
block samples M cluster centres ``P^c`` by farthest point sampling from the previous block's
centres (the first block from the input points), takes the k nearest points ``P^k`` of each
centre, computes a classical descriptor per neighbour (f = 4 for PPF, f = 33 for FPFH),
flattens it to a k*f vector and applies a 1-D convolution with kernel size f (stride f: one
output column per neighbour). A decoder interpolates the block features back to every input
point with skip connections (PointNet++ feature propagation), then a per-point head::

    xyz (B, N, 3) [+ features]   normals: PCA on kNN (ops.estimate_normals), facing -z
      -> DescriptorBlock_1 .. _L   centres N/4, N/16, ...: descriptor branch (Conv1d kernel f,
                                   shared layer, max over k) + neighbour branch (shared MLP
                                   on centre-relative xyz and neighbour features, max over
                                   k), fused by a shared layer (shared = 1x1 conv + BN + ReLU)
      -> FP_L .. FP_1              3-NN inverse-distance interpolation + skip, shared MLP
      -> head                      linear layer to C_out                   -> (B, N, C_out)

What we decided where the paper is silent:

- **Descriptors.** PPF (Drost et al.) of each (centre, neighbour) pair: (|d|, angle(n_c, d),
  angle(n_k, d), angle(n_c, n_k)), with |d| divided by the block's neighbourhood radius (the
  median distance from a centre to its k-th neighbour, per cloud) so it is scale free.
  FPFH: the 33-bin histogram (``ops.fpfh``, Open3D's definition) of each neighbour, computed
  on the block's input points with search radius = that neighbourhood radius and
  ``max_nn = k``, divided by 100 (each of its three sub-histograms sums to 100).
- **Neighbourhoods.** k nearest, with no distance cap: the supplement's "within a range d" is
  the neighbourhood radius above, used to scale, not to drop points, so every centre has k.
- **Normals.** Backends see normalised points; the camera's position is unknown there, but it
  looks along +z and normalisation does not rotate, so normals are oriented towards a far
  viewpoint on -z (``(0, 0, -1e3)``, an orthographic camera). Estimated once on the input
  points and gathered for the centres.
- **Small N.** Each block keeps ``max(1, n_in // 4)`` centres and ``min(k, n_in)``
  neighbours; interpolation uses ``min(3, M)`` neighbours; with fewer than 3 points the
  normals are (0, 0, -1). Any N >= 1 works.
- **Order.** FPS starts at the point farthest from the cloud's centroid (not index 0), so for
  points in general position (no distance ties) the eval-mode output is equivariant to any
  permutation of the input points.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from rcvbench.backends._inputs import check_inputs
from rcvbench.errors import ConfigError
from rcvbench.ops import (
    estimate_normals,
    fpfh,
    fps,
    gather,
    interpolate,
    knn,
    max_pool,
    ppf,
)
from rcvbench.ops.dense import Linear, linear

DESCRIPTOR_DIMS = {"ppf": 4, "fpfh": 33}
VIEWPOINT = (0.0, 0.0, -1e3)  # far on -z: "towards the camera" in normalised coordinates
NORMAL_K = 16  # neighbours for the PCA normals


@dataclass(frozen=True)
class BlockSpec:
    """One hybrid block: centres = input points // ratio, k neighbours, channel widths."""

    k: int
    descriptor: int  # channels of the kernel-f Conv1d on the flattened descriptor
    mlp: tuple[int, ...]  # shared MLP on (relative xyz, neighbour features)
    out: int  # fused block output channels
    ratio: int = 4


@dataclass(frozen=True)
class LppfSize:
    blocks: tuple[BlockSpec, ...]
    decoder: tuple[tuple[int, ...], ...]  # FP widths, coarsest level first (len == blocks)


SIZES: dict[str, LppfSize] = {
    "ci": LppfSize(
        blocks=(BlockSpec(16, 16, (16,), 32), BlockSpec(16, 32, (32,), 64)),
        decoder=((32,), (32,)),
    ),
    "smoke": LppfSize(
        blocks=(
            BlockSpec(16, 32, (32, 32), 64),
            BlockSpec(16, 64, (64, 64), 128),
            BlockSpec(16, 128, (128, 128), 256),
        ),
        decoder=((128,), (64,), (64,)),
    ),
    # 9.7M (L-PPF) and 9.8M (L-FPFH) in the paper (Tab. convergenceTrainableParam).
    "paper": LppfSize(
        blocks=(
            BlockSpec(32, 128, (64, 64, 128), 128),
            BlockSpec(32, 256, (128, 128, 256), 256),
            BlockSpec(32, 512, (256, 384, 512), 512),
            BlockSpec(16, 1024, (512, 768, 1024), 1024),
        ),
        decoder=((1024, 1024), (512, 256), (256, 128), (128, 128)),
    ),
}


class SharedMLP(nn.Module):
    """Linear -> BatchNorm -> ReLU per consecutive width pair, shared over all leading dims.

    x: (..., widths[0]) -> (..., widths[-1]). The same as 1x1 convolutions, channels last
    (BatchNorm over every row), which is much faster on CPU than Conv1d/Conv2d layouts.
    """

    def __init__(self, widths: list[int]):
        super().__init__()
        self.layers = nn.ModuleList(
            Linear(a, b, bias=False) for a, b in zip(widths[:-1], widths[1:])
        )
        self.norms = nn.ModuleList(nn.BatchNorm1d(b) for b in widths[1:])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape[:-1]
        x = x.reshape(-1, x.shape[-1])
        for layer, norm in zip(self.layers, self.norms):
            x = torch.relu(norm(layer(x)))
        return x.reshape(*shape, x.shape[-1])


def _farthest_from_centroid_fps(xyz: torch.Tensor, n_samples: int) -> torch.Tensor:
    """FPS per cloud, started at the point farthest from the centroid. xyz: (B, N, 3) -> (B, S)."""
    starts = ((xyz - xyz.mean(1, keepdim=True)) ** 2).sum(-1).argmax(1)
    return torch.cat(
        [fps(xyz[i : i + 1], n_samples, start=int(s)) for i, s in enumerate(starts)], dim=0
    )


def point_normals(xyz: torch.Tensor) -> torch.Tensor:
    """Unit normals (B, N, 3) facing -z (see the module docstring); (0, 0, -1) for N < 3."""
    b, n, _ = xyz.shape
    if n < 3:
        return xyz.new_tensor([0.0, 0.0, -1.0]).expand(b, n, 3).contiguous()
    with torch.no_grad():
        return estimate_normals(xyz.detach(), k=min(NORMAL_K, n), viewpoint=VIEWPOINT)


class DescriptorBlock(nn.Module):
    """One hybrid block of L-PPF / L-FPFH.

    forward(xyz: (B, N, 3), normals: (B, N, 3), features: (B, N, C_in) | None) ->
    (centre_xyz (B, M, 3), centre_normals (B, M, 3), centre_features (B, M, out)).
    """

    def __init__(self, in_channels: int, spec: BlockSpec, descriptor: str):
        super().__init__()
        self.spec, self.descriptor = spec, descriptor
        f = DESCRIPTOR_DIMS[descriptor]
        # The k*f descriptor vector, one input channel, kernel f / stride f: one output column
        # per neighbour, the same learnable weights for every neighbour.
        self.descriptor_conv = nn.Conv1d(1, spec.descriptor, kernel_size=f, stride=f, bias=False)
        self.descriptor_norm = nn.BatchNorm1d(spec.descriptor)
        self.descriptor_mlp = SharedMLP([spec.descriptor, spec.descriptor])
        self.neighbour_mlp = SharedMLP([3 + in_channels, *spec.mlp])
        self.fuse = SharedMLP([spec.descriptor + spec.mlp[-1], spec.out])

    def descriptor_features(self, desc: torch.Tensor) -> torch.Tensor:
        """The kernel-f Conv1d on the flattened descriptor, then BN, ReLU, a shared layer and a
        max over the k neighbours: desc (B, M, k, f) -> (B, M, D).

        The Conv1d is applied as the matrix product it equals (its (D, 1, f) weight as a
        (D, f) matrix on each neighbour's f values): the same numbers as
        ``conv1d(desc.reshape(B*M, 1, k*f), stride=f)``, without Conv1d's slow CPU path for
        one input channel and B*M rows (see ``descriptor_features_reference``).
        """
        b, m, k, f = desc.shape
        weight = self.descriptor_conv.weight.reshape(-1, f)  # (D, f)
        x = linear(desc, weight).reshape(b * m * k, -1)
        x = torch.relu(self.descriptor_norm(x)).reshape(b, m, k, -1)
        return max_pool(self.descriptor_mlp(x), dim=2)

    def descriptor_features_reference(self, desc: torch.Tensor) -> torch.Tensor:
        """The supplement's form, literally: Conv1d(kernel f, stride f) on (B*M, 1, k*f)."""
        b, m, k, f = desc.shape
        x = self.descriptor_conv(desc.reshape(b * m, 1, k * f))  # (B*M, D, k)
        x = x.transpose(1, 2).reshape(b * m * k, -1)
        x = torch.relu(self.descriptor_norm(x)).reshape(b, m, k, -1)
        return self.descriptor_mlp(x).amax(dim=2)

    def forward(self, xyz: torch.Tensor, normals: torch.Tensor, features: torch.Tensor | None):
        b, n, _ = xyz.shape
        m, k = max(1, n // self.spec.ratio), min(self.spec.k, n)
        with torch.no_grad():
            centre_idx = _farthest_from_centroid_fps(xyz.detach(), m)  # (B, M)
            dist2, nb_idx = knn(gather(xyz, centre_idx).detach(), xyz.detach(), k)  # (B, M, k)
            # Neighbourhood radius per cloud: median distance to the k-th neighbour.
            radius = dist2[..., -1].clamp_min(0).sqrt().flatten(1).median(1).values
            radius = radius.clamp_min(1e-6)  # (B,)
        centre_xyz, centre_normals = gather(xyz, centre_idx), gather(normals, centre_idx)
        nb_xyz = gather(xyz, nb_idx)  # (B, M, k, 3)
        desc = self._descriptor(xyz, normals, centre_xyz, centre_normals, nb_xyz, nb_idx, radius)
        desc = self.descriptor_features(desc)  # (B, M, D)

        rel = (nb_xyz - centre_xyz[:, :, None]) / radius[:, None, None, None]
        grouped = rel if features is None else torch.cat([rel, gather(features, nb_idx)], -1)
        local = max_pool(self.neighbour_mlp(grouped), dim=2)  # (B, M, C)
        fused = self.fuse(torch.cat([desc, local], dim=-1))  # (B, M, out)
        return centre_xyz, centre_normals, fused

    def _descriptor(self, xyz, normals, centre_xyz, centre_normals, nb_xyz, nb_idx, radius):
        """(B, M, k, f): PPF of (centre, neighbour) pairs or FPFH of each neighbour."""
        with torch.no_grad():
            if self.descriptor == "ppf":
                k = nb_xyz.shape[2]
                p1 = centre_xyz[:, :, None].expand(-1, -1, k, -1)
                n1 = centre_normals[:, :, None].expand(-1, -1, k, -1)
                d = ppf(p1.detach(), n1, nb_xyz.detach(), gather(normals, nb_idx))
                return torch.cat([d[..., :1] / radius[:, None, None, None], d[..., 1:]], -1)
            k = nb_idx.shape[-1]
            hist = [
                fpfh(xyz[i : i + 1].detach(), normals[i : i + 1], float(radius[i]), k)
                for i in range(xyz.shape[0])
            ]
            hist = torch.cat(hist)  # (B, N, 33)
            return gather(hist / 100.0, nb_idx)


class FeaturePropagation(nn.Module):
    """Interpolate coarse features to finer points, concatenate the skip, shared MLP."""

    def __init__(self, in_channels: int, widths: tuple[int, ...]):
        super().__init__()
        self.mlp = SharedMLP([in_channels, *widths])

    def forward(self, fine_xyz, coarse_xyz, coarse_features, skip) -> torch.Tensor:
        up = interpolate(fine_xyz, coarse_xyz, coarse_features, k=min(3, coarse_xyz.shape[1]))
        x = up if skip is None else torch.cat([up, skip], dim=-1)
        return self.mlp(x)


class LearnedDescriptorNet(nn.Module):
    """L-PPF (``descriptor="ppf"``) or L-FPFH (``"fpfh"``).

    forward(xyz: (B, N, 3), features: (B, N, C_in) | None) -> (B, N, C_out).
    """

    def __init__(self, in_channels: int, out_channels: int, cfg: LppfSize, descriptor: str):
        super().__init__()
        self.name = "l" + descriptor
        self.in_channels, self.out_channels = in_channels, out_channels
        level_channels = [3 + in_channels]  # level 0: normals + input features
        self.blocks = nn.ModuleList()
        for spec in cfg.blocks:
            self.blocks.append(DescriptorBlock(level_channels[-1], spec, descriptor))
            level_channels.append(spec.out)
        self.decoder = nn.ModuleList()
        coarse = level_channels[-1]
        for level, widths in zip(range(len(cfg.blocks) - 1, -1, -1), cfg.decoder):
            skip = level_channels[level] + (3 if level == 0 else 0)  # + xyz at the points
            self.decoder.append(FeaturePropagation(coarse + skip, widths))
            coarse = widths[-1]
        self.head = Linear(coarse, out_channels)

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None = None) -> torch.Tensor:
        check_inputs(self.name, xyz, features, self.in_channels)
        normals = point_normals(xyz)
        point_features = normals if features is None else torch.cat([normals, features], -1)
        levels = [(xyz, point_features)]
        level_normals = normals
        for block in self.blocks:
            prev_xyz, prev_features = levels[-1]
            centre_xyz, level_normals, centre_features = block(
                prev_xyz, level_normals, prev_features
            )
            levels.append((centre_xyz, centre_features))
        x = levels[-1][1]
        for fp, level in zip(self.decoder, range(len(self.blocks) - 1, -1, -1)):
            fine_xyz, skip = levels[level]
            if level == 0:
                skip = torch.cat([xyz, skip], dim=-1)
            x = fp(fine_xyz, levels[level + 1][0], x, skip)
        return self.head(x)


def build(
    in_channels: int, out_channels: int, size: str = "paper", descriptor: str = "ppf"
) -> LearnedDescriptorNet:
    """L-PPF / L-FPFH mapping (B, N, 3) [+ (B, N, in_channels)] to (B, N, out_channels)."""
    name = "l" + str(descriptor)
    if descriptor not in DESCRIPTOR_DIMS:
        raise ConfigError(f"{name}: unknown descriptor {descriptor!r} (expected ppf or fpfh)")
    if size not in SIZES:
        raise ConfigError(
            f"model.size: unknown size {size!r} for backend {name!r} "
            f"(expected one of {', '.join(SIZES)})"
        )
    if in_channels < 0 or out_channels < 1:
        raise ConfigError(
            f"{name}: in_channels = {in_channels} must be >= 0 and "
            f"out_channels = {out_channels} >= 1"
        )
    return LearnedDescriptorNet(in_channels, out_channels, SIZES[size], descriptor)
