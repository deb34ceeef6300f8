"""rcvbench.ops mesh: pixel-grid and Delaunay triangulation, face adjacency, face->point map."""

from __future__ import annotations

import pytest
import torch

from rcvbench.errors import InputError
from rcvbench.ops import (
    cache,
    face_adjacency,
    faces_to_points,
    triangulate_delaunay,
    triangulate_grid,
)


@pytest.fixture(autouse=True)
def no_cache():
    """These tests check the computations themselves (``test_ops_cache.py`` checks the cache)."""
    with cache.disabled():
        yield


def full_grid(h: int, w: int) -> torch.Tensor:
    v, u = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    return torch.stack([u.flatten(), v.flatten()], dim=1)


def signed_areas(uv: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    a, b, c = (uv[faces[:, j]].double() for j in range(3))
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


def test_full_grid_face_count_and_winding():
    h, w = 6, 9
    px = full_grid(h, w)
    faces = triangulate_grid(px, h, w)
    assert faces.shape == (2 * (h - 1) * (w - 1), 3) and faces.dtype == torch.long
    assert (signed_areas(px, faces) == -1).all()  # unit right triangles, one winding
    edges = {tuple(sorted(e)) for f in faces.tolist() for e in ((f[0], f[1]), (f[1], f[2]))}
    diagonals = {e for e in edges if abs(e[0] - e[1]) == w + 1}
    assert len(diagonals) == (h - 1) * (w - 1)  # every diagonal is (u, v)-(u+1, v+1)


def test_grid_skips_missing_pixels_and_follows_point_order():
    px = full_grid(3, 3)
    keep = torch.tensor([i for i in range(9) if i != 4])  # centre pixel missing
    perm = torch.randperm(8, generator=torch.Generator().manual_seed(0))
    pts = px[keep][perm]
    faces = triangulate_grid(pts, 3, 3)
    # only the two triangles off the centre survive: (1, 5, 2) and (3, 6, 7) in pixel ids
    pixel_id = pts[:, 1] * 3 + pts[:, 0]
    assert sorted(pixel_id[faces].tolist()) == [[1, 5, 2], [3, 6, 7]]
    px = full_grid(3, 4)
    faces = triangulate_grid(px[torch.arange(11)], 3, 4)  # corner (3, 2) missing
    assert len(faces) == 2 * 2 * 3 - 2  # both triangles of that cell use the d corner


def test_grid_is_one_to_four_subdivision_of_the_stride_two_grid():
    h, w = 5, 5
    fine = triangulate_grid(full_grid(h, w), h, w)
    coarse_px = full_grid(3, 3) * 2
    coarse_id = coarse_px[:, 1] * w + coarse_px[:, 0]
    coarse = coarse_id[triangulate_grid(full_grid(3, 3), 3, 3)]
    px = full_grid(h, w).double()
    for f in coarse.tolist():  # each coarse triangle holds exactly 4 fine ones by centroid
        a, b, c = px[f]
        cen = px[fine].mean(1)
        lam = torch.linalg.solve(torch.stack([b - a, c - a], 1), (cen - a).T).T
        inside = (lam >= 0).all(1) & (lam.sum(1) <= 1)
        assert int(inside.sum()) == 4


def test_grid_rejects_bad_pixels():
    with pytest.raises(InputError, match="integer pixel"):
        triangulate_grid(torch.zeros(3, 2), 4, 4)
    with pytest.raises(InputError, match=r"must lie in \[0, 4\)"):
        triangulate_grid(torch.tensor([[0, 0], [4, 0]]), 4, 4)
    with pytest.raises(InputError, match="same"):
        triangulate_grid(torch.tensor([[1, 1], [1, 1]]), 4, 4)
    with pytest.raises(InputError, match=r"shape \(N, 2\)"):
        triangulate_grid(torch.zeros(3, 3, dtype=torch.long), 4, 4)


def test_adjacency_of_full_grid_is_symmetric_and_interior_faces_have_three():
    h, w = 5, 7
    faces = triangulate_grid(full_grid(h, w), h, w)
    adj = face_adjacency(faces)
    assert adj.shape == faces.shape
    for f, row in enumerate(adj.tolist()):
        for j, g in enumerate(row):
            if g >= 0:
                assert f in adj[g].tolist()
                edge = {faces[f, j].item(), faces[f, (j + 1) % 3].item()}
                assert edge <= set(faces[g].tolist())
    boundary = (adj == -1).sum()
    assert boundary == 2 * (h - 1) + 2 * (w - 1)  # one boundary edge per outer cell side
    px = full_grid(h, w)
    on_border = lambda f: any(  # noqa: E731
        px[i, 0] in (0, w - 1) or px[i, 1] in (0, h - 1) for i in f
    )
    interior = torch.tensor([not on_border(f) for f in faces.tolist()])
    assert interior.any() and (adj[interior] >= 0).all()


def test_adjacency_rejects_non_manifold_edges():
    with pytest.raises(InputError, match="more than two faces"):
        face_adjacency(torch.tensor([[0, 1, 2], [0, 1, 3], [1, 0, 4]]))
    assert face_adjacency(torch.tensor([[0, 1, 2]])).tolist() == [[-1, -1, -1]]


def test_delaunay_covers_points_and_winds_like_the_grid():
    g = torch.Generator().manual_seed(3)
    uv = torch.rand(200, 2, generator=g) * 100
    faces = triangulate_delaunay(uv)
    assert set(faces.flatten().tolist()) == set(range(200))
    assert (signed_areas(uv, faces) < 0).all()
    adj = face_adjacency(faces)  # a Delaunay triangulation is manifold
    hull_edges = (adj == -1).sum()
    assert len(faces) == 2 * 200 - 2 - hull_edges  # Euler: F = 2N - 2 - h


def test_delaunay_rejects_degenerate_input():
    with pytest.raises(InputError, match="expected >= 3"):
        triangulate_delaunay(torch.zeros(2, 2))
    with pytest.raises(InputError, match="degenerate"):
        triangulate_delaunay(torch.tensor([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]))
    with pytest.raises(InputError, match="NaN"):
        triangulate_delaunay(torch.tensor([[0.0, 0.0], [1.0, float("nan")], [2.0, 0.0]]))


def test_faces_to_points_averages_incident_faces():
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
    feats = torch.tensor([[[1.0], [3.0]]], requires_grad=True)
    out = faces_to_points(feats, faces, 5)
    assert out.shape == (1, 5, 1)
    assert out[0, :, 0].tolist() == [2.0, 1.0, 2.0, 3.0, 0.0]
    out.sum().backward()
    assert feats.grad[0, :, 0].tolist() == [1.0 + 0.5 + 0.5, 0.5 + 0.5 + 1.0]
