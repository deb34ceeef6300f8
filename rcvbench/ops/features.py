"""Hand-crafted geometric features: normals, point pair features (PPF), FPFH.

- ``estimate_normals``: PCA of each point's k-NN (the eigenvector of the smallest eigenvalue
  of the neighbourhood covariance), flipped to face the viewpoint (the camera at the origin).
- ``ppf``: Drost et al.'s 4-D point pair feature F = (|d|, angle(n1, d), angle(n2, d),
  angle(n1, n2)), d = p2 - p1, angles in [0, pi].
- ``fpfh``: the 33-bin Fast Point Feature Histogram exactly as Open3D computes it
  (``open3d.pipelines.registration.compute_fpfh_feature`` with
  ``KDTreeSearchParamHybrid(radius, max_nn)``): Open3D's Darboux-frame pair feature with its
  swap rule, SPFH of 3 x 11 bins each summing to 100, then FPFH = SPFH(p) + per-group
  renormalised sum of neighbour SPFHs weighted by 1 / squared distance (Open3D's weight).

These are inputs to the lppf / lfpfh backends, computed from coordinates only: no gradient.

Dispatch (``impl``): on CPU, ``"auto"`` hands normals and FPFH to Open3D's C++ (same
definitions, ~4x faster than our vectorised torch here), or to ``"kdtree"`` where open3d is
not installed; on CUDA it runs the torch code.
``"kdtree"`` and ``"torch"`` run our torch code with neighbours from the SciPy KD-tree or
from brute-force torch (:func:`~rcvbench.ops.knn`): the references the tests hold to Open3D.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from rcvbench.errors import InputError
from rcvbench.ops import cache
from rcvbench.ops._checks import check_impl, check_points, check_same_batch
from rcvbench.ops.grouping import gather
from rcvbench.ops.neighbors import knn

FPFH_BINS = 11  # per angle; 3 * 11 = 33
IMPLS = ("auto", "open3d", "kdtree", "torch")


def _resolve(op: str, impl: str, device: torch.device) -> str:
    check_impl(op, impl, IMPLS)
    if impl != "auto":
        return impl
    if device.type != "cpu":
        return "torch"
    return "open3d" if _have_open3d() else "kdtree"


def _have_open3d() -> bool:
    """Whether open3d imports. A torch-only GPU machine has none; its CPU tensors then take
    our KD-tree path, which computes the same definitions (the tests hold it to Open3D)."""
    try:
        import open3d  # noqa: F401  (imported on first use anyway: it takes seconds)
    except ImportError:
        return False
    return True


def _open3d_cloud(xyz: torch.Tensor, normals: torch.Tensor | None = None):
    from rcvbench._open3d import open3d as o3d  # imported on first use: it takes seconds

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz.detach().cpu().double().numpy()))
    if normals is not None:
        pcd.normals = o3d.utility.Vector3dVector(normals.detach().cpu().double().numpy())
    return o3d, pcd


def _viewpoint(viewpoint, b: int, like: torch.Tensor) -> torch.Tensor:
    vp = torch.as_tensor(viewpoint, dtype=like.dtype, device=like.device)
    if vp.shape == (3,):
        return vp.expand(b, 3)
    if vp.shape == (b, 3):
        return vp
    raise InputError(
        f"estimate_normals: viewpoint must have shape (3,) or (B, 3) = ({b}, 3), "
        f"got {tuple(vp.shape)}"
    )


@torch.no_grad()
def estimate_normals(
    xyz: torch.Tensor,
    k: int = 16,
    viewpoint=(0.0, 0.0, 0.0),
    *,
    impl: str = "auto",
    chunk: int = 2**16,
) -> torch.Tensor:
    """Unit normals by PCA on each point's k nearest neighbours (the point included).

    xyz: (B, N, 3); viewpoint: (3,) or (B, 3), the camera centre in the same frame.
    Returns (B, N, 3) unit normals with n . (viewpoint - p) >= 0. Needs k >= 3 and N >= k.
    ``impl``: ``"auto"`` (Open3D on CPU, torch on CUDA), ``"open3d"``, ``"kdtree"`` or
    ``"torch"`` (torch PCA, neighbours by KD-tree or brute force). No gradient.
    """
    check_points("estimate_normals", "xyz", xyz)
    if not isinstance(k, int) or k < 3:
        raise InputError(f"estimate_normals: k = {k!r} must be an int >= 3 (a plane needs 3)")
    b, n, _ = xyz.shape
    if k > n:
        raise InputError(
            f"estimate_normals: k = {k} exceeds the {n} points of xyz (expected k <= N)"
        )
    vp = _viewpoint(viewpoint, b, xyz)
    impl = _resolve("estimate_normals", impl, xyz.device)

    def compute(x: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor]:
        if impl == "open3d":
            return (_normals_open3d(x, k, v),)
        return (_normals_pca(x, k, v, impl, chunk),)

    return cache.batched("estimate_normals", (k, impl), (xyz, vp), compute)[0]


def _normals_pca(xyz: torch.Tensor, k: int, vp: torch.Tensor, impl: str, chunk: int):
    """Our torch PCA normals (B, N, 3), neighbours by ``impl`` ("kdtree" or "torch")."""
    b, n, _ = xyz.shape
    _, idx = knn(xyz, xyz, k, impl=impl)
    normals = torch.empty_like(xyz)
    rows = max(1, chunk // max(1, b))
    for s0 in range(0, n, rows):  # bounded (B, c, k, 3) neighbourhoods
        nb = gather(xyz, idx[:, s0 : s0 + rows])
        centred = nb - nb.mean(dim=2, keepdim=True)
        cov = centred.transpose(-1, -2) @ centred / k  # (B, c, 3, 3)
        _, vecs = torch.linalg.eigh(cov)  # eigenvalues ascending
        normals[:, s0 : s0 + rows] = vecs[..., :, 0]
    towards = ((vp.unsqueeze(1) - xyz) * normals).sum(-1, keepdim=True)
    return torch.where(towards < 0, -normals, normals)


def _normals_open3d(xyz: torch.Tensor, k: int, vp: torch.Tensor) -> torch.Tensor:
    out = []
    for b in range(xyz.shape[0]):
        o3d, pcd = _open3d_cloud(xyz[b])
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k))
        pcd.orient_normals_towards_camera_location(vp[b].double().cpu().numpy())
        out.append(torch.from_numpy(np.asarray(pcd.normals)))
    return torch.stack(out).to(xyz.device, xyz.dtype)


def _angle(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Angle in [0, pi] between vectors (..., 3); atan2 stays accurate near 0 and pi."""
    return torch.atan2(torch.linalg.cross(a, b).norm(dim=-1), (a * b).sum(-1))


