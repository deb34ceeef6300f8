"""Rerun recording of a run: the only module that imports rerun.

A run leaves one ``recording.rrd`` (application id ``rcvbench``, recording id = run id)
holding training curves, a summary of every evaluated frame, and the full 3D state of a
few selected frames (points, segmentation, voters, accumulators, keypoints, poses), so a
reviewer can see in the Rerun viewer why a frame worked or failed.

Calling it (``frame_index`` is the evaluation's row index, one per (frame, object))::

    rec = open_recorder(run_dir / "recording.rrd", run_id, config=cfg.record)
    with rec:                                          # NullRecorder when recording is off
        rec.log_epoch(epoch, "seg", loss=0.3, miou=0.8, lr=1e-3, alpha=0.8, beta=0.2)
        for i, row in enumerate(rows):                 # every evaluated frame
            rec.log_frame_summary(i, add=row.add, add_pass=row.ok, text="scene 1 frame 3")
        for i in sorted(rec.select_detail_frames(adds)):   # first N, worst M, best by ADD
            rec.log_frame_detail(i, FrameDetail(K=K, points=xyz, ...))

The worst frames are known only after all frames are evaluated, so the caller picks the
detail frames with :func:`select_detail_frames` (``rec.select_detail_frames`` uses the
run's ``record.detail_*`` counts; it returns an empty set when recording is off, so no
FrameDetail is ever built then) and either keeps FrameDetails for candidate frames or
re-runs the chosen frames. Detail for a frame may be logged before or after its summary:
the frame index is just a position on the ``frame`` timeline.

Every ``log_*`` method takes plain numpy arrays or (CPU or GPU) torch tensors and copies
them: rerun logs float32 arrays zero-copy, so a reused buffer would otherwise rewrite
frames already logged.

Where the data goes (entity paths, all declared once in :data:`PATHS`):

- ``world`` is the camera frame (metres, x right, y down, z forward): scene points are
  already there, so no transforms are logged; ``world/camera`` holds the pinhole and depth.
- scalars per frame under ``metrics/<unit>/<name>`` on the ``frame`` timeline, one plot
  per unit (``mm``, ``ratio``, ``count``, ``seconds``: from the name, see
  :meth:`EntityPaths.metric`), one text line per frame at ``log/frames``; training curves
  under ``train/<network>/<name>`` on the ``epoch`` and ``step`` timelines (switch
  timeline in the time panel to see them). ``legend`` says what each colour means.
- At a frame without detail the 3D entities are cleared, so scrubbing never shows an
  earlier frame's points as if they belonged to this one.

One file per run, several processes, and it always holds the run's whole training and its
latest evaluation: ``open_recorder(..., keep_training=True)`` (``demo``, ``eval``, a resumed
training) starts the new recording with the training curves (``train/**``, epochs and
steps) of the existing file when that holds the same run, and drops its evaluation (the
new one replaces it); :meth:`Recorder.log_history` then adds every epoch of ``history.json``
that is in neither (epochs trained by a process that died before its recording was
written). Without ``keep_training`` a fresh recording replaces the file. Two recorders of
one file must not run concurrently. Data is streamed to a hidden
``.recording.rrd.<pid>.<random>.part`` beside the target and renamed into place only after
the footer is written, so an interrupted run never leaves a half ``recording.rrd``; the
part files of dead processes (a SIGKILL) are removed when the next recorder of that file
starts. In a forked worker, open a new recorder with its own path.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rcvbench.config import RecordConfig, atomic_write_bytes
from rcvbench.errors import InputError, RecordingError

APPLICATION_ID = "rcvbench"
RECORDING_FILE = "recording.rrd"


@dataclass(frozen=True)
class EntityPaths:
    """Where each thing lives in the recording (one place, so viewers and tests agree)."""

    world: str = "world"  # the camera frame; static view coordinates and annotation context
    camera: str = "world/camera"  # Pinhole (K, resolution)
    depth: str = "world/camera/depth"  # DepthImage, millimetres as uint16
    scene: str = "world/scene"
    points: str = "world/scene/points"  # scene points, coloured by predicted probability
    gt_labels: str = "world/scene/gt"  # the same points, coloured by GT class (hidden)
    voters: str = "world/voters"  # foreground points fed to ED_M
    accumulator: str = "world/accumulator"  # kp{i}: voxels >= fraction of peak; kp{i}/peak
    keypoints: str = "world/keypoints"
    keypoints_gt: str = "world/keypoints/gt"
    keypoints_est: str = "world/keypoints/est"
    object: str = "world/object"
    object_gt: str = "world/object/gt"  # model points under the GT pose; .../box
    object_est: str = "world/object/est"  # under the estimated (keypoint-fit) pose
    object_icp: str = "world/object/icp"  # under the ICP-refined pose
    metrics: str = "metrics"  # metrics/<unit>/<name> on `frame` (see `metric`)
    train: str = "train"  # train/<network>/<name> on `epoch` and `step`
    frame_log: str = "log/frames"  # one TextLog line per frame
    legend: str = "legend"  # static TextDocument: what the colours mean

    def per_frame(self) -> tuple[str, ...]:
        """The subtrees cleared at every frame before its detail (not the camera: a Clear at
        the pinhole's own time breaks the viewer's transform tree in rerun 0.41)."""
        return (self.scene, self.voters, self.accumulator, self.keypoints, self.object)

    def metric(self, name: str) -> str:
        """Where per-frame scalar ``name`` goes: ``metrics/<unit>/<name>``, the unit from the
        name (``*_mm`` millimetres, ``*_s`` seconds, ``n_*`` counts, else a ratio in [0, 1]),
        so that each plot holds one unit and none is a flat line beside a larger one."""
        return f"{self.metrics}/{metric_unit(name)}/{name}"

    def accumulator_kp(self, i: int) -> str:
        return f"{self.accumulator}/kp{i}"

    def accumulator_peak(self, i: int) -> str:
        return f"{self.accumulator}/kp{i}/peak"

    def box(self, object_path: str) -> str:
        return f"{object_path}/box"


# Units of the per-frame plots (EntityPaths.metric), with the plot titles.
METRIC_UNITS = {
    "mm": "errors (mm)",
    "ratio": "ratios (0..1)",
    "count": "counts",
    "seconds": "time (s)",
}


def metric_unit(name: str) -> str:
    """The unit group of per-frame scalar ``name`` (see :meth:`EntityPaths.metric`)."""
    if name.endswith("_mm"):
        return "mm"
    if name.endswith("_s"):
        return "seconds"
    if name.startswith("n_"):
        return "count"
    return "ratio"


PATHS = EntityPaths()

# Colours (RGB). GT blue and estimate green as in the paper's figures.
COLOR_GT = (40, 110, 255)
COLOR_EST = (40, 200, 60)
COLOR_ICP = (235, 180, 0)
COLOR_VOTERS = (255, 120, 0)
COLOR_PEAK = (255, 0, 255)
PROB_LOW, PROB_HIGH = (70, 70, 70), (255, 40, 20)  # scene points by predicted probability
ACC_LOW, ACC_HIGH = (30, 30, 160), (255, 255, 0)  # accumulator voxels by vote count
# GT class ids of scene points: 0 background, 1 target object, other ids get viewer colours.
CLASS_LABELS = {0: ("background", (110, 110, 110)), 1: ("object", COLOR_GT)}


# Words for the colours above, for the legend (a colour added above needs its name here).
COLOR_NAMES = {
    COLOR_GT: "blue",
    COLOR_EST: "green",
    COLOR_ICP: "amber",
    COLOR_VOTERS: "orange",
    COLOR_PEAK: "magenta",
    PROB_LOW: "dark grey",
    PROB_HIGH: "red",
    ACC_LOW: "dark blue",
    ACC_HIGH: "yellow",
    CLASS_LABELS[0][1]: "grey",
}


def legend_markdown() -> str:
    """The viewer's legend (the static ``legend`` entity): what every colour means."""
    name = COLOR_NAMES.__getitem__
    classes = ", ".join(f"{label} {name(c)}" for label, c in CLASS_LABELS.values())
    return "\n".join(
        [
            "**3D view** (camera frame, metres)",
            "",
            f"- scene points: predicted foreground probability, {name(PROB_LOW)} (0) to "
            f"{name(PROB_HIGH)} (1); their hidden `gt` copy: GT class ({classes})",
            f"- voters (the foreground fed to ED_M): {name(COLOR_VOTERS)}",
            f"- accumulator voxels: votes from {name(ACC_LOW)} (few) to {name(ACC_HIGH)} "
            f"(the peak); the peak voxel: a {name(COLOR_PEAK)} box",
            f"- keypoints, object points and box: GT {name(COLOR_GT)}, estimate "
            f"{name(COLOR_EST)}, after ICP {name(COLOR_ICP)}",
            "",
            "Per-frame plots: one per unit. Training curves: pick the `epoch` or `step` timeline.",
        ]
    )


