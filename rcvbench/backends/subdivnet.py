"""SubdivNet backend: mesh convolutions on a triangulation of the depth points.

The supplement ("Best 3D Feature Extractor", Eq. subdivnet) convolves each triangle ``e``
with its three edge neighbours ``e_0, e_1, e_2``::

    Conv(e) = w0 e + w1 sum_i e_i + w2 sum_i |e_{i+1} - e_i| + w3 sum_i |e - e_i|

SubdivNet's own models are Jittor-only and need remeshed, subdivision-connected input, so this
is a PyTorch port on our own triangulation. What we decided where the paper is silent:

- **Mesh.** Backends see only normalised points ``xyz: (B, N, 3)``. Normalisation neither
  rotates nor projects and the camera looks along +z, so a Delaunay triangulation of the
  points' (x, y) coordinates is an orthographic image-plane triangulation of the 2.5-D depth
  surface (``ops.triangulate_delaunay``). Its faces across depth discontinuities are long;
  the face features below let the network see that.
- **Face features** (11 + C_in channels): centroid (3), unit normal turned towards the camera
  (n_z <= 0) (3), sqrt(2 area) and longest edge, both divided by the cloud's median edge
  length so they are scale free (2), sorted interior angles (3), and the mean of the three
  vertices' input features (C_in).
- **Boundary.** A face without a neighbour across an edge uses itself there (replicate
  padding): the difference terms vanish and the sum term counts the centre.
- **Ring order.** With K = 3 we sum ``|e_{i+1} - e_i|`` cyclically (i + 1 taken mod 3, as in
  SubdivNet's code); the supplement's upper bound K - 2 drops the wrap-around pair, which
  would make the kernel depend on which neighbour a triangulation lists first.
  ``MeshConv(wrap=False)`` gives the printed form.
- **Pooling.** A Delaunay mesh has no subdivision connectivity, so each coarser level keeps a
  quarter of the previous level's vertices (farthest point sampling), re-triangulates them
  by Delaunay in (x, y) (about a quarter of the faces: the 1 -> 4 ratio of subdivision), and
  max-pools each new face from the ``pool_k`` finer faces nearest to its centroid. Unpooling
  interpolates the coarse faces back by inverse squared distance over the 3 nearest coarse
  centroids (3-D) and concatenates the finer level's encoder features (a U-Net).
- **Back to points.** A point takes the mean of its incident faces' features (a point in no
  face, e.g. a duplicate in (x, y), takes its nearest face's), concatenated with its own
  coordinates and input features, then a per-point head.
- **Small or degenerate clouds.** Fewer than 3 points, or points collinear in (x, y), have no
  triangulation: each point becomes a degenerate face of its own (no neighbours), so the
  network reduces to a per-point MLP. A coarser level that cannot be triangulated (fewer
  than 3 vertices, collinear) repeats the finer level (identity pooling).
- **Determinism and order.** FPS starts at the vertex farthest from the cloud's centroid, not
  at index 0, so for points in general position (no ties, no four co-circular points in
  (x, y)) the mesh hierarchy, and hence the eval-mode output, is equivariant to any
  permutation of the input points (up to float round-off).

The mesh hierarchy depends only on coordinates and carries no gradient; it is built per
cloud (clouds in a batch have different face counts) and the batch is then run as one
disjoint-union mesh, so BatchNorm sees every face of the batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from rcvbench.backends._inputs import check_inputs
from rcvbench.errors import ConfigError, InputError
from rcvbench.ops import face_adjacency, fps, knn, max_pool, triangulate_delaunay
from rcvbench.ops.dense import Linear

FACE_FEATURES = 11  # centroid 3, normal 3, sqrt(2 area), longest edge, 3 sorted angles


@dataclass(frozen=True)
class SubdivNetSize:
    """Widths of the U-Net: ``widths[l]`` channels at mesh level l (level 0 = full mesh)."""

    widths: tuple[int, ...]
    convs_per_level: int  # MeshConv blocks per level, in the encoder and in the decoder
    head: int  # width of the per-point head's hidden layer
    pool_k: int = 4  # finer faces max-pooled into each coarser face (1 -> 4 as subdivision)
    vertex_ratio: int = 4  # each coarser level keeps 1 / vertex_ratio of the vertices


SIZES: dict[str, SubdivNetSize] = {
    "ci": SubdivNetSize(widths=(16, 32, 64), convs_per_level=1, head=16),
    "smoke": SubdivNetSize(widths=(32, 64, 128, 256), convs_per_level=2, head=32),
    # 5.8M in the paper (Tab. convergenceTrainableParam).
    "paper": SubdivNetSize(widths=(64, 128, 256, 336, 512), convs_per_level=2, head=128),
}


# --- the mesh convolution (Eq. subdivnet) -----------------------------------------------------


def rows(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``x[index]`` for x: (F, C) and a long index of any shape -> (*index.shape, C), by
    index_select: the same values, and a backward (index_add) several times faster on CPU
    than advanced indexing's (index_put with accumulation)."""
    return x.index_select(0, index.reshape(-1)).reshape(*index.shape, x.shape[-1])


