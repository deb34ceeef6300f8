"""Points spread uniformly by area over a triangle mesh, with interpolated normals.

ICP registers the scene onto a model cloud; a model's vertices are a poor one when they
are sparse or unevenly spread (a flat face holds a handful of them), because every scene
point then pairs with a vertex several millimetres away and the point-to-plane residual
of a curved patch stays biased. Area-uniform samples make the nearest model point a
close one everywhere on the surface."""

from __future__ import annotations

import numpy as np

from rcvbench.errors import InputError


def sample_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    normals: np.ndarray | None,
    n: int,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) points uniformly distributed by area on the mesh and their (n, 3) unit normals.

    vertices: (P, 3) float, faces: (F, 3) int triangle indices into them, normals: (P, 3)
    vertex normals (interpolated barycentrically at each sample) or None (the face's own
    normal, oriented by the winding). Faces of zero area are never drawn. The same
    arguments give the same samples (numpy's default generator seeded with ``seed``).
    Float64 out."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise InputError(
            f"sample_surface: expected vertices (P, 3) and faces (F >= 1, 3), got "
            f"{v.shape} and {f.shape}"
        )
    if n < 1:
        raise InputError(f"sample_surface: n = {n!r} must be >= 1")
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    area = np.linalg.norm(cross, axis=1)
    if not area.sum() > 0:
        raise InputError("sample_surface: every face has zero area")
    rng = np.random.default_rng(seed)
    face = rng.choice(len(f), size=n, p=area / area.sum())
    u, w = rng.random(n), rng.random(n)
    outside = u + w > 1  # fold the square's far half back into the triangle
    u[outside], w[outside] = 1 - u[outside], 1 - w[outside]
    weights = np.stack([1 - u - w, u, w], axis=1)  # barycentric (a, b, c)
    corners = v[f[face]]  # (n, 3 corners, 3)
    points = (weights[:, :, None] * corners).sum(1)
    if normals is None:
        normal = cross[face]
    else:
        normal = (weights[:, :, None] * np.asarray(normals, np.float64)[f[face]]).sum(1)
        flat = np.linalg.norm(normal, axis=1) < 1e-12  # opposed vertex normals cancel
        normal[flat] = cross[face[flat]]
    return points, normal / np.linalg.norm(normal, axis=1, keepdims=True)


__all__ = ["sample_surface"]