def ppf(p1: torch.Tensor, n1: torch.Tensor, p2: torch.Tensor, n2: torch.Tensor) -> torch.Tensor:
    """Drost point pair feature of (p1, n1) -> (p2, n2).

    p1, n1, p2, n2: (..., 3), broadcastable. Returns (..., 4):
    (|d|, angle(n1, d), angle(n2, d), angle(n1, n2)) with d = p2 - p1, angles in [0, pi]
    (angles with a zero d are 0). Normals need not be unit length.
    """
    for name, x in (("p1", p1), ("n1", n1), ("p2", p2), ("n2", n2)):
        if not isinstance(x, torch.Tensor) or x.shape[-1:] != (3,):
            got = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
            raise InputError(f"ppf: {name} must have shape (..., 3), got {got}")
    d = p2 - p1
    shape = torch.broadcast_shapes(p1.shape, n1.shape, p2.shape, n2.shape)
    d, n1, n2 = d.expand(shape), n1.expand(shape), n2.expand(shape)
    return torch.stack([d.norm(dim=-1), _angle(n1, d), _angle(n2, d), _angle(n1, n2)], dim=-1)


def _open3d_pair_features(p1, n1, p2, n2) -> torch.Tensor:
    """Open3D's ComputePairFeatures, vectorised: (..., 3) x 4 -> (..., 3) = (f0, f1, f2).

    f0 = atan2(w . n2', n1' . n2') in [-pi, pi], f1 = v . n2' and f2 = +-n . d / |d| in
    [-1, 1], where the pair is swapped so that n1' is the normal more parallel to d.
    A zero |d| or a degenerate frame gives (0, 0, 0), as in Open3D.
    """
    d = p2 - p1
    dist = d.norm(dim=-1, keepdim=True)
    safe = torch.where(dist == 0, torch.ones_like(dist), dist)
    a1 = (n1 * d).sum(-1, keepdim=True) / safe
    a2 = (n2 * d).sum(-1, keepdim=True) / safe
    swap = torch.acos(a1.abs().clamp(max=1)) > torch.acos(a2.abs().clamp(max=1))
    u1, u2 = torch.where(swap, n2, n1), torch.where(swap, n1, n2)
    d = torch.where(swap, -d, d)
    f2 = torch.where(swap, -a2, a1)
    v = torch.linalg.cross(d, u1)
    v_norm = v.norm(dim=-1, keepdim=True)
    v = v / torch.where(v_norm == 0, torch.ones_like(v_norm), v_norm)
    w = torch.linalg.cross(u1, v)
    f1 = (v * u2).sum(-1, keepdim=True)
    f0 = torch.atan2((w * u2).sum(-1, keepdim=True), (u1 * u2).sum(-1, keepdim=True))
    out = torch.cat([f0, f1, f2], dim=-1)
    return torch.where((dist == 0) | (v_norm == 0), torch.zeros_like(out), out)