class MeshConv(nn.Module):
    """Eq. subdivnet over a face and its 3 edge neighbours, each w_j a linear map on channels.

    x: (F, C_in) face features, adjacency: (F, 3) long neighbour indices (a boundary edge
    points at the face itself). Returns (F, C_out). ``wrap`` closes the ring in the
    neighbour-difference term (see the module docstring).
    """

    def __init__(self, in_channels: int, out_channels: int, wrap: bool = True, bias: bool = True):
        super().__init__()
        self.wrap = wrap
        # One linear layer on [e, sum e_i, sum |e_{i+1}-e_i|, sum |e-e_i|] is w0..w3 side by side.
        self.linear = Linear(4 * in_channels, out_channels, bias=bias)

    def forward(self, x: torch.Tensor, adjacency: torch.Tensor) -> torch.Tensor:
        neighbours = rows(x, adjacency)  # (F, 3, C)
        if self.wrap:
            ring = (neighbours.roll(-1, dims=1) - neighbours).abs().sum(1)
        else:
            ring = (neighbours[:, 1:] - neighbours[:, :-1]).abs().sum(1)
        centre = (x[:, None] - neighbours).abs().sum(1)
        return self.linear(torch.cat([x, neighbours.sum(1), ring, centre], dim=-1))


def mesh_conv_reference(conv: MeshConv, x: torch.Tensor, adjacency: torch.Tensor) -> torch.Tensor:
    """Eq. subdivnet face by face with the four weight blocks applied separately (test oracle)."""
    c = x.shape[1]
    w = [conv.linear.weight[:, j * c : (j + 1) * c] for j in range(4)]
    rows = []
    for f in range(x.shape[0]):
        e = x[f]
        nb = [x[int(i)] for i in adjacency[f]]
        pairs = [(0, 1), (1, 2), (2, 0)] if conv.wrap else [(0, 1), (1, 2)]
        out = w[0] @ e + w[1] @ sum(nb) + w[2] @ sum((nb[j] - nb[i]).abs() for i, j in pairs)
        out = out + w[3] @ sum((e - n).abs() for n in nb)
        if conv.linear.bias is not None:
            out = out + conv.linear.bias
        rows.append(out)
    return torch.stack(rows)


