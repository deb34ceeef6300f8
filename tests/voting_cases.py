"""Realistic radial-voting inputs, shared by tests/test_voting.py and the voting benchmarks.

A depth camera sees one side of an object, so the voters are the camera-facing half of an
object surface (an ellipsoid of ~0.2 m at ~0.85 m from the camera at the origin), and the
K keypoints lie 0.15-0.3 m from the object's centre (dispersed keypoints, DESIGN.md). The
radii are the true voter-keypoint distances, then optionally Gaussian noise (a regressor's
error) and a fraction of outlier voters: half get a random radius, half are displaced (a
background point let through by the segmentation) and keep the radius of the point they
replace.
"""

from __future__ import annotations

import torch


def one_sided_case(
    m: int = 1024,
    k: int = 3,
    sigma: float = 0.0,
    outliers: float = 0.0,
    seed: int = 0,
    size: float = 0.2,
    distance: float = 0.85,
    keypoint_range: tuple[float, float] = (0.15, 0.3),
):
    """Voters (m, 3), radii (m, k) and keypoints (k, 3), float32 metres, camera frame.

    size: the object's largest extent (metres); distance: its centre's depth.
    sigma: standard deviation of the Gaussian radius noise (metres).
    outliers: fraction of voters made outliers (random radius or displaced voter).
    """
    g = torch.Generator().manual_seed(seed)
    semi = torch.tensor([0.5, 0.35, 0.25], dtype=torch.float64) * size
    rot = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=torch.float64))[0]
    centre = torch.tensor([0.02, -0.03, distance], dtype=torch.float64)
    # sample many surface points, keep those facing the camera, then take m of them
    d = torch.randn(8 * m, 3, generator=g, dtype=torch.float64)
    unit = d / d.norm(dim=1, keepdim=True)
    local = unit * semi
    normal = unit / semi
    points = local @ rot.T + centre
    facing = ((normal @ rot.T) * points).sum(1) < 0  # normal towards the camera at 0
    points = points[facing]
    points = points[torch.randperm(points.shape[0], generator=g)[:m]]
    if points.shape[0] < m:
        raise ValueError(f"only {points.shape[0]} camera-facing points for m = {m}")
    direction = torch.randn(k, 3, generator=g, dtype=torch.float64)
    direction = direction / direction.norm(dim=1, keepdim=True)
    lo, hi = keypoint_range
    reach = lo + (hi - lo) * torch.rand(k, 1, generator=g, dtype=torch.float64)
    keypoints = centre + reach * direction
    radii = (points[:, None, :] - keypoints[None]).norm(dim=2)
    radii = radii + sigma * torch.randn(m, k, generator=g, dtype=torch.float64)
    n_out = int(round(outliers * m))
    if n_out:
        which = torch.randperm(m, generator=g)[:n_out]
        half = n_out // 2
        random_radius = which[:half]
        radii[random_radius] = torch.rand(half, k, generator=g, dtype=torch.float64) * float(
            radii.max()
        )
        displaced = which[half:]
        offset = torch.randn(n_out - half, 3, generator=g, dtype=torch.float64)
        offset = offset / offset.norm(dim=1, keepdim=True)
        step = 0.5 * size * (0.2 + torch.rand(n_out - half, 1, generator=g, dtype=torch.float64))
        points[displaced] = points[displaced] + step * offset
    return points.float(), radii.clamp(min=0).float(), keypoints.float()


CASES = {
    "exact": (0.0, 0.0),
    "sigma5mm": (0.005, 0.0),
    "sigma20mm": (0.020, 0.0),
    "sigma50mm": (0.050, 0.0),
    "exact+out10": (0.0, 0.1),
    "sigma5mm+out10": (0.005, 0.1),
    "sigma20mm+out10": (0.020, 0.1),
    "sigma50mm+out10": (0.050, 0.1),
}
"""name -> (sigma metres, outlier fraction): the benchmark's variants."""

__all__ = ["one_sided_case", "CASES"]
