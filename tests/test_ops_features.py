"""rcvbench.ops features: normals (PCA, oriented to the camera), PPF, FPFH against Open3D."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rcvbench.errors import InputError
from rcvbench.ops import cache, estimate_normals, fpfh, ppf


@pytest.fixture(autouse=True)
def no_cache():
    """These tests check the computations themselves (``test_ops_cache.py`` checks the cache)."""
    with cache.disabled():
        yield


def plane(n: int = 400, seed: int = 0) -> torch.Tensor:
    """Points on the tilted plane z = 1 + 0.3 x - 0.2 y in front of the camera."""
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(1, n, 2, generator=g) * 0.4 - 0.2
    z = 1.0 + 0.3 * xy[..., 0] - 0.2 * xy[..., 1]
    return torch.cat([xy, z.unsqueeze(-1)], dim=-1)


def sphere(n: int, centre=(0.0, 0.0, 1.0), r: float = 0.1, seed: int = 0, noise: float = 0.0):
    g = np.random.default_rng(seed)
    v = g.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    pts = r * v + np.asarray(centre) + g.normal(scale=noise, size=(n, 3)) if noise else r * v
    if not noise:
        pts = pts + np.asarray(centre)
    return torch.from_numpy(pts.astype(np.float32)).unsqueeze(0), torch.from_numpy(v).float()


@pytest.mark.parametrize("impl", ["open3d", "kdtree", "torch"])
def test_normals_of_a_plane_face_the_camera(impl):
    x = plane()
    n = estimate_normals(x, k=12, impl=impl)
    true = torch.tensor([0.3, -0.2, -1.0])
    true = true / true.norm()  # faces the camera at the origin (negative z)
    assert n.shape == x.shape
    torch.testing.assert_close(n[0], true.expand(400, 3), atol=1e-4, rtol=0)


def test_normals_of_a_sphere_follow_the_viewpoint():
    x, radial = sphere(2000)
    inside = torch.tensor([0.0, 0.0, 1.0])  # viewpoint at the centre: all normals point in
    n = estimate_normals(x, k=16, viewpoint=inside)[0]
    cos = (n * -radial).sum(-1)
    assert cos.min() > 0.98
    far = estimate_normals(x, k=16, viewpoint=(0.0, 0.0, 100.0))[0]  # from behind
    assert ((far * radial).sum(-1)[radial[:, 2] > 0.3] > 0.98).all()
    assert torch.allclose(n.norm(dim=-1), torch.ones(2000), atol=1e-5)


def test_open3d_normals_agree_with_torch_pca():
    x, _ = sphere(1500, seed=4, noise=0.001)
    ours = estimate_normals(x, k=16, impl="kdtree")
    theirs = estimate_normals(x, k=16, impl="open3d")
    assert ((ours * theirs).sum(-1) > 0.999).all()


def test_normals_reject_bad_input():
    with pytest.raises(InputError, match="k = 2"):
        estimate_normals(plane(10), k=2)
    with pytest.raises(InputError, match="k = 16 exceeds the 10 points"):
        estimate_normals(plane(10), k=16)
    with pytest.raises(InputError, match="viewpoint"):
        estimate_normals(plane(10), k=3, viewpoint=(0.0, 0.0))


def test_ppf_hand_examples():
    p1 = torch.tensor([0.0, 0.0, 0.0])
    n1 = torch.tensor([0.0, 0.0, 1.0])
    p2 = torch.tensor([2.0, 0.0, 0.0])
    n2 = torch.tensor([0.0, 1.0, 1.0]) / math.sqrt(2)
    f = ppf(p1, n1, p2, n2)
    torch.testing.assert_close(f, torch.tensor([2.0, math.pi / 2, math.pi / 2, math.pi / 4]))
    # d along n1, n2 opposite to n1: angles 0, pi, pi
    f = ppf(p1, n1, torch.tensor([0.0, 0.0, 3.0]), -n1)
    torch.testing.assert_close(f, torch.tensor([3.0, 0.0, math.pi, math.pi]))
    # broadcasting and the zero-distance pair
    f = ppf(p1.expand(5, 3), n1, p1, n2)
    assert f.shape == (5, 4) and torch.isfinite(f).all() and f[0, 0] == 0


def test_ppf_is_symmetric_in_swapped_roles():
    g = torch.Generator().manual_seed(1)
    p1, n1, p2, n2 = (torch.randn(50, 3, generator=g) for _ in range(4))
    a, b = ppf(p1, n1, p2, n2), ppf(p2, n2, p1, n1)
    torch.testing.assert_close(a[:, [0, 3]], b[:, [0, 3]])
    torch.testing.assert_close(a[:, 1], math.pi - b[:, 2], atol=1e-5, rtol=0)


def test_ppf_rejects_wrong_last_dimension():
    with pytest.raises(InputError, match=r"n2 must have shape \(\.\.\., 3\)"):
        ppf(torch.zeros(3), torch.zeros(3), torch.zeros(3), torch.zeros(2))


def open3d_fpfh(x: torch.Tensor, n: torch.Tensor, radius: float, max_nn: int) -> np.ndarray:
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x.double().numpy()))
    pcd.normals = o3d.utility.Vector3dVector(n.double().numpy())
    param = o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn)
    return np.asarray(o3d.pipelines.registration.compute_fpfh_feature(pcd, param).data).T


@pytest.mark.parametrize("impl", ["kdtree", "torch"])
@pytest.mark.parametrize(("radius", "max_nn"), [(0.03, 100), (0.05, 20), (1.0, 8)])
def test_fpfh_matches_open3d(impl, radius, max_nn):
    x, _ = sphere(300, seed=2, noise=0.002)
    x = torch.cat([x, torch.tensor([[[1.0, 1.0, 1.0]]])], dim=1)  # an isolated point
    n = estimate_normals(x, k=16)
    ours = fpfh(x, n, radius, max_nn, impl=impl)
    assert ours.shape == (1, 301, 33) and ours.dtype == torch.float32
    ref = open3d_fpfh(x[0], n[0], radius, max_nn)
    np.testing.assert_allclose(ours[0].numpy(), ref, atol=1e-3, rtol=1e-5)
    if radius < 1.0:
        assert (ours[0, -1] == 0).all()  # no neighbour: zeros, as in Open3D
    sums = ours[0].reshape(-1, 3, 11).sum(-1)  # per group: SPFH (100) + weighted sum (100)
    assert ((sums == 0) | ((sums - 200).abs() < 1e-3)).all()


def test_fpfh_auto_on_cpu_matches_the_torch_path():
    x, _ = sphere(200, seed=5, noise=0.002)
    n = estimate_normals(x, k=16)
    torch.testing.assert_close(
        fpfh(x, n, 0.05, 30), fpfh(x, n, 0.05, 30, impl="torch"), atol=1e-3, rtol=1e-5
    )


def test_fpfh_batches_and_blocks_do_not_change_the_result():
    a, _ = sphere(120, seed=6, noise=0.002)
    b, _ = sphere(120, seed=7, noise=0.002)
    x = torch.cat([a, b])
    n = estimate_normals(x, k=12)
    batched = fpfh(x, n, 0.05, 20, impl="torch")
    torch.testing.assert_close(batched[1], fpfh(b, n[1:], 0.05, 20, impl="torch")[0])
    torch.testing.assert_close(batched, fpfh(x, n, 0.05, 20, impl="torch", chunk_elems=5000))


def test_fpfh_unbatched_input_and_bad_input():
    x, _ = sphere(50, seed=3, noise=0.001)
    n = estimate_normals(x, k=8)
    out = fpfh(x[0], n[0], 0.05, 10)
    assert out.shape == (50, 33)
    torch.testing.assert_close(out, fpfh(x, n, 0.05, 10)[0])
    with pytest.raises(InputError, match="normals must have the shape"):
        fpfh(x, n[:, :10], 0.05, 10)
    with pytest.raises(InputError, match="radius"):
        fpfh(x, n, -1.0, 10)
