"""Pose from keypoints: least-squares rigid fit (Horn / Umeyama) and ICP refinement.

Poses are model-to-camera, ``x_cam = R @ x_model + t``, metres.

- :func:`fit_rigid`: the rotation and translation that best map K >= 3 source points onto
  their K destination points in the (weighted) least-squares sense, via the SVD of the
  cross-covariance (Umeyama 1991; the closed form Horn's quaternion method also reaches).
  The sign correction makes it reflection-safe: R is always a proper rotation.
- :func:`icp`: open3d's point-to-point or point-to-plane ICP from an initial pose, with the
  maximum correspondence distance a fraction of the object diameter. It runs on one thread:
  open3d's multithreaded reductions sum in a varying order, so the same call could return
  poses a few ulps apart, and ICP's iterations grew that over a test split (an ADD-S AUC
  of 23.11, 23.13, 23.25 in three evaluations of one network).
  A partial voter cloud takes milliseconds either way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from rcvbench.errors import InputError

ICP_MODES = ("point_to_point", "point_to_plane")
_DEGENERATE = 1e-6  # relative singular value under which a point set counts as collinear


def as_float64(x, name: str) -> np.ndarray:
    """``x`` (torch or array-like) as a float64 numpy array; InputError naming ``name``."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a numeric array, got {type(x).__name__}") from None


def _check_points(x: np.ndarray, name: str) -> None:
    if x.ndim != 2 or x.shape[1] != 3:
        raise InputError(f"{name}: expected shape (N, 3), got {x.shape}")
    if not np.isfinite(x).all():
        raise InputError(f"{name}: contains NaN or infinite coordinates")


def _spread_ok(centred: np.ndarray, w: np.ndarray) -> bool:
    """False when the weighted points are coincident or collinear (rank < 2)."""
    s = np.linalg.svd(centred * np.sqrt(w)[:, None], compute_uv=False)
    return bool(s[0] > 0 and s[1] > _DEGENERATE * s[0])


def fit_rigid(src, dst, weights=None):
    """Least-squares rigid transform mapping src onto dst: dst_k ~ R @ src_k + t.

    src: (K, 3), dst: (K, 3) corresponding points, K >= 3 (torch or numpy).
    weights: (K,) non-negative, or None for equal weights.
    Returns (R (3, 3), t (3,)) with det(R) = +1, as torch tensors on src's device and
    dtype when src is a tensor, else float64 numpy arrays.
    Raises InputError on mismatched shapes, K < 3, NaNs, bad weights, or coincident /
    collinear points (where the rotation about their line is not determined).
    """
    like = src if isinstance(src, torch.Tensor) else None
    p, q = as_float64(src, "src"), as_float64(dst, "dst")
    _check_points(p, "src")
    _check_points(q, "dst")
    if p.shape != q.shape:
        raise InputError(f"dst: shape {q.shape} does not match src {p.shape}")
    if p.shape[0] < 3:
        raise InputError(f"src: a rigid fit needs K >= 3 point pairs, got {p.shape[0]}")
    w = np.ones(p.shape[0]) if weights is None else as_float64(weights, "weights")
    if w.shape != (p.shape[0],) or not np.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
        raise InputError(
            f"weights: expected ({p.shape[0]},) finite values >= 0 with a positive sum, "
            f"got shape {w.shape}"
        )
    w = w / w.sum()
    p_mean, q_mean = w @ p, w @ q
    pc, qc = p - p_mean, q - q_mean
    if not _spread_ok(pc, w):
        raise InputError("src: keypoints are coincident or collinear; the pose is not determined")
    if not _spread_ok(qc, w):
        raise InputError("dst: keypoints are coincident or collinear; the pose is not determined")
    cov = (qc * w[:, None]).T @ pc  # sum_k w_k q_k p_k^T
    u, _, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0  # flip the weakest axis on a reflection
    rot = u @ np.diag([1.0, 1.0, d]) @ vt
    trans = q_mean - rot @ p_mean
    if like is not None:
        dtype = like.dtype if like.dtype.is_floating_point else torch.float32
        return (
            torch.as_tensor(rot, dtype=dtype, device=like.device),
            torch.as_tensor(trans, dtype=dtype, device=like.device),
        )
    return rot, trans


@dataclass(frozen=True)
class IcpResult:
    """Refined pose and open3d's fit statistics.

    R: (3, 3) float64, t: (3,) float64 metres, model to camera.
    fitness: share of source points with a correspondence within the max distance.
    rmse: RMS distance of those correspondences, metres.
    """

    R: np.ndarray
    t: np.ndarray
    fitness: float
    rmse: float