class MeshConvBlock(nn.Module):
    """MeshConv -> BatchNorm -> ReLU on (F, C) face features."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.conv = MeshConv(in_channels, out_channels, bias=False)  # BN supplies the bias
        self.norm = nn.BatchNorm1d(out_channels)

    def forward(self, x: torch.Tensor, adjacency: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.norm(self.conv(x, adjacency)))


# --- the mesh hierarchy (coordinates only, no gradient) --------------------------------------


@dataclass
class MeshLevel:
    """One level of the hierarchy, all clouds of the batch stacked (disjoint union).

    adjacency: (F, 3) long into this level's faces (boundary -> the face itself).
    centroids: (F, 3). pool_index: (F, k) into the finer level's faces (None at level 0).
    unpool_index, unpool_weight: (F_finer, 3) coarse faces and weights per finer face.
    """

    adjacency: torch.Tensor
    centroids: torch.Tensor
    pool_index: torch.Tensor | None = None
    unpool_index: torch.Tensor | None = None
    unpool_weight: torch.Tensor | None = None


@dataclass
class MeshHierarchy:
    """faces: (F0, 3) long into the flattened points (B*N); levels[0] is the full mesh.

    face_scale: (F0, 1), the median edge length of each face's cloud (lengths are divided by
    it, per cloud, so a cloud's features do not depend on the rest of its batch).

    The face -> point map is ``point_features[point_index] += face_features[face_index] *
    weight``: a point averages its incident faces.
    """

    faces: torch.Tensor
    face_scale: torch.Tensor
    levels: list[MeshLevel]
    point_index: torch.Tensor
    face_index: torch.Tensor
    weight: torch.Tensor


def _triangulate(uv: torch.Tensor) -> torch.Tensor | None:
    """Delaunay faces (F, 3) of ``uv: (V, 2)``, or None where there is no triangle (V < 3 or
    the points are collinear)."""
    if uv.shape[0] < 3:
        return None
    centred = (uv - uv.mean(0)).double()
    s = torch.linalg.svdvals(centred)
    if s[1] <= 1e-9 * max(float(s[0]), 1e-30):
        return None
    try:
        faces = triangulate_delaunay(uv)
    except InputError:  # Qhull found the points degenerate after all
        return None
    return faces if faces.shape[0] > 0 else None


def _adjacency_or_self(faces: torch.Tensor) -> torch.Tensor:
    """(F, 3) neighbour faces with each boundary (-1) replaced by the face itself."""
    adj = face_adjacency(faces)
    own = torch.arange(faces.shape[0])[:, None].expand_as(adj)
    return torch.where(adj < 0, own, adj)


def _farthest_from_centroid(points: torch.Tensor) -> int:
    """Index of the point farthest from the centroid: an FPS start that ignores point order."""
    return int(((points - points.mean(0)) ** 2).sum(-1).argmax())


def _interpolation(query: torch.Tensor, ref: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """3-NN inverse-squared-distance weights of ``ref: (R, 3)`` at ``query: (Q, 3)``.

    Returns index (Q, 3), weight (Q, 3); with R < 3 the missing columns carry weight 0.
    """
    k = min(3, ref.shape[0])
    dist2, idx = knn(query[None], ref[None], k)
    w = 1.0 / (dist2[0] + 1e-8)
    w = w / w.sum(-1, keepdim=True)
    idx = idx[0]
    if k < 3:
        pad = 3 - k
        idx = torch.cat([idx, idx[:, :1].expand(-1, pad)], dim=1)
        w = torch.cat([w, w.new_zeros(w.shape[0], pad)], dim=1)
    return idx, w


def _cloud_hierarchy(points: torch.Tensor, n_levels: int, cfg: SubdivNetSize) -> dict:
    """The hierarchy of one cloud ``points: (N, 3)`` (CPU); indices local to the cloud."""
    faces = _triangulate(points[:, :2])
    if faces is None:  # no triangle: one degenerate face per point, no neighbours
        faces = torch.arange(points.shape[0])[:, None].expand(-1, 3).contiguous()
        adjacency = torch.arange(points.shape[0])[:, None].expand(-1, 3).contiguous()
        scale = 1.0
    else:
        adjacency = _adjacency_or_self(faces)
        corners = points[faces]
        scale = float((corners.roll(-1, dims=1) - corners).norm(dim=-1).median())
    centroids = points[faces].mean(1)
    levels = [dict(adjacency=adjacency, centroids=centroids)]
    vertices = points
    for _ in range(1, n_levels):
        prev = levels[-1]
        n_keep = min(vertices.shape[0], max(3, vertices.shape[0] // cfg.vertex_ratio))
        coarse = None
        if vertices.shape[0] >= 3:
            start = _farthest_from_centroid(vertices)
            keep = fps(vertices[None], n_keep, start=start)[0]
            tri = _triangulate(vertices[keep][:, :2])
            if tri is not None:
                coarse = (vertices[keep], tri)
        if coarse is None:  # identity pooling: repeat the finer level
            n_faces = prev["centroids"].shape[0]
            own = torch.arange(n_faces)[:, None]
            levels.append(
                dict(
                    adjacency=prev["adjacency"],
                    centroids=prev["centroids"],
                    pool_index=own.expand(-1, cfg.pool_k).contiguous(),
                    unpool_index=own.expand(-1, 3).contiguous(),
                    unpool_weight=torch.tensor([1.0, 0.0, 0.0]).expand(n_faces, -1).contiguous(),
                )
            )
            continue
        vertices, tri = coarse
        cents = vertices[tri].mean(1)
        k = min(cfg.pool_k, prev["centroids"].shape[0])
        _, pool_index = knn(cents[None], prev["centroids"][None], k)
        # Every cloud of a batch pools pool_k faces (stacked into one mesh): with fewer finer
        # faces, repeat the nearest one, which leaves the max-pool as it is.
        pool_index = torch.cat([pool_index, pool_index[..., :1].expand(-1, -1, cfg.pool_k - k)], -1)
        unpool_index, unpool_weight = _interpolation(prev["centroids"], cents)
        levels.append(
            dict(
                adjacency=_adjacency_or_self(tri),
                centroids=cents,
                pool_index=pool_index[0],
                unpool_index=unpool_index,
                unpool_weight=unpool_weight,
            )
        )
    return dict(faces=faces, levels=levels, scale=max(scale, 1e-12))


@torch.no_grad()
def build_hierarchy(xyz: torch.Tensor, n_levels: int, cfg: SubdivNetSize) -> MeshHierarchy:
    """The mesh hierarchy of a batch ``xyz: (B, N, 3)``, on ``xyz``'s device."""
    b, n, _ = xyz.shape
    pts = xyz.detach().to("cpu", torch.float32)
    clouds = [_cloud_hierarchy(pts[i], n_levels, cfg) for i in range(b)]

    # Stack the clouds into one disjoint-union mesh: shift every index by its cloud's offset.
    faces = torch.cat([c["faces"] + i * n for i, c in enumerate(clouds)])
    face_scale = torch.cat([torch.full((len(c["faces"]), 1), c["scale"]) for c in clouds])
    levels = []
    for lvl in range(n_levels):
        own = [c["levels"][lvl] for c in clouds]
        counts = [d["centroids"].shape[0] for d in own]
        offsets = [sum(counts[:i]) for i in range(b)]
        level = MeshLevel(
            adjacency=torch.cat([d["adjacency"] + o for d, o in zip(own, offsets)]),
            centroids=torch.cat([d["centroids"] for d in own]),
        )
        if lvl > 0:
            finer = [c["levels"][lvl - 1]["centroids"].shape[0] for c in clouds]
            finer_offsets = [sum(finer[:i]) for i in range(b)]
            level.pool_index = torch.cat([d["pool_index"] + o for d, o in zip(own, finer_offsets)])
            level.unpool_index = torch.cat([d["unpool_index"] + o for d, o in zip(own, offsets)])
            level.unpool_weight = torch.cat([d["unpool_weight"] for d in own])
        levels.append(level)

    point_index, face_index = _face_to_point_pairs(faces, levels[0].centroids, pts, clouds)
    degree = torch.bincount(point_index, minlength=b * n).float()
    weight = 1.0 / degree[point_index]

    def dev(t: torch.Tensor) -> torch.Tensor:
        return t.to(xyz.device)

    for level in levels:
        for field in ("adjacency", "centroids", "pool_index", "unpool_index", "unpool_weight"):
            value = getattr(level, field)
            if value is not None:
                setattr(level, field, dev(value))
    return MeshHierarchy(
        dev(faces), dev(face_scale), levels, dev(point_index), dev(face_index), dev(weight)
    )


