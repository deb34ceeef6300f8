"""Evaluation metrics: ADD, ADD-S, ADD(S), correctness, AUC (VOCap), VCS, IoU/mIoU.

Pose metrics follow bop_toolkit's ``pose_error`` argument order
``(R_est, t_est, R_gt, t_gt, pts)``; points and results are in metres. Inputs may be
numpy arrays or torch tensors; results are Python floats (or numpy arrays where said).

- ADD:   mean_p | (R_est p + t_est) - (R_gt p + t_gt) |.
- ADD-S: for each GT-posed point the nearest estimate-posed point (KD-tree), averaged over
  the GT points (bop_toolkit's direction).
- ADD(S): ADD-S for symmetric objects (BOP ``models_info`` lists symmetries), else ADD.
- correct: error < frac * diameter, strictly (paper: frac = 0.1).
- AUC: the YCB-Video toolbox's VOCap over errors, max threshold 0.1 m.
- VCS (paper Sec. "Voter Confidence Score"): share of (voter, keypoint) radii with
  |r - r_hat| <= rho.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from rcvbench.errors import InputError
from rcvbench.pose import as_float64


def _pose(R, t, which: str) -> tuple[np.ndarray, np.ndarray]:
    rot, trans = as_float64(R, f"R_{which}"), as_float64(t, f"t_{which}").reshape(-1)
    if rot.shape != (3, 3) or trans.shape != (3,):
        raise InputError(
            f"R_{which}/t_{which}: expected (3, 3) and (3,) (or (3, 1)), "
            f"got {rot.shape} and {as_float64(t, 't').shape}"
        )
    return rot, trans


def _posed(R_est, t_est, R_gt, t_gt, pts) -> tuple[np.ndarray, np.ndarray]:
    """Model points under the estimated and the GT pose: two (P, 3)."""
    re, te = _pose(R_est, t_est, "est")
    rg, tg = _pose(R_gt, t_gt, "gt")
    p = as_float64(pts, "pts")
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0:
        raise InputError(f"pts: expected a non-empty (P, 3) array of model points, got {p.shape}")
    return p @ re.T + te, p @ rg.T + tg


def add(R_est, t_est, R_gt, t_gt, pts) -> float:
    """ADD: mean distance between corresponding model points, metres. pts: (P, 3)."""
    est, gt = _posed(R_est, t_est, R_gt, t_gt, pts)
    return float(np.linalg.norm(est - gt, axis=1).mean())


def adds(R_est, t_est, R_gt, t_gt, pts) -> float:
    """ADD-S: mean over GT-posed points of the distance to the nearest estimate-posed
    point (cKDTree), metres. pts: (P, 3). Always <= ADD."""
    est, gt = _posed(R_est, t_est, R_gt, t_gt, pts)
    dist, _ = cKDTree(est).query(gt, k=1)
    return float(dist.mean())


def adds_or_add(R_est, t_est, R_gt, t_gt, pts, symmetric: bool) -> float:
    """ADD(S): ADD-S when the object is symmetric, else ADD. pts: (P, 3), metres."""
    fn = adds if symmetric else add
    return fn(R_est, t_est, R_gt, t_gt, pts)


add_s_auto = adds_or_add  # the paper's "ADD(S)" under its usual name


def is_correct(err, diameter: float, frac: float = 0.1):
    """err < frac * diameter (strict). err: float or array -> bool or bool array."""
    if not (np.isfinite(diameter) and diameter > 0):
        raise InputError(f"diameter: {diameter!r} must be a finite number > 0 (metres)")
    e = as_float64(err, "err")
    out = e < frac * diameter
    return bool(out) if out.ndim == 0 else out


def auc(errors_m, max_threshold: float = 0.1) -> float:
    """Area under the accuracy-vs-threshold curve on [0, max_threshold], in [0, 1].

    Exactly the YCB-Video toolbox's VOCap: errors above the threshold count in n but add
    no area; the sorted finite errors d_1 <= ... <= d_m give accuracy j / n at d_j and
    each interval (d_{j-1}, d_j] is a rectangle of its right end's accuracy, the last
    one (d_m, max_threshold] of m / n; equal errors add their rectangle once, at the
    first of them. Empty input -> 0. errors_m: (N,) metres, >= 0.
    """
    e = as_float64(errors_m, "errors_m").reshape(-1)
    if np.isnan(e).any() or (e < 0).any():
        raise InputError("errors_m: errors must be >= 0 and not NaN")
    if not max_threshold > 0:
        raise InputError(f"max_threshold: {max_threshold!r} must be > 0")
    n = e.shape[0]
    d = np.sort(np.where(e > max_threshold, np.inf, e))
    accuracy = np.arange(1, n + 1) / n
    finite = np.isfinite(d)
    rec, prec = d[finite], accuracy[finite]
    if rec.shape[0] == 0:
        return 0.0
    mrec = np.concatenate([[0.0], rec, [max_threshold]])
    mpre = np.maximum.accumulate(np.concatenate([[0.0], prec, [prec[-1]]]))
    i = np.nonzero(mrec[1:] != mrec[:-1])[0] + 1
    return float(np.sum((mrec[i] - mrec[i - 1]) * mpre[i]) / max_threshold)


def vcs(r, r_hat, rho: float, mask=None) -> float:
    """Voter Confidence Score: M' / M over every valid (voter m, keypoint i) pair.

    r, r_hat: (M, K) GT and predicted radii, metres (or (M,) for one keypoint).
    rho: voxel edge, metres; a radius is correct when |r - r_hat| <= rho.
    mask: (M,) bool valid voters (or (M, K)); None: all. Counting over all M x K pairs
    means every keypoint's radii weigh the same, as in the paper's eps_{m,i}.
    No valid pair (M = 0 or an all-False mask) -> NaN.
    """
    a, b = as_float64(r, "r"), as_float64(r_hat, "r_hat")
    if a.shape != b.shape or a.ndim not in (1, 2):
        raise InputError(f"r_hat: shape {b.shape} must equal r's shape {a.shape}, (M,) or (M, K)")
    if a.ndim == 1:
        a, b = a[:, None], b[:, None]
    keep = np.ones(a.shape, dtype=bool)
    if mask is not None:
        m = np.asarray(mask.detach().cpu() if isinstance(mask, torch.Tensor) else mask)
        if m.dtype != bool or m.shape not in ((a.shape[0],), a.shape):
            raise InputError(f"mask: expected bool ({a.shape[0]},) or {a.shape}, got {m.shape}")
        keep = np.broadcast_to(m[:, None] if m.ndim == 1 else m, a.shape)
    if not keep.any():
        return float("nan")  # no valid voter (e.g. an empty foreground): undefined, not 0
    if np.isnan(a[keep]).any() or np.isnan(b[keep]).any():
        raise InputError("vcs: radii contain NaN")
    return float((np.abs(a - b)[keep] <= rho).mean())


def _masks(pred, gt) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pred.detach().cpu() if isinstance(pred, torch.Tensor) else pred)
    g = np.asarray(gt.detach().cpu() if isinstance(gt, torch.Tensor) else gt)
    if p.dtype != bool or g.dtype != bool or p.shape != g.shape:
        raise InputError(
            f"pred/gt: expected two bool arrays of one shape, got {p.shape} "
            f"{p.dtype} and {g.shape} {g.dtype}"
        )
    return p.reshape(-1), g.reshape(-1)


def iou(pred, gt) -> float:
    """Foreground IoU |pred & gt| / |pred | gt|; 1.0 when both are empty. (N,) bool."""
    p, g = _masks(pred, gt)
    union = np.count_nonzero(p | g)
    return 1.0 if union == 0 else np.count_nonzero(p & g) / union


def miou(pred, gt) -> float:
    """Mean of the foreground IoU and the background IoU (per-point segmentation, two
    classes). pred, gt: (N,) bool."""
    p, g = _masks(pred, gt)
    return 0.5 * (iou(p, g) + iou(~p, ~g))


def keypoint_error_mm(est, gt) -> np.ndarray:
    """Euclidean error of each keypoint, millimetres. est, gt: (K, 3) metres -> (K,)."""
    a, b = as_float64(est, "est"), as_float64(gt, "gt")
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"est/gt: expected two (K, 3) arrays, got {a.shape} and {b.shape}")
    return np.linalg.norm(a - b, axis=1) * 1000.0


__all__ = [
    "add",
    "adds",
    "adds_or_add",
    "add_s_auto",
    "is_correct",
    "auc",
    "vcs",
    "iou",
    "miou",
    "keypoint_error_mm",
]
