"""Area-uniform samples of a model's mesh (rcvbench.data.surface, ObjectModel.surface)."""

from __future__ import annotations

import numpy as np
import pytest

from rcvbench.data.surface import sample_surface
from rcvbench.data.synth.objects import _box_mesh
from rcvbench.data.types import ObjectModel, Symmetry
from rcvbench.errors import InputError


def _box():
    """The synthetic objects' box part, 0.1 x 0.04 x 0.06 m (4 vertices per face, so its
    vertex normals are its face normals): (vertices (24, 3), faces (12, 3), normals)."""
    mesh = _box_mesh(0.1, 0.04, 0.06)
    mesh.compute_vertex_normals()
    return (
        np.asarray(mesh.vertices),
        np.asarray(mesh.triangles),
        np.asarray(mesh.vertex_normals),
    )


def _model(points, faces, normals) -> ObjectModel:
    return ObjectModel(1, points, faces, normals, 0.1, np.ones(3), -np.ones(3) / 2, Symmetry())


@pytest.mark.parametrize("with_normals", [True, False], ids=["vertex_normals", "face_normals"])
def test_samples_lie_on_the_box_faces_with_their_outward_normals(with_normals):
    v, f, n = _box()
    points, normals = sample_surface(v, f, n if with_normals else None, 5000, seed=3)
    h = v.max(0)
    on_face = np.isclose(np.abs(points), h, atol=1e-12)  # (n, 3): which face each lies on
    assert on_face.any(1).all() and (np.abs(points) <= h + 1e-12).all()
    face_axis = on_face.argmax(1)
    expected = np.zeros_like(points)
    expected[np.arange(len(points)), face_axis] = np.sign(points[np.arange(len(points)), face_axis])
    np.testing.assert_allclose(normals, expected, atol=1e-12)


def test_samples_spread_by_area():
    # two triangles side by side, the second three times the first's area
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [4, 0, 0], [4, 1, 0]], float)
    f = np.array([[0, 1, 2], [1, 3, 4]])
    points, _ = sample_surface(v, f, None, 40000, seed=0)
    in_first = points[:, 0] + points[:, 1] <= 1 + 1e-12
    assert abs(in_first.mean() - 0.25) < 0.01  # 40000 draws: sd 0.002
    # and uniformly inside one triangle: the centroid of its samples is its centroid
    np.testing.assert_allclose(points[in_first].mean(0), [1 / 3, 1 / 3, 0], atol=0.01)


def test_the_same_seed_gives_the_same_samples():
    v, f, n = _box()
    a = sample_surface(v, f, n, 100, seed=7)
    b = sample_surface(v, f, n, 100, seed=7)
    c = sample_surface(v, f, n, 100, seed=8)
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.allclose(a[0], c[0])


def test_a_mesh_it_cannot_sample_is_a_clear_error():
    v, f, n = _box()
    with pytest.raises(InputError, match="faces"):
        sample_surface(v, np.zeros((0, 3), int), n, 10)
    with pytest.raises(InputError, match="zero area"):
        sample_surface(np.zeros((3, 3)), np.array([[0, 1, 2]]), None, 10)
    with pytest.raises(InputError, match="n = 0"):
        sample_surface(v, f, n, 0)
    flat = _model(np.zeros((3, 3)), np.array([[0, 1, 2]]), None)
    with pytest.raises(InputError, match="object 1's model: .*zero area"):
        flat.surface(10)


def test_a_models_surface_is_sampled_once_and_its_vertices_stand_in_without_faces():
    v, f, n = _box()
    model = _model(v, f, n)
    first = model.surface(500)
    assert first[0].shape == (500, 3) and model.surface(500) is first  # computed once
    assert model.surface(0)[0] is v  # 0: the vertices
    bare = _model(v, None, None)
    points, normals = bare.surface(500)
    assert points is v and normals is None