def _bins(f: torch.Tensor) -> torch.Tensor:
    """(..., 3) pair features -> (..., 3) bin indices in [0, 11), Open3D's floor rule."""
    h0 = torch.floor(FPFH_BINS * (f[..., 0] + math.pi) / (2.0 * math.pi))
    h1 = torch.floor(FPFH_BINS * (f[..., 1] + 1.0) * 0.5)
    h2 = torch.floor(FPFH_BINS * (f[..., 2] + 1.0) * 0.5)
    return torch.stack([h0, h1, h2], dim=-1).clamp(0, FPFH_BINS - 1).long()


@torch.no_grad()
def fpfh(
    xyz: torch.Tensor,
    normals: torch.Tensor,
    radius: float,
    max_nn: int,
    *,
    impl: str = "auto",
    chunk_elems: int = 2**22,
) -> torch.Tensor:
    """Fast Point Feature Histograms, 33 bins, as Open3D defines them.

    xyz: (B, N, 3) or (N, 3); normals: same shape (unit length). Neighbourhood: the up to
    ``max_nn`` nearest points (the point itself included) with squared distance < radius^2,
    as Open3D's hybrid search. Returns (B, N, 33) float32, or (N, 33) for (N, 3) input.
    Points with no neighbour but themselves get all zeros. Computed in float64. No gradient.
    ``impl``: ``"auto"`` (Open3D on CPU, torch on CUDA), ``"open3d"``, ``"kdtree"`` or
    ``"torch"`` (our torch histograms, neighbours by KD-tree or brute force).
    """
    squeeze = isinstance(xyz, torch.Tensor) and xyz.ndim == 2
    if squeeze:
        xyz = xyz.unsqueeze(0)
        normals = normals.unsqueeze(0) if isinstance(normals, torch.Tensor) else normals
    check_points("fpfh", "xyz", xyz)
    check_points("fpfh", "normals", normals)
    check_same_batch("fpfh", ("xyz", "normals"), xyz, normals)
    if normals.shape != xyz.shape:
        raise InputError(
            f"fpfh: normals must have the shape of xyz {tuple(xyz.shape)}, "
            f"got {tuple(normals.shape)}"
        )
    if not float(radius) > 0:
        raise InputError(f"fpfh: radius = {radius!r} must be > 0")
    if not isinstance(max_nn, int) or max_nn < 1:
        raise InputError(f"fpfh: max_nn = {max_nn!r} must be a positive int")
    impl = _resolve("fpfh", impl, xyz.device)
    radius = float(radius)

    def compute(x: torch.Tensor, nrm: torch.Tensor) -> tuple[torch.Tensor]:
        if impl == "open3d":
            return (_fpfh_open3d(x, nrm, radius, max_nn),)
        return (_fpfh_torch(x, nrm, radius, max_nn, impl, chunk_elems),)

    out = cache.batched("fpfh", (radius, max_nn, impl), (xyz, normals), compute)[0]
    return out[0] if squeeze else out


