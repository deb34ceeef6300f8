"""What a detailed frame holds (:class:`FrameDetail`) and which frames get detail."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rcvbench.errors import InputError

Pose = tuple[Any, Any]  # (R (3,3), t (3,)), model-to-camera, metres


@dataclass
class AccumulatorGrid:
    """One keypoint's radial accumulator (DESIGN.md, "Radial voting, precisely").

    counts: (X, Y, Z) vote counts; origin: (3,) camera-frame centre of voxel [0, 0, 0];
    rho: voxel edge in metres. Voxel [i, j, k] has centre ``origin + rho * (i, j, k)``.
    """

    counts: Any
    origin: Any
    rho: float


@dataclass
class FrameDetail:
    """The full 3D state of one evaluated (frame, object); camera frame, metres.

    K: (3, 3) intrinsics. points: (N, 3) scene points; probs: (N,) predicted foreground
    probability; gt_labels: (N,) int GT class ids (0 background, 1 target). voters: (M, 3)
    foreground points that voted. accumulators: one :class:`AccumulatorGrid` per keypoint.
    keypoints_gt / keypoints_est: (K, 3). model_points: (P, 3) in the model frame (at most
    ``MAX_MODEL_POINTS`` are logged, strided). pose_*: (R (3, 3), t (3,)) model-to-camera.
    depth: (H, W) metres, 0 where invalid. label: free text shown with the frame.
    """

    K: Any
    points: Any
    probs: Any = None
    gt_labels: Any = None
    voters: Any = None
    accumulators: Sequence[AccumulatorGrid] | None = None
    keypoints_gt: Any = None
    keypoints_est: Any = None
    model_points: Any = None
    pose_gt: Pose | None = None
    pose_est: Pose | None = None
    pose_icp: Pose | None = None
    depth: Any = None
    label: str = ""


def _array(x: Any, dtype: Any, shape: tuple[int | None, ...], name: str) -> np.ndarray:
    """A fresh contiguous numpy copy of ``x`` (numpy or torch), checked against ``shape``."""
    if hasattr(x, "detach"):  # a torch tensor, on any device; no torch import needed
        x = x.detach().cpu().numpy()
    a = np.array(x, dtype=dtype, copy=True, order="C")
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
        raise InputError(f"FrameDetail.{name}: expected shape {want}, got {a.shape}")
    return a


def _pose(pose: Pose, name: str) -> tuple[np.ndarray, np.ndarray]:
    R, t = pose
    return _array(R, np.float32, (3, 3), f"{name} R"), _array(t, np.float32, (3,), f"{name} t")


# --- which frames get detail -------------------------------------------------------------


def select_detail_frames(
    adds: Mapping[int, float] | Sequence[float],
    first: int = 10,
    worst: int = 5,
    best: int = 0,
    scores: Mapping[int, float] | Sequence[float] | None = None,
) -> set[int]:
    """The frame indices that get full 3D detail: the ``first`` lowest indices, then among
    the others the ``worst`` by ADD and the ``best`` by ``scores`` (ADD(S) error; default
    ``adds``).

    adds, scores: error (metres) per frame index, as a mapping or a sequence (index =
    position). A NaN or None error (no pose) counts as worse than any number; ties go to
    the lower index. This is what ``evaluate`` details while it streams the frames.
    """

    def pairs(errors):
        items = sorted(errors.items() if isinstance(errors, Mapping) else enumerate(errors))
        return [(int(i), np.nan if e is None else float(e)) for i, e in items]

    items = pairs(adds)
    chosen = {i for i, _ in items[: max(first, 0)]}
    rest = [ie for ie in items if ie[0] not in chosen]
    by_error = sorted(rest, key=lambda ie: (-np.inf if np.isnan(ie[1]) else -ie[1], ie[0]))
    picked = {i for i, _ in by_error[: max(worst, 0)]}
    rest_scores = [ie for ie in pairs(adds if scores is None else scores) if ie[0] not in chosen]
    by_score = sorted(rest_scores, key=lambda ie: (np.inf if np.isnan(ie[1]) else ie[1], ie[0]))
    picked.update(i for i, _ in by_score[: max(best, 0)])
    return chosen | picked
