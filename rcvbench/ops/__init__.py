"""Point ops shared by the backends: sampling, neighbours, grouping, features, meshing.

Plain PyTorch (plus SciPy KD-trees on CPU where they are ~100x faster), device-agnostic,
chunked so memory stays bounded at N = 2^15. Coordinate-only structures (FPS centres, kNN,
ball query, interpolation indices) carry no gradient; gathered features do.
Every op that has a fast path also has a pure torch reference (``impl="torch"``).
"""

from rcvbench.ops.grouping import gather, group, interpolate
from rcvbench.ops.neighbors import ball_query, knn
from rcvbench.ops.sampling import fps, fps_reference

__all__ = ["fps", "fps_reference", "knn", "ball_query", "gather", "group", "interpolate"]