def _fpfh_torch(xyz, normals, radius: float, max_nn: int, impl: str, chunk_elems: int):
    """Our torch FPFH (B, N, 33) float32, neighbours by ``impl`` ("kdtree" or "torch")."""
    n = xyz.shape[1]
    # Open3D's hybrid search: the max_nn nearest (the point itself first), then d^2 < r^2
    _, idx = knn(xyz, xyz, min(max_nn, n), impl=impl)  # (B, N, K)
    p, nrm = xyz.double(), normals.double()
    d2 = _exact_dist2_f64(p, idx)
    inside = d2 < radius**2
    spfh = _spfh(p, nrm, idx, inside, chunk_elems)
    return _fpfh_from_spfh(spfh, idx, d2, inside, chunk_elems).float()


def _exact_dist2_f64(p: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """(B, N, 3) float64, (B, N, K) -> (B, N, K) squared distances, as Open3D's search."""
    d = gather(p, idx) - p.unsqueeze(2)
    return (d * d).sum(-1)


def _spfh(p, nrm, idx, inside, chunk_elems: int) -> torch.Tensor:
    """(B, N, 33) Simplified PFH: each point's pair-feature histograms over its neighbours
    (itself excluded), 11 bins per feature, each group summing to 100 (Open3D's hist_incr).
    Points with no neighbour keep zeros."""
    b, n, k = idx.shape
    spfh = torch.zeros(b, n, 3 * FPFH_BINS, dtype=torch.float64, device=p.device)
    offset = torch.arange(3, device=p.device) * FPFH_BINS
    rows = max(1, chunk_elems // max(1, b * k * 3))
    for s0 in range(0, n, rows):  # a block of points: (B, c, K, 3) pair tensors
        i, ins = idx[:, s0 : s0 + rows], inside[:, s0 : s0 + rows]
        p1, n1 = p[:, s0 : s0 + rows].unsqueeze(2), nrm[:, s0 : s0 + rows].unsqueeze(2)
        count = ins.sum(-1, keepdim=True)  # neighbours, the point itself included
        weight = torch.where(count > 1, 100.0 / (count - 1).clamp(min=1).double(), 0.0) * ins
        weight[..., 0] = 0.0  # the point itself (first: distance 0)
        bins = _bins(_open3d_pair_features(p1, n1, gather(p, i), gather(nrm, i))) + offset
        w3 = weight.unsqueeze(-1).expand_as(bins)
        spfh[:, s0 : s0 + rows].scatter_add_(2, bins.flatten(2), w3.flatten(2))
    return spfh


def _fpfh_from_spfh(spfh, idx, d2, inside, chunk_elems: int) -> torch.Tensor:
    """FPFH(p) = SPFH(p) + sum_j SPFH(p_j) / d_j^2 over neighbours at d_j > 0, each 11-bin
    group of the sum rescaled to 100; zeros for points with no neighbour (Open3D)."""
    b, n, k = idx.shape
    out = torch.zeros_like(spfh)
    rows = max(1, chunk_elems // max(1, b * k * 3 * FPFH_BINS))
    for s0 in range(0, n, rows):  # a block of points: (B, c, K, 33) gathered histograms
        i, dd, ins = idx[:, s0 : s0 + rows], d2[:, s0 : s0 + rows], inside[:, s0 : s0 + rows]
        use = ins & (dd != 0)
        use[..., 0] = False
        w = torch.where(use, 1.0 / torch.where(dd == 0, 1.0, dd), 0.0)
        acc = torch.einsum("bck,bckf->bcf", w, gather(spfh, i)).unflatten(-1, (3, FPFH_BINS))
        sums = acc.sum(-1, keepdim=True)
        acc = acc * torch.where(sums != 0, 100.0 / torch.where(sums == 0, 1.0, sums), 0.0)
        acc = acc.flatten(-2) + spfh[:, s0 : s0 + rows]
        has_neighbour = ins.sum(-1, keepdim=True) > 1
        out[:, s0 : s0 + rows] = torch.where(has_neighbour, acc, 0.0)
    return out


def _fpfh_open3d(xyz, normals, radius: float, max_nn: int) -> torch.Tensor:
    out = []
    for b in range(xyz.shape[0]):
        o3d, pcd = _open3d_cloud(xyz[b], normals[b])
        param = o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn)
        feature = o3d.pipelines.registration.compute_fpfh_feature(pcd, param)
        out.append(torch.from_numpy(np.asarray(feature.data).T.copy()))
    return torch.stack(out).to(xyz.device, torch.float32)
