"""SubdivNet: Eq. subdivnet, the Delaunay mesh hierarchy (contract: tests/test_backends.py)."""

from __future__ import annotations

import pytest
import torch
from conftest import random_cloud

from rcvbench.backends import build_backend, subdivnet

NAME = "subdivnet"


@pytest.mark.parametrize("wrap", [True, False])
def test_mesh_conv_matches_face_by_face_equation(wrap):
    torch.manual_seed(0)
    conv = subdivnet.MeshConv(5, 7, wrap=wrap)
    x = torch.randn(9, 5)
    adjacency = torch.randint(0, 9, (9, 3))
    adjacency[2, 1] = 2  # a boundary edge: the face itself
    expected = subdivnet.mesh_conv_reference(conv, x, adjacency)
    torch.testing.assert_close(conv(x, adjacency), expected, rtol=1e-5, atol=1e-5)


def test_mesh_conv_with_wrap_ignores_which_neighbour_comes_first():
    torch.manual_seed(0)
    conv = subdivnet.MeshConv(4, 6)
    x = torch.randn(12, 4)
    adjacency = torch.randint(0, 12, (12, 3))
    rolled = adjacency.roll(1, dims=1)
    swapped = adjacency[:, [1, 0, 2]]
    torch.testing.assert_close(conv(x, adjacency), conv(x, rolled))
    torch.testing.assert_close(conv(x, adjacency), conv(x, swapped))


def test_hierarchy_shrinks_faces_about_four_times_per_level():
    xyz, _ = random_cloud(2, 1024)
    cfg = subdivnet.SIZES["ci"]
    mesh = subdivnet.build_hierarchy(xyz, 3, cfg)
    counts = [level.centroids.shape[0] for level in mesh.levels]
    # Delaunay of N random points has about 2N faces; each level keeps N / 4 vertices.
    assert 2 * 2 * 1024 * 0.9 < counts[0] <= 2 * 2 * 1024
    for finer, coarser in zip(counts[:-1], counts[1:]):
        assert 2.5 < finer / coarser < 6, counts
    for lvl, level in enumerate(mesh.levels):
        f = level.centroids.shape[0]
        assert level.adjacency.shape == (f, 3)
        assert 0 <= int(level.adjacency.min()) and int(level.adjacency.max()) < f
        if lvl:
            finer = mesh.levels[lvl - 1].centroids.shape[0]
            assert int(level.pool_index.max()) < finer
            assert level.unpool_index.shape == (finer, 3)
            torch.testing.assert_close(level.unpool_weight.sum(-1), torch.ones(finer))
    # Every point averages its incident faces: the weights of each point sum to one.
    totals = torch.zeros(2 * 1024).index_add_(0, mesh.point_index, mesh.weight)
    torch.testing.assert_close(totals, torch.ones(2 * 1024))


def test_boundary_faces_use_themselves_as_neighbours():
    # Two triangles sharing one edge: each has two boundary edges.
    uv = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    xyz = torch.cat([uv, torch.zeros(4, 1)], dim=1)[None]
    mesh = subdivnet.build_hierarchy(xyz, 1, subdivnet.SIZES["ci"])
    adjacency = mesh.levels[0].adjacency
    assert adjacency.shape == (2, 3)
    for f in range(2):
        assert sorted(adjacency[f].tolist()) == sorted([f, f, 1 - f])


def test_collinear_points_fall_back_to_one_face_per_point():
    t = torch.linspace(-1, 1, 20)
    xyz = torch.stack([t, 0.5 * t, torch.sin(3 * t)], dim=-1)[None]  # a line in (x, y)
    mesh = subdivnet.build_hierarchy(xyz, 3, subdivnet.SIZES["ci"])
    assert torch.equal(mesh.faces, torch.arange(20)[:, None].expand(-1, 3))
    model = build_backend(NAME, 0, 3, "ci").eval()
    with torch.no_grad():
        out = model(xyz)
    assert out.shape == (1, 20, 3) and torch.isfinite(out).all()


def test_points_sharing_x_y_take_their_nearest_face():
    # Two points on one camera ray (same x, y): Delaunay keeps one, the other is in no face.
    xyz, _ = random_cloud(1, 100)
    xyz[0, 1, :2] = xyz[0, 0, :2]
    mesh = subdivnet.build_hierarchy(xyz, 3, subdivnet.SIZES["ci"])
    in_faces = set(mesh.faces.flatten().tolist())
    lonely = [p for p in (0, 1) if p not in in_faces]
    assert len(lonely) == 1
    rows = mesh.point_index == lonely[0]
    assert int(rows.sum()) == 1 and float(mesh.weight[rows]) == 1.0
    with torch.no_grad():
        out = build_backend(NAME, 0, 3, "ci").eval()(xyz)
    assert torch.isfinite(out).all()


def test_a_batch_mixing_degenerate_and_small_clouds_with_normal_ones_runs():
    # ED_M's voter clouds: one with two distinct voters (padding repeats them, so no
    # triangle and identity pooling) and one so small that a level has < pool_k faces
    xyz, _ = random_cloud(3, 64)
    xyz[1] = xyz[1, :2].repeat(32, 1)
    xyz[2, 6:] = xyz[2, :6].repeat(10, 1)[:58]
    model = build_backend(NAME, 0, 3, "ci").eval()
    mesh = subdivnet.build_hierarchy(xyz, len(subdivnet.SIZES["ci"].widths), subdivnet.SIZES["ci"])
    assert all(lvl.pool_index.shape[1] == subdivnet.SIZES["ci"].pool_k for lvl in mesh.levels[1:])
    with torch.no_grad():
        batched = model(xyz)
        alone = torch.cat([model(xyz[i : i + 1]) for i in range(3)])
    assert torch.isfinite(batched).all()
    torch.testing.assert_close(batched, alone, rtol=1e-4, atol=1e-5)


def test_a_cloud_gives_the_same_output_alone_or_in_a_batch():
    torch.manual_seed(0)
    model = build_backend(NAME, 2, 4, "ci").eval()
    xyz, features = random_cloud(3, 200, 2)
    with torch.no_grad():
        batched = model(xyz, features)
        alone = model(xyz[1:2], features[1:2])
    torch.testing.assert_close(batched[1:2], alone, rtol=1e-4, atol=1e-5)


def test_paper_size_is_near_the_papers_parameter_count():
    from rcvbench.backends import PAPER_PARAMS, count_parameters

    params = count_parameters(build_backend(NAME, 0, 4, "paper"))
    assert abs(params - PAPER_PARAMS[NAME]) / PAPER_PARAMS[NAME] < 0.05