def _face_to_point_pairs(faces, centroids, pts, clouds) -> tuple[torch.Tensor, torch.Tensor]:
    """(point, face) incidence pairs; a point in no face is paired with its nearest face."""
    b, n, _ = pts.shape
    point_index = faces.reshape(-1)
    face_index = torch.arange(faces.shape[0]).repeat_interleave(3)
    covered = torch.zeros(b * n, dtype=torch.bool)
    covered[point_index] = True
    if bool(covered.all()):
        return point_index, face_index
    extra_points, extra_faces = [], []
    offset = 0
    for i, c in enumerate(clouds):
        n_faces = c["levels"][0]["centroids"].shape[0]
        lonely = torch.nonzero(~covered[i * n : (i + 1) * n]).flatten()
        if lonely.numel():
            _, near = knn(pts[i, lonely][None], centroids[offset : offset + n_faces][None], 1)
            extra_points.append(lonely + i * n)
            extra_faces.append(near[0, :, 0] + offset)
        offset += n_faces
    return torch.cat([point_index, *extra_points]), torch.cat([face_index, *extra_faces])


def face_input_features(
    xyz_flat: torch.Tensor, faces: torch.Tensor, scale: torch.Tensor
) -> torch.Tensor:
    """Geometric face features (F, 11) from ``xyz_flat: (V, 3)`` and ``faces: (F, 3)``.

    Lengths are divided by ``scale: (F, 1)`` (the cloud's median edge length): scale free.
    """
    corners = xyz_flat[faces]  # (F, 3, 3)
    centroid = corners.mean(1)
    edges = corners.roll(-1, dims=1) - corners  # edge j from corner j to corner j + 1
    lengths = edges.norm(dim=-1)  # (F, 3)
    cross = torch.cross(edges[:, 0], -edges[:, 2], dim=-1)
    double_area = cross.norm(dim=-1, keepdim=True)
    normal = cross / double_area.clamp_min(1e-12)
    normal = torch.where(normal[:, 2:3] > 0, -normal, normal)  # face the camera (-z)
    # Interior angle at corner j between the edges to corners j + 1 and j - 1.
    a, b = edges, -edges.roll(1, dims=1)
    cos = (a * b).sum(-1) / (a.norm(dim=-1) * b.norm(dim=-1)).clamp_min(1e-12)
    angles = torch.acos(cos.clamp(-1.0, 1.0)).sort(dim=-1).values
    size = torch.cat([double_area.sqrt() / scale, lengths.max(-1, keepdim=True).values / scale], 1)
    return torch.cat([centroid, normal, size, angles], dim=-1)