MAX_MODEL_POINTS = 2048  # model points logged per pose (strided); keeps frames small
MAX_ACCUMULATOR_VOXELS = 20_000  # per keypoint, the highest counts first


# --- what a detailed frame holds ---------------------------------------------------------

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


# --- recorders ---------------------------------------------------------------------------


def open_recorder(
    path: str | os.PathLike[str] | None,
    run_id: str,
    *,
    enabled: bool = True,
    config: RecordConfig | None = None,
    keep_training: bool = False,
) -> Recorder | NullRecorder:
    """A :class:`Recorder` writing ``path`` (``run_dir/recording.rrd``), or a :class:`NullRecorder`.

    Recording is off (NullRecorder, rerun never imported) when ``enabled`` is false, ``path``
    is None, or ``config.enabled`` is false. ``keep_training``: start from the training
    curves of the existing file when it holds the same run (see the module docstring).
    """
    config = config or RecordConfig()
    if not enabled or path is None or not config.enabled:
        return NullRecorder(config)
    return Recorder(Path(path), run_id, config, keep_training=keep_training)


class NullRecorder:
    """Recording off: the same methods as :class:`Recorder`, each doing nothing."""

    enabled = False

    def __init__(self, config: RecordConfig | None = None) -> None:
        self.config = config or RecordConfig()

    def log_step(self, step: int, network: str, **scalars: float) -> None:
        pass

    def log_epoch(self, epoch: int, network: str, **scalars: float) -> None:
        pass

    def log_history(self, network: str, rows: Sequence[Mapping[str, Any]]) -> int:
        return 0

    def log_frame_summary(
        self, frame_index: int, text: str | None = None, **scalars: float
    ) -> None:
        pass

    def log_frame_detail(self, frame_index: int, detail: FrameDetail) -> None:
        pass

    def select_detail_frames(
        self,
        adds: Mapping[int, float] | Sequence[float],
        scores: Mapping[int, float] | Sequence[float] | None = None,
    ) -> set[int]:
        return set()

    def close(self) -> None:
        pass

    def __enter__(self) -> NullRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Recorder:
    """Logs one run to ``path`` through its own ``rerun.RecordingStream`` (not the global one).

    Use as a context manager or call :meth:`close`; the file appears only on close.
    """

    enabled = True

    def __init__(
        self, path: Path, run_id: str, config: RecordConfig, keep_training: bool = False
    ) -> None:
        import rerun as rr  # the only rerun import on the recording path

        self._rr = rr
        self.path = path
        self.run_id = run_id
        self.config = config
        self._detail_frames: set[int] = set()
        self._epochs: set[tuple[str, int]] = set()  # (network, epoch) logged on `epoch`
        self._closed = False
        path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_parts(path)
        # Unique per recorder, so two recorders (or two processes) never share a part file.
        self._part = path.with_name(
            f"{_part_prefix(path)}{os.getpid()}.{uuid.uuid4().hex[:8]}.part"
        )
        self._stream = rr.RecordingStream(APPLICATION_ID, recording_id=run_id)
        self._stream.set_log_time_enabled(False)  # deterministic timelines only
        self._stream.save(self._part)
        self._stream.send_blueprint(default_blueprint())
        self._log_static()
        self.kept_training = keep_training and self._keep_training()

    # -- static context

    def _log_static(self) -> None:
        rr, s = self._rr, self._stream
        s.log(PATHS.world, rr.ViewCoordinates.RDF, static=True)
        s.log(
            PATHS.world,
            rr.AnnotationContext(
                [(cid, label, color) for cid, (label, color) in CLASS_LABELS.items()]
            ),
            static=True,
        )
        s.log(
            PATHS.legend,
            rr.TextDocument(legend_markdown(), media_type=rr.MediaType.MARKDOWN),
            static=True,
        )

    def _keep_training(self) -> bool:
        """Copy the existing file's ``train/**`` chunks into this stream when that file holds
        this run; whether it did. Its evaluation is left behind (this recording replaces it)."""
        if not self.path.is_file():
            return False
        try:
            if recording_ids(self.path) != [self.run_id]:
                return False  # another run's recording (an older config): replaced on close
            chunks = [
                chunk
                for chunk in _store(self.path).stream()
                if chunk.entity_path.startswith(f"/{PATHS.train}/")
            ]
        except RecordingError:
            return False  # unreadable: nothing of it can be kept, the new file replaces it
        for chunk in chunks:
            if "epoch" in chunk.timeline_names:
                network = chunk.entity_path[len(PATHS.train) + 2 :].rsplit("/", 1)[0]
                epochs = chunk.to_record_batch().column("epoch").to_pylist()
                self._epochs.update((network, int(e)) for e in epochs if e is not None)
        self._stream.send_chunks(chunks)
        return True

    def _at(self, timeline: str, index: int) -> None:
        # reset first: a row on `epoch` must not also carry the last `frame` or `step`.
        self._stream.reset_time()
        self._stream.set_time(timeline, sequence=int(index))

    # -- training curves

    def log_step(self, step: int, network: str, **scalars: float) -> None:
        """Training scalars (loss, lr, alpha, beta) at global ``step``: train/<network>/<name>."""
        self._at("step", step)
        self._log_scalars(f"{PATHS.train}/{network}", scalars)

    def log_epoch(self, epoch: int, network: str, **scalars: float) -> None:
        """Per-epoch scalars (losses, mIoU, VCS, lr, alpha, beta): train/<network>/<name>."""
        self._at("epoch", epoch)
        self._log_scalars(f"{PATHS.train}/{network}", scalars)
        self._epochs.add((network, int(epoch)))

    def log_history(self, network: str, rows: Sequence[Mapping[str, Any]]) -> int:
        """Log the epochs of ``rows`` (``history.json`` rows: ``epoch`` and scalars) that this
        recording does not hold yet, as :meth:`log_epoch` would have; how many it logged.

        Training resumed from a checkpoint logs only the epochs it runs itself; this adds
        the earlier ones (on the ``epoch`` timeline; their steps are not in the history)."""
        added = 0
        for row in rows:
            epoch = int(row["epoch"])
            if (network, epoch) not in self._epochs:
                self.log_epoch(epoch, network, **{k: v for k, v in row.items() if k != "epoch"})
                added += 1
        return added

    def _log_scalars(self, prefix: str | None, scalars: Mapping[str, Any]) -> None:
        for name, value in scalars.items():
            if value is not None:
                path = PATHS.metric(name) if prefix is None else f"{prefix}/{name}"
                self._stream.log(path, self._rr.Scalars(float(value)))

    # -- evaluation

    def log_frame_summary(
        self, frame_index: int, text: str | None = None, **scalars: float
    ) -> None:
        """Per-frame metrics and a text line. Each scalar goes to ``metrics/<unit>/<name>``,
        the unit read from its name (:meth:`EntityPaths.metric`: ``add_mm``, ``miou``,
        ``n_voters``, ``t_total_s``), so give names their unit.

        ``text`` defaults to the scalars written out. Call it for every evaluated frame.
        """
        self._at("frame", frame_index)
        self._log_scalars(None, scalars)
        values = " ".join(f"{k}={float(v):.4g}" for k, v in scalars.items() if v is not None)
        line = f"frame {frame_index}: {text + ' ' if text else ''}{values}".rstrip()
        self._stream.log(PATHS.frame_log, self._rr.TextLog(line, level="INFO"))
        if frame_index not in self._detail_frames:
            # No detail (yet) at this frame: show an empty scene rather than an older frame's.
            self._clear_frame()

    def _clear_frame(self) -> None:
        rr, s = self._rr, self._stream
        for path in PATHS.per_frame():
            s.log(path, rr.Clear(recursive=True))
        s.log(PATHS.depth, rr.Clear(recursive=False))

    def log_frame_detail(self, frame_index: int, detail: FrameDetail) -> None:
        """The full 3D state of one frame (:class:`FrameDetail`), before or after its summary."""
        rr, s = self._rr, self._stream
        self._at("frame", frame_index)
        # Clear first (rows at one time are ordered by logging): nothing from another frame
        # survives, and what is logged below shows even after an earlier summary's clear.
        self._clear_frame()
        self._detail_frames.add(int(frame_index))
        self._log_camera(detail)
        self._log_scene(detail)
        for i, grid in enumerate(detail.accumulators or ()):
            self._log_accumulator(i, grid)
        for name, path, color in (
            ("keypoints_gt", PATHS.keypoints_gt, COLOR_GT),
            ("keypoints_est", PATHS.keypoints_est, COLOR_EST),
        ):
            if getattr(detail, name) is not None:
                kps = _array(getattr(detail, name), np.float32, (None, 3), name)
                s.log(
                    path,
                    rr.Points3D(
                        kps,
                        colors=[color],
                        radii=[0.006],
                        labels=[f"kp{i}" for i in range(len(kps))],
                    ),
                )
        if detail.model_points is not None:
            model = _array(detail.model_points, np.float32, (None, 3), "model_points")
            model = model[:: max(1, -(-len(model) // MAX_MODEL_POINTS))]
            for name, path, color in (
                ("pose_gt", PATHS.object_gt, COLOR_GT),
                ("pose_est", PATHS.object_est, COLOR_EST),
                ("pose_icp", PATHS.object_icp, COLOR_ICP),
            ):
                if getattr(detail, name) is not None:
                    self._log_object(path, model, _pose(getattr(detail, name), name), color)

    def _log_camera(self, d: FrameDetail) -> None:
        rr, s = self._rr, self._stream
        K = _array(d.K, np.float32, (3, 3), "K")
        if d.depth is not None:
            depth = _array(d.depth, np.float32, (None, None), "depth")
            height, width = depth.shape
        else:
            width, height = round(2 * float(K[0, 2])), round(2 * float(K[1, 2]))
        s.log(
            PATHS.camera,
            rr.Pinhole(
                image_from_camera=K,
                resolution=[width, height],
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=0.05,
            ),
        )
        if d.depth is not None:
            # Millimetres as uint16: half the bytes of float32 metres, same as BOP on disk.
            mm = np.clip(np.nan_to_num(depth) * 1000.0 + 0.5, 0, 65535).astype(np.uint16)
            s.log(PATHS.depth, rr.DepthImage(mm, meter=1000.0))

    def _log_scene(self, d: FrameDetail) -> None:
        rr, s = self._rr, self._stream
        points = _array(d.points, np.float32, (None, 3), "points")
        n = len(points)
        colors = (
            None
            if d.probs is None
            else _ramp(_array(d.probs, np.float32, (n,), "probs"), PROB_LOW, PROB_HIGH)
        )
        labels = None if d.gt_labels is None else _array(d.gt_labels, np.uint16, (n,), "gt_labels")
        s.log(PATHS.points, rr.Points3D(points, colors=colors, class_ids=labels, radii=[0.0015]))
        if labels is not None:
            s.log(PATHS.gt_labels, rr.Points3D(points, class_ids=labels, radii=[0.0015]))
        if d.voters is not None:
            voters = _array(d.voters, np.float32, (None, 3), "voters")
            s.log(PATHS.voters, rr.Points3D(voters, colors=[COLOR_VOTERS], radii=[0.002]))

    def _log_accumulator(self, i: int, grid: AccumulatorGrid) -> None:
        rr, s = self._rr, self._stream
        counts = grid.counts
        counts = np.asarray(counts.detach().cpu() if hasattr(counts, "detach") else counts)
        if counts.ndim != 3:
            raise InputError(
                f"AccumulatorGrid.counts (kp{i}): expected shape (X, Y, Z), got {counts.shape}"
            )
        origin = _array(grid.origin, np.float64, (3,), f"accumulators[{i}].origin")
        rho = float(grid.rho)
        peak = counts.max() if counts.size else 0
        if peak <= 0:
            return  # no votes: nothing to show
        idx = np.argwhere(counts >= self.config.accumulator_fraction * peak)
        values = counts[tuple(idx.T)].astype(np.float32)
        if len(idx) > MAX_ACCUMULATOR_VOXELS:
            keep = np.argsort(-values, kind="stable")[:MAX_ACCUMULATOR_VOXELS]
            idx, values = idx[keep], values[keep]
        centres = (origin + rho * idx).astype(np.float32)
        s.log(
            PATHS.accumulator_kp(i),
            rr.Points3D(
                centres,
                colors=_ramp(values / float(peak), ACC_LOW, ACC_HIGH),
                radii=[rho / 2],
            ),
        )
        # The argmax voxel (ties: lowest flat index), as a box one voxel wide.
        peak_idx = np.array(np.unravel_index(np.argmax(counts), counts.shape))
        s.log(
            PATHS.accumulator_peak(i),
            rr.Boxes3D(
                centers=[(origin + rho * peak_idx).astype(np.float32)],
                half_sizes=[[rho / 2] * 3],
                colors=[COLOR_PEAK],
                labels=[f"kp{i} peak: {int(peak)} votes"],
                show_labels=False,
            ),
        )

    def _log_object(
        self,
        path: str,
        model: np.ndarray,
        pose: tuple[np.ndarray, np.ndarray],
        color: tuple[int, int, int],
    ) -> None:
        from scipy.spatial.transform import Rotation

        rr, s = self._rr, self._stream
        R, t = pose
        s.log(path, rr.Points3D(model @ R.T + t, colors=[color], radii=[0.0012]))
        lo, hi = model.min(axis=0), model.max(axis=0)
        centre = R @ ((lo + hi) / 2) + t
        quat = Rotation.from_matrix(R.astype(np.float64)).as_quat()  # (x, y, z, w) as rerun
        s.log(
            PATHS.box(path),
            rr.Boxes3D(
                centers=[centre],
                half_sizes=[(hi - lo) / 2],
                quaternions=[quat.astype(np.float32)],
                colors=[color],
            ),
        )

    def select_detail_frames(
        self,
        adds: Mapping[int, float] | Sequence[float],
        scores: Mapping[int, float] | Sequence[float] | None = None,
    ) -> set[int]:
        """:func:`select_detail_frames` with this run's ``record.detail_*`` counts."""
        c = self.config
        return select_detail_frames(adds, c.detail_first, c.detail_worst, c.detail_best, scores)

    # -- finishing

    def close(self) -> None:
        """Write the footer, then move the part into place. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stream.disconnect()  # flushes and writes the footer
        try:
            os.replace(self._part, self.path)
        finally:
            self._part.unlink(missing_ok=True)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()  # also on an exception: what was logged is kept, as a complete file


def _part_prefix(path: Path) -> str:
    return f".{path.name}."


def remove_stale_parts(path: str | os.PathLike[str]) -> list[Path]:
    """Remove the part files of ``path`` left by processes that are gone (killed before their
    recorder closed: a SIGKILL, a power cut); the removed paths. A part whose process still
    runs on this machine is kept: it is that recorder's. (On a filesystem shared between
    machines a pid says nothing about another machine's process; two recorders of one file
    must not run at once anyway.)"""
    path = Path(path)
    removed = []
    for part in path.parent.glob(f"{_part_prefix(path)}*.part*"):
        pid = part.name[len(_part_prefix(path)) :].split(".", 1)[0]
        if pid.isdigit() and _pid_alive(int(pid)):
            continue
        part.unlink(missing_ok=True)
        removed.append(part)
    return removed


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def _ramp(x: np.ndarray, low: tuple[int, int, int], high: tuple[int, int, int]) -> np.ndarray:
    """(N,) values in [0, 1] -> (N, 3) uint8 colours, linear from ``low`` to ``high``."""
    x = np.clip(np.nan_to_num(x), 0.0, 1.0)[:, None]
    return ((1 - x) * np.array(low) + x * np.array(high)).astype(np.uint8)


# --- the default layout ------------------------------------------------------------------


def default_blueprint() -> Any:
    """The viewer layout: the 3D scene beside the per-frame plots and the legend.

    The 3D eye starts behind and above the sensor, looking down its axis. The depth image
    and the GT-labelled copy of the points start hidden in 3D (toggle them in the blueprint
    panel); the depth is shown in its own 2D view. Per-frame metrics get one plot per unit
    (:data:`METRIC_UNITS`: millimetre errors, ratios, counts, seconds), so a count beside an
    error in metres never flattens it. Training curves live on the ``epoch`` and ``step``
    timelines: pick one in the time panel to see them.
    """
    import rerun.blueprint as rrb

    scene = rrb.Spatial3DView(
        origin=PATHS.world,
        name="scene (camera frame, m)",
        overrides={
            PATHS.gt_labels: rrb.EntityBehavior(visible=False),
            PATHS.depth: rrb.EntityBehavior(visible=False),
        },
        eye_controls=rrb.EyeControls3D(
            position=(0.0, -0.15, -0.12), look_target=(0.0, 0.0, 0.6), eye_up=(0.0, -1.0, 0.0)
        ),
    )
    depth = rrb.Spatial2DView(origin=PATHS.camera, name="depth")
    plots = [
        rrb.TimeSeriesView(origin=f"{PATHS.metrics}/{unit}", name=f"per frame: {title}")
        for unit, title in METRIC_UNITS.items()
    ]
    right = rrb.Vertical(
        plots[0],
        plots[1],
        rrb.Tabs(
            rrb.TextLogView(origin=PATHS.frame_log, name="frames"),
            *plots[2:],
            rrb.TimeSeriesView(origin=PATHS.train, name="training (epoch / step)"),
            depth,
        ),
        rrb.TextDocumentView(origin=PATHS.legend, name="legend"),
        row_shares=[3, 3, 3, 3],  # the legend needs about 8 lines
    )
    return rrb.Blueprint(
        rrb.Horizontal(scene, right, column_shares=[3, 2]),
        rrb.TimePanel(timeline="frame", state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
    )


# --- reading back ------------------------------------------------------------------------


@dataclass(frozen=True)
class EntitySummary:
    """One entity of a recording: its components (``Archetype:field`` and type) and rows."""

    entity_path: str
    components: tuple[tuple[str, str], ...]  # (component, component type)
    rows: int
    static: bool
    timelines: tuple[str, ...] = field(default=())


def _reader(path: str | os.PathLike[str]) -> Any:
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording file")
    try:
        return RrdReader(path)
    except (ValueError, OSError, RuntimeError) as e:
        raise RecordingError(f"{path}: not a readable .rrd file ({e})") from None


def _store(path: str | os.PathLike[str]) -> Any:
    try:
        return _reader(path).store()
    except (ValueError, OSError, RuntimeError) as e:
        raise RecordingError(f"{path}: cannot read the recording ({e})") from None


def recording_ids(path: str | os.PathLike[str]) -> list[str]:
    """The recording ids stored in an .rrd file (one per run)."""
    return [str(entry.recording_id) for entry in _reader(path).recordings()]


def rrd_summary(path: str | os.PathLike[str]) -> list[EntitySummary]:
    """Entity paths, component types and row counts, read back with rerun's own reader."""
    store = _store(path)
    components: dict[str, set[tuple[str, str]]] = {}
    for col in store.schema().component_columns():
        components.setdefault(col.entity_path, set()).add((col.component, col.component_type))
    rows: dict[str, int] = {}
    static: dict[str, bool] = {}
    timelines: dict[str, set[str]] = {}
    for chunk in store.stream():
        e = chunk.entity_path
        rows[e] = rows.get(e, 0) + chunk.num_rows
        static[e] = static.get(e, True) and chunk.is_static
        timelines.setdefault(e, set()).update(chunk.timeline_names)
    return [
        EntitySummary(
            e, tuple(sorted(components.get(e, ()))), rows[e], static[e], tuple(sorted(timelines[e]))
        )
        for e in sorted(rows)
    ]


def format_rrd_summary(path: str | os.PathLike[str], entities: Sequence[EntitySummary]) -> str:
    """A table: one line per entity (rows, static or timelines) and its components."""
    ids = ", ".join(recording_ids(path))
    size = Path(path).stat().st_size
    lines = [f"{path}: recording {ids}, {len(entities)} entities, {size / 1e6:.2f} MB"]
    for e in entities:
        when = "static" if e.static else ",".join(e.timelines)
        comps = ", ".join(f"{c} ({t.rsplit('.', 1)[-1]})" for c, t in e.components)
        lines.append(f"  {e.entity_path:<34} rows={e.rows:<6} {when:<12} {comps}")
    return "\n".join(lines)


def read_component(
    path: str | os.PathLike[str], entity_path: str, component: str, timeline: str | None = None
) -> list[tuple[int | None, np.ndarray]]:
    """Every logged value of one component, as ``(time on timeline, array)`` in time order.

    component: e.g. ``"Points3D:positions"``; entity_path: with or without the leading "/".
    Static rows have time None. Cleared rows (empty values) are skipped.
    """
    entity = "/" + entity_path.lstrip("/")
    out: list[tuple[int | None, np.ndarray]] = []
    for chunk in _store(path).stream():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        if component not in batch.schema.names:
            continue
        times = (
            batch.column(timeline).to_pylist()
            if timeline and timeline in batch.schema.names
            else [None] * batch.num_rows
        )
        for t, value in zip(times, batch.column(component).to_pylist()):
            if value:
                out.append((t, np.array(value)))
    out.sort(key=lambda tv: -1 if tv[0] is None else tv[0])
    return out


def timeline_range(path: str | os.PathLike[str], timeline: str) -> tuple[int, int] | None:
    """The first and last time logged on ``timeline`` (e.g. "frame"), or None if unused."""
    lo = hi = None
    for chunk in _store(path).stream():
        if timeline in chunk.timeline_names:
            column = chunk.to_record_batch().column(timeline)
            values = [v for v in column.to_pylist() if v is not None]
            if values:
                lo = min(values) if lo is None else min(lo, *values)
                hi = max(values) if hi is None else max(hi, *values)
    return None if lo is None else (int(lo), int(hi))


# --- the viewer ----------------------------------------------------------------------------


def rerun_binary() -> Path:
    """The ``rerun`` executable shipped in the pinned rerun-sdk wheel."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
    if not exe.is_file():
        found = shutil.which("rerun")
        if found is None:
            raise RecordingError(
                f"{exe}: the rerun viewer binary is missing (pip install rerun-sdk==0.41.0)"
            )
        exe = Path(found)
    return exe


def _env(**extra: str) -> dict[str, str]:
    return {**os.environ, **extra}


def _run_rerun(args: list[str], timeout: float = 300) -> str:
    proc = subprocess.run(
        [str(rerun_binary()), *args], capture_output=True, text=True, env=_env(), timeout=timeout
    )
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        raise RecordingError(
            f"rerun {' '.join(args)} failed ({proc.returncode}): " + " | ".join(tail)
        )
    return proc.stdout


def resolve_recording(path: str | os.PathLike[str]) -> Path:
    """A run directory or an .rrd file -> the .rrd file (RecordingError if missing)."""
    path = Path(path)
    if path.is_dir():
        path = path / RECORDING_FILE
    if not path.is_file():
        raise RecordingError(
            f"{path}: no such recording (expected a run directory holding "
            f"{RECORDING_FILE}, or an .rrd file)"
        )
    return path


def viewer_command(
    path: str | os.PathLike[str], web: bool = False, host: str = "127.0.0.1"
) -> list[str]:
    """The command line that opens ``path`` in the Rerun viewer (native, or web with ``web``).

    host: the address its servers listen on (rerun's default is every interface, 0.0.0.0);
    this machine only unless asked."""
    cmd = [str(rerun_binary()), str(resolve_recording(path)), "--bind", host]
    return cmd + ["--web-viewer"] if web else cmd


def view(path: str | os.PathLike[str], web: bool = False, host: str = "127.0.0.1") -> int:
    """Open a recording in the Rerun viewer and wait for it to close; its exit status."""
    cmd = viewer_command(path, web, host)
    if (
        sys.platform.startswith("linux")
        and not web
        and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    ):
        raise RecordingError(
            f"{cmd[1]}: no display (DISPLAY/WAYLAND_DISPLAY unset) for the "
            "native viewer; use --web, or `rcvbench snapshot` for a PNG"
        )
    return subprocess.call(cmd, env=_env())


# --- Vulkan, for the headless viewer -------------------------------------------------------


def vulkan_icd_dirs() -> list[Path]:
    """Where the Vulkan loader looks for driver manifests (ICD json files) on Linux, in its
    order: $XDG_CONFIG_DIRS, /etc, $XDG_DATA_HOME, $XDG_DATA_DIRS (each + vulkan/icd.d)."""
    home = Path.home()
    config_dirs = os.environ.get("XDG_CONFIG_DIRS") or "/etc/xdg"
    data_home = os.environ.get("XDG_DATA_HOME") or str(home / ".local" / "share")
    data_dirs = os.environ.get("XDG_DATA_DIRS") or "/usr/local/share:/usr/share"
    roots = [*config_dirs.split(":"), "/usr/local/etc", "/etc", data_home, *data_dirs.split(":")]
    return list(dict.fromkeys(Path(r) / "vulkan" / "icd.d" for r in roots if r))


def vulkan_drivers() -> list[Path]:
    """The Vulkan driver manifests the loader would use whose driver library exists.

    ``VK_DRIVER_FILES`` / ``VK_ICD_FILENAMES`` (files or folders, ``:``-separated) replace
    the search, as they do for the loader (``VK_ICD_FILENAMES=/nonexistent``: no driver).
    Empty on a machine without one (on Debian: ``apt install mesa-vulkan-drivers``); the
    headless snapshot cannot render there.
    """
    override = os.environ.get("VK_DRIVER_FILES") or os.environ.get("VK_ICD_FILENAMES")
    if override is not None:
        candidates = []
        for entry in filter(None, override.split(os.pathsep)):
            p = Path(entry)
            candidates += sorted(p.glob("*.json")) if p.is_dir() else [p]
    else:
        candidates = [j for d in vulkan_icd_dirs() if d.is_dir() for j in sorted(d.glob("*.json"))]
    return [j for j in candidates if _icd_library_exists(j)]


def vulkan_missing() -> str | None:
    """Why the headless viewer cannot get a Vulkan device here, or None when it should."""
    import ctypes

    try:
        ctypes.CDLL("libvulkan.so.1" if sys.platform.startswith("linux") else "vulkan-1")
    except OSError:
        return "no Vulkan loader (libvulkan.so.1; on Debian: apt install mesa-vulkan-drivers)"
    if sys.platform.startswith("linux") and not vulkan_drivers():
        where = os.environ.get("VK_DRIVER_FILES") or os.environ.get("VK_ICD_FILENAMES")
        looked = where or ", ".join(str(d) for d in vulkan_icd_dirs())
        return (
            f"no Vulkan driver (no ICD manifest with its library in {looked}; "
            "on Debian: apt install mesa-vulkan-drivers)"
        )
    return None


def _icd_library_exists(manifest: Path) -> bool:
    import ctypes.util
    import json

    try:
        lib = json.loads(manifest.read_text())["ICD"]["library_path"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    if "/" in lib:  # absolute, or relative to the manifest
        return (manifest.parent / lib).is_file()
    return ctypes.util.find_library(lib.removeprefix("lib").split(".so")[0]) is not None


@dataclass(frozen=True)
class Snapshot:
    """What :func:`snapshot` rendered: the PNG and the viewer's own problem reports per view."""

    png: Path
    frame: int
    reports: tuple[str, ...]  # "view name: severity: summary", empty when every view is fine


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def snapshot(
    path: str | os.PathLike[str],
    frame: int,
    out_png: str | os.PathLike[str],
    *,
    width: int = 1600,
    height: int = 900,
    timeout: float = 120.0,
) -> Snapshot:
    """Render the viewer at ``frame`` to ``out_png``, headless (no display, no GPU needed).

    Starts the shipped viewer with ``--headless --renderer vulkan`` on a free local port,
    opens the recording, moves the time cursor to ``frame`` on the ``frame`` timeline and
    saves a screenshot (rerun's ``ViewerClient``). On a CPU-only Linux machine Vulkan comes
    from Mesa's lavapipe (Debian package ``mesa-vulkan-drivers``); without any Vulkan
    adapter the viewer cannot start and a RecordingError says so.
    """
    from rerun.experimental import ViewerClient

    rrd = resolve_recording(path).resolve()
    out_png = Path(out_png)
    if out_png.is_dir():
        raise InputError(
            f"{out_png}: is a directory (expected the PNG file to write, e.g. "
            f"{out_png / f'frame_{frame}.png'})"
        )
    frames = timeline_range(rrd, "frame")
    if frames is None or not frames[0] <= frame <= frames[1]:
        have = "no evaluated frames" if frames is None else f"frames {frames[0]}..{frames[1]}"
        raise RecordingError(f"{rrd}: --frame {frame} is not recorded ({have})")
    port = _free_port()
    log = tempfile.TemporaryFile(mode="w+")
    cmd = [
        str(rerun_binary()),
        "--headless",
        "--renderer",
        "vulkan",
        "--bind",
        "127.0.0.1",
        "--port",
        str(port),
        "--window-size",
        f"{width}x{height}",
        "--hide-welcome-screen",
    ]
    # RUST_LOG=error keeps informational toasts out of the picture.
    viewer = subprocess.Popen(
        cmd,
        stdout=log,
        stderr=subprocess.STDOUT,
        env=_env(RUST_LOG=os.environ.get("RCVBENCH_RERUN_LOG", "error")),
    )
    deadline = time.monotonic() + timeout

    def fail(why: str) -> RecordingError:
        log.seek(0)
        tail = " | ".join(line.strip() for line in log.read().splitlines()[-4:])
        viewer_said = f" (viewer: {tail})" if tail else ""
        return RecordingError(f"{rrd}: snapshot failed: {why}{viewer_said}")

    try:
        client = None
        while client is None:
            if viewer.poll() is not None:
                missing = vulkan_missing()
                raise fail(
                    f"the headless viewer exited with status {viewer.returncode}; "
                    + (missing or "it needs a working Vulkan driver")
                )
            if time.monotonic() > deadline:
                raise fail(f"the headless viewer did not answer within {timeout:.0f} s")
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                client.get_state()
            except Exception:  # not listening yet
                client = None
                time.sleep(0.2)
        client.open(str(rrd))
        state = client.get_state()
        while state.loading and time.monotonic() < deadline:
            time.sleep(0.2)
            state = client.get_state()
        client.set_time("frame", sequence=int(frame), play_state="paused")
        # The catalog streams chunks in on demand: repaint until two pictures agree.
        png, previous = b"", None
        while png != previous and time.monotonic() < deadline:
            time.sleep(0.5)
            previous, png = png, client.take_screenshot()
        if not png:
            raise fail("the viewer returned an empty screenshot")
        # Views report their problems (e.g. a 2D entity without a pinhole) once drawn.
        reports = tuple(
            f"{v.name}: {r.severity}: {r.summary}"
            for v in client.get_state().views
            for r in v.reports
        )
        atomic_write_bytes(out_png, png)
        return Snapshot(out_png, int(frame), reports)
    except RecordingError:
        raise
    except Exception as e:  # the viewer's control API: a timeout or a refused request
        raise fail(f"{type(e).__name__}: {e}") from None
    finally:
        viewer.terminate()
        try:
            viewer.wait(10)
        except subprocess.TimeoutExpired:
            viewer.kill()
            viewer.wait()
        log.close()
