"""The objects: textureless compound meshes of open3d primitives, shaped and sized like
LINEMOD's (a recipe each for obj 1-8, random compounds beyond), in BOP's model units (mm)."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull

from rcvbench._open3d import open3d as o3d


@dataclass(frozen=True)
class SynthObject:
    """One generated object, in BOP's model units (millimetres, centred on its bbox).

    vertices: (P, 3) float32 mm.  normals: (P, 3) float32.  faces: (F, 3) int32.
    symmetries_discrete: list of flattened 4x4 (translation mm), as models_info.json.
    symmetries_continuous: list of {"axis": [3], "offset": [3] mm}.
    """

    obj_id: int
    name: str
    vertices: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    diameter: float
    symmetries_discrete: list[list[float]] = field(default_factory=list)
    symmetries_continuous: list[dict[str, list[float]]] = field(default_factory=list)


def _rot(rx: float, ry: float, rz: float) -> np.ndarray:
    return o3d.geometry.get_rotation_matrix_from_xyz(np.radians([rx, ry, rz]))


def _box_mesh(sx: float, sy: float, sz: float) -> o3d.geometry.TriangleMesh:
    """A centred box with 4 vertices per face, so vertex normals stay face normals."""
    h = np.array([sx, sy, sz]) / 2
    verts, tris = [], []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        for sign in (-1.0, 1.0):
            n = len(verts)
            for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis], p[u], p[v] = sign * h[axis], du * h[u], dv * h[v]
                verts.append(p)
            for tri in ((n, n + 1, n + 2), (n, n + 2, n + 3)):
                a, b, c = (verts[i] for i in tri)
                # The box is convex and centred: a face normal must point away from 0.
                outward = np.dot(np.cross(b - a, c - a), a + b + c) > 0
                tris.append(tri if outward else (tri[0], tri[2], tri[1]))
    return o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.array(verts)), o3d.utility.Vector3iVector(np.array(tris))
    )


def part(kind: str, *size: float, at=(0.0, 0.0, 0.0), rot=(0.0, 0.0, 0.0)):
    """One primitive, centred at ``at`` after rotating by xyz Euler angles ``rot`` (deg).

    kinds: box (sx, sy, sz) | cyl (r, h; axis z) | sphere (r) | ellipsoid (rx, ry, rz) |
    cone (r, h; axis z, apex up) | torus (R, r; in the xy plane).
    """
    if kind == "box":
        m = _box_mesh(*size)
    elif kind == "cyl":
        m = o3d.geometry.TriangleMesh.create_cylinder(size[0], size[1], resolution=32, split=1)
    elif kind == "sphere":
        m = o3d.geometry.TriangleMesh.create_sphere(size[0], resolution=16)
    elif kind == "ellipsoid":
        m = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=16)
        m.vertices = o3d.utility.Vector3dVector(np.asarray(m.vertices) * np.array(size))
    elif kind == "cone":
        m = o3d.geometry.TriangleMesh.create_cone(size[0], size[1], resolution=32, split=1)
        m.translate((0.0, 0.0, -size[1] / 2))
    elif kind == "torus":
        m = o3d.geometry.TriangleMesh.create_torus(
            size[0], size[1], radial_resolution=32, tubular_resolution=12
        )
    else:
        raise ValueError(f"unknown primitive {kind!r}")
    m.rotate(_rot(*rot), center=(0.0, 0.0, 0.0))
    m.translate(at)
    return m


# name, target diameter (mm), parts, symmetry ("none" | "discrete_z180" | "continuous_z").
# Each recipe's parts are in millimetres, z up; the mesh is rescaled to the diameter.
# fmt: off
RECIPES: list[tuple[str, float, list, str]] = [
    ("driller", 230.0, [
        ("box", (120, 55, 65), (10, 0, 150), (0, 0, 0)),
        ("cyl", (18, 40), (90, 0, 160), (0, 90, 0)),
        ("cone", (12, 28), (122, 0, 160), (0, 90, 0)),
        ("box", (45, 45, 110), (-25, 0, 75), (0, 15, 0)),
        ("box", (90, 65, 35), (-15, 0, 17), (0, 0, 0)),
    ], "none"),
    ("can", 185.0, [
        ("cyl", (50, 140), (0, 0, 0), (0, 0, 0)),
        ("torus", (46, 4), (0, 0, 70), (0, 0, 0)),
        ("cyl", (44, 8), (0, 0, 72), (0, 0, 0)),
    ], "continuous_z"),
    ("glue", 175.0, [
        ("box", (110, 60, 130), (0, 0, 0), (0, 0, 0)),
        ("cyl", (12, 20), (30, 12, 75), (0, 0, 0)),
        ("cyl", (12, 20), (-30, -12, 75), (0, 0, 0)),
    ], "discrete_z180"),
    ("duck", 130.0, [
        ("ellipsoid", (60, 42, 38), (0, 0, 38), (0, 0, 0)),
        ("sphere", (28,), (40, 0, 92), (0, 0, 0)),
        ("cone", (10, 28), (78, 0, 92), (0, 90, 0)),
        ("cone", (14, 24), (-62, 0, 55), (0, -60, 0)),
    ], "none"),
    ("lamp", 245.0, [
        ("cyl", (55, 20), (0, 0, 10), (0, 0, 0)),
        ("cyl", (8, 150), (25, 0, 95), (0, -10, 0)),
        ("sphere", (10,), (12, 0, 170), (0, 0, 0)),
        ("cyl", (6, 90), (50, 0, 175), (0, 60, 0)),
        ("cone", (40, 50), (88, 0, 160), (0, 150, 0)),
    ], "none"),
    ("cat", 160.0, [
        ("ellipsoid", (55, 35, 40), (0, 0, 45), (0, 0, 0)),
        ("sphere", (30,), (55, 0, 90), (0, 0, 0)),
        ("cone", (10, 22), (60, 14, 122), (0, 0, 0)),
        ("cone", (10, 22), (60, -14, 122), (0, 0, 0)),
        ("cyl", (7, 80), (-65, 0, 70), (0, -40, 0)),
        ("cyl", (8, 30), (30, 18, 12), (0, 0, 0)),
        ("cyl", (8, 30), (-30, -18, 12), (0, 0, 0)),
        ("cyl", (8, 30), (30, -18, 12), (0, 0, 0)),
        ("cyl", (8, 30), (-30, 18, 12), (0, 0, 0)),
    ], "none"),
    ("mug", 150.0, [
        ("cyl", (45, 100), (0, 0, 50), (0, 0, 0)),
        ("torus", (28, 7), (50, 0, 50), (90, 0, 0)),
    ], "none"),
    ("benchvise", 250.0, [
        ("box", (160, 80, 30), (0, 0, 15), (0, 0, 0)),
        ("box", (30, 80, 70), (-55, 0, 65), (0, 0, 0)),
        ("box", (30, 80, 60), (35, 0, 60), (0, 0, 0)),
        ("cyl", (10, 140), (10, 0, 60), (0, 90, 0)),
        ("cyl", (6, 100), (85, 0, 60), (90, 0, 0)),
        ("sphere", (9,), (85, 50, 60), (0, 0, 0)),
        ("sphere", (9,), (85, -50, 60), (0, 0, 0)),
    ], "none"),
]
# fmt: on

_KINDS = ("box", "cyl", "sphere", "ellipsoid", "cone", "torus")


def _random_parts(rng: np.random.Generator, n: int, size: tuple[float, float]) -> list:
    """n random primitives (mm) near the origin, for extra objects and distractors."""
    parts = []
    for _ in range(n):
        kind = _KINDS[rng.integers(len(_KINDS))]
        s = rng.uniform(*size, 3)
        dims = {
            "box": (s[0], s[1], s[2]),
            "cyl": (s[0] / 2, s[1]),
            "sphere": (s[0] / 2,),
            "ellipsoid": tuple(s / 2),
            "cone": (s[0] / 2, s[1]),
            "torus": (s[0] / 2, max(s[1] / 8, 3.0)),
        }[kind]
        at = tuple(rng.uniform(-0.4, 0.4, 3) * size[1])
        rot = tuple(rng.uniform(0, 360, 3))
        parts.append((kind, dims, at, rot))
    return parts


def _build(parts: list) -> o3d.geometry.TriangleMesh:
    mesh = o3d.geometry.TriangleMesh()
    for kind, dims, at, rot in parts:
        mesh += part(kind, *dims, at=at, rot=rot)
    return mesh


def _densify(
    mesh: o3d.geometry.TriangleMesh, max_edge_mm: float = 12.0, max_vertices: int = 6000
) -> o3d.geometry.TriangleMesh:
    """Midpoint-subdivide until the mean edge is below ``max_edge_mm`` (or the mesh would
    pass ``max_vertices``). The surface is unchanged; its vertices become the model points
    ADD/ADD-S use, as BOP's scanned models' do. They stay sparser than a scan's (570-2,826
    for these objects), so ICP registers onto area-uniform samples of the mesh instead
    (``eval.icp_model_points``)."""
    while True:
        v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
        edges = np.linalg.norm(v[f] - v[np.roll(f, 1, axis=1)], axis=-1)
        if edges.mean() < max_edge_mm or 4 * len(v) > max_vertices:
            return mesh
        mesh = mesh.subdivide_midpoint(1)


def diameter_of(vertices: np.ndarray) -> float:
    """Largest distance between two vertices (BOP's ``diameter``). vertices: (P, 3)."""
    hull = vertices[ConvexHull(vertices).vertices].astype(np.float64)
    d2 = ((hull[:, None, :] - hull[None, :, :]) ** 2).sum(-1)
    return float(np.sqrt(d2.max()))


@functools.lru_cache(maxsize=64)
def make_object(obj_id: int) -> SynthObject:
    """Object ``obj_id`` (1-based): a recipe for 1-8, a random compound beyond (cached:
    objects do not depend on the seed)."""
    if obj_id <= len(RECIPES):
        name, target, parts, sym = RECIPES[obj_id - 1]
    else:
        rng = np.random.default_rng([7, obj_id])
        name, target, sym = f"compound{obj_id}", float(rng.uniform(120, 240)), "none"
        parts = _random_parts(rng, int(rng.integers(3, 6)), (30.0, 110.0))
    mesh = _build(parts)
    v = np.asarray(mesh.vertices)
    centre = (v.min(0) + v.max(0)) / 2  # BOP models are centred on their bounding box
    scale = target / diameter_of(v)
    mesh.vertices = o3d.utility.Vector3dVector((v - centre) * scale)
    mesh = _densify(mesh)
    mesh.compute_vertex_normals()
    vertices = np.asarray(mesh.vertices).astype(np.float32)
    discrete, continuous = [], []
    # The recipe's symmetry axis is its z axis through its origin, now at -centre * scale.
    axis_point = -centre * scale
    if sym == "discrete_z180":
        R = np.diag([-1.0, -1.0, 1.0])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, axis_point - R @ axis_point
        discrete.append([round(float(x), 6) for x in T.reshape(-1)])
    elif sym == "continuous_z":
        continuous.append(
            {"axis": [0.0, 0.0, 1.0], "offset": [round(float(x), 6) for x in axis_point]}
        )
    return SynthObject(
        obj_id=obj_id,
        name=name,
        vertices=vertices,
        normals=np.asarray(mesh.vertex_normals, np.float32),
        faces=np.asarray(mesh.triangles, np.int32),
        diameter=diameter_of(vertices),
        symmetries_discrete=discrete,
        symmetries_continuous=continuous,
    )
