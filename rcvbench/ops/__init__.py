"""Point ops shared by the backends: sampling, neighbours, grouping, features, meshing.

Plain PyTorch (plus SciPy KD-trees on CPU where they are ~100x faster), device-agnostic,
chunked so memory stays bounded at N = 2^15. Coordinate-only structures (FPS centres, kNN,
ball query, interpolation indices, normals, PPF/FPFH inputs) carry no gradient; gathered
features do. Every op with a fast path also has a pure torch reference (``impl="torch"``).

Those coordinate-only results are memoised per batch element while the coordinates stay the
same (training samples, epoch after epoch): :mod:`rcvbench.ops.cache` says how, and how to
turn it off (``RCVBENCH_OPS_CACHE=0``, ``cache.disabled()``) or empty it (``cache.clear()``).
"""

from rcvbench.ops import cache
from rcvbench.ops.features import estimate_normals, fpfh, ppf
from rcvbench.ops.grouping import gather, group, interpolate, max_pool
from rcvbench.ops.mesh import (
    face_adjacency,
    faces_to_points,
    triangulate_delaunay,
    triangulate_grid,
)
from rcvbench.ops.neighbors import ball_query, knn
from rcvbench.ops.sampling import fps, fps_reference

__all__ = [
    "cache",
    "fps",
    "fps_reference",
    "knn",
    "ball_query",
    "gather",
    "group",
    "interpolate",
    "max_pool",
    "estimate_normals",
    "ppf",
    "fpfh",
    "triangulate_grid",
    "triangulate_delaunay",
    "face_adjacency",
    "faces_to_points",
]