def icp(
    src_points,
    dst_points,
    R0,
    t0,
    diameter: float,
    mode: str = "point_to_plane",
    max_corr_rel: float = 0.1,
    iterations: int = 30,
    src_normals=None,
    robust_rel: float = 0.0,
) -> IcpResult:
    """Refine a model-to-camera pose with ICP (open3d ``registration_icp``).

    src_points: (P, 3) model points, model frame, metres.
    dst_points: (Q, 3) scene points, camera frame, metres (the predicted foreground).
    R0: (3, 3), t0: (3,) initial model-to-camera pose.
    diameter: object diameter, metres; max correspondence distance = max_corr_rel * it.
    mode: "point_to_point" or "point_to_plane".
    iterations: maximum ICP iterations.
    src_normals: (P, 3) model normals for point-to-plane; estimated from the model points
        (12 nearest neighbours) when None.
    robust_rel: > 0, point-to-plane only: each residual weighted by Tukey's biweight with
        scale robust_rel * diameter (residuals beyond it weigh 0); 0: least squares.

    The scene is registered onto the model, not the other way round: every scene point
    has a true counterpart on the model, while most model points (the far side, the
    occluded part) have none in a partial view. The planes are the model's, which are
    exact, rather than normals estimated on a sparse scene sample. fitness is the share of
    scene points with a model point within the max distance; rmse their RMS distance. A
    run that finds no correspondence at all returns the initial pose unchanged.
    """
    from rcvbench._open3d import open3d as o3d  # heavy import, only where ICP is used

    src, dst = as_float64(src_points, "src_points"), as_float64(dst_points, "dst_points")
    _check_points(src, "src_points")
    _check_points(dst, "dst_points")
    if src.shape[0] == 0 or dst.shape[0] == 0:
        raise InputError(f"icp: empty point set (src {src.shape[0]}, dst {dst.shape[0]} points)")
    rot0, trans0 = as_float64(R0, "R0"), as_float64(t0, "t0").reshape(-1)
    if rot0.shape != (3, 3) or trans0.shape != (3,):
        raise InputError(f"R0/t0: expected (3, 3) and (3,), got {rot0.shape} and {trans0.shape}")
    if mode not in ICP_MODES:
        raise InputError(f"mode: {mode!r} is not one of {', '.join(ICP_MODES)}")
    if robust_rel < 0 or (robust_rel > 0 and mode != "point_to_plane"):
        raise InputError(
            f"robust_rel: {robust_rel!r} must be >= 0, and > 0 only with point_to_plane "
            f"(mode is {mode!r})"
        )
    if not (np.isfinite(diameter) and diameter > 0):
        raise InputError(f"diameter: {diameter!r} must be a finite number > 0 (metres)")
    if not (max_corr_rel > 0 and isinstance(iterations, int) and iterations >= 1):
        raise InputError(
            f"icp: max_corr_rel = {max_corr_rel!r} must be > 0 and iterations = "
            f"{iterations!r} an int >= 1"
        )
    model = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
    scene = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(dst))
    if mode == "point_to_plane":
        if src_normals is not None:
            model.normals = o3d.utility.Vector3dVector(as_float64(src_normals, "src_normals"))
        else:
            model.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=min(12, len(src))))
        reg = o3d.pipelines.registration
        kernel = reg.TukeyLoss(k=robust_rel * diameter) if robust_rel > 0 else reg.L2Loss()
        method = reg.TransformationEstimationPointToPlane(kernel)
    else:
        method = o3d.pipelines.registration.TransformationEstimationPointToPoint()
    T0 = np.eye(4)
    T0[:3, :3], T0[:3, 3] = rot0, trans0
    threads = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)  # one summation order: the same call, the same pose
    try:
        result = o3d.pipelines.registration.registration_icp(
            scene,
            model,
            max_corr_rel * diameter,
            np.linalg.inv(T0),  # camera -> model
            method,
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=iterations),
        )
    finally:
        o3d.utility.set_max_threads(threads)
    if result.fitness == 0.0:
        return IcpResult(R=rot0.copy(), t=trans0.copy(), fitness=0.0, rmse=0.0)
    T = np.linalg.inv(np.asarray(result.transformation))
    return IcpResult(
        R=T[:3, :3].copy(),
        t=T[:3, 3].copy(),
        fitness=float(result.fitness),
        rmse=float(result.inlier_rmse),
    )


__all__ = ["fit_rigid", "icp", "IcpResult", "ICP_MODES"]