# --- the network ------------------------------------------------------------------------------


class SubdivNet(nn.Module):
    """Mesh U-Net on the (x, y) Delaunay mesh of the points.

    forward(xyz: (B, N, 3), features: (B, N, C_in) | None) -> (B, N, C_out).
    """

    def __init__(self, in_channels: int, out_channels: int, cfg: SubdivNetSize):
        super().__init__()
        self.in_channels, self.out_channels, self.cfg = in_channels, out_channels, cfg
        w, reps = cfg.widths, cfg.convs_per_level
        self.encoder = nn.ModuleList()
        for level, width in enumerate(w):
            c_in = FACE_FEATURES + in_channels if level == 0 else w[level - 1]
            self.encoder.append(
                nn.ModuleList(
                    [MeshConvBlock(c_in if r == 0 else width, width) for r in range(reps)]
                )
            )
        self.decoder = nn.ModuleList()  # decoder[l] runs at level l, for l = 0 .. L - 2
        for level in range(len(w) - 1):
            c_in = w[level + 1] + w[level]
            self.decoder.append(
                nn.ModuleList(
                    [MeshConvBlock(c_in if r == 0 else w[level], w[level]) for r in range(reps)]
                )
            )
        self.head = nn.Sequential(
            Linear(w[0] + 3 + in_channels, cfg.head, bias=False),
            nn.BatchNorm1d(cfg.head),
            nn.ReLU(),
            Linear(cfg.head, out_channels),
        )

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None = None) -> torch.Tensor:
        features = check_inputs("subdivnet", xyz, features, self.in_channels)
        b, n, _ = xyz.shape
        mesh = build_hierarchy(xyz, len(self.cfg.widths), self.cfg)
        points = xyz.reshape(b * n, 3)
        point_in = (
            points
            if self.in_channels == 0
            else torch.cat([points, features.reshape(b * n, -1)], dim=-1)
        )

        x = face_input_features(points, mesh.faces, mesh.face_scale)
        if self.in_channels:
            x = torch.cat([x, point_in[:, 3:][mesh.faces].mean(1)], dim=-1)
        skips = []
        for level, blocks in zip(mesh.levels, self.encoder):
            if level.pool_index is not None:
                x = max_pool(rows(x, level.pool_index), dim=1)
            for block in blocks:
                x = block(x, level.adjacency)
            skips.append(x)
        for lvl in range(len(self.decoder) - 1, -1, -1):
            coarse = mesh.levels[lvl + 1]
            up = (rows(x, coarse.unpool_index) * coarse.unpool_weight[..., None]).sum(1)
            x = torch.cat([up, skips[lvl]], dim=-1)
            for block in self.decoder[lvl]:
                x = block(x, mesh.levels[lvl].adjacency)

        gathered = rows(x, mesh.face_index) * mesh.weight[:, None]
        per_point = gathered.new_zeros(b * n, x.shape[1])
        per_point.index_add_(0, mesh.point_index, gathered)
        out = self.head(torch.cat([per_point, point_in], dim=-1))
        return out.reshape(b, n, self.out_channels)


def build(in_channels: int, out_channels: int, size: str = "paper") -> SubdivNet:
    """SubdivNet mapping (B, N, 3) [+ (B, N, in_channels)] to (B, N, out_channels)."""
    if size not in SIZES:
        raise ConfigError(
            f"model.size: unknown size {size!r} for backend 'subdivnet' "
            f"(expected one of {', '.join(SIZES)})"
        )
    if in_channels < 0 or out_channels < 1:
        raise ConfigError(
            f"subdivnet: in_channels = {in_channels} must be >= 0 and "
            f"out_channels = {out_channels} >= 1"
        )
    return SubdivNet(in_channels, out_channels, SIZES[size])


__all__ = [
    "MeshConv",
    "MeshConvBlock",
    "SubdivNet",
    "SubdivNetSize",
    "SIZES",
    "build",
    "build_hierarchy",
    "face_input_features",
    "mesh_conv_reference",
]
