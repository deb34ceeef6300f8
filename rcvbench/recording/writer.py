"""Writing a recording: :class:`Recorder` (one ``rerun.RecordingStream`` per run, streamed
to a part file and renamed into place on close) and :class:`NullRecorder` (recording off).
See the package docstring for what goes where and how a file outlives several processes."""

from __future__ import annotations

import os
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rcvbench.config import RecordConfig
from rcvbench.errors import InputError, RecordingError
from rcvbench.recording.detail import (
    AccumulatorGrid,
    FrameDetail,
    _array,
    _pose,
    select_detail_frames,
)
from rcvbench.recording.layout import (
    ACC_HIGH,
    ACC_LOW,
    APPLICATION_ID,
    CLASS_LABELS,
    COLOR_EST,
    COLOR_GT,
    COLOR_ICP,
    COLOR_PEAK,
    COLOR_VOTERS,
    MAX_ACCUMULATOR_VOXELS,
    MAX_MODEL_POINTS,
    PATHS,
    PROB_HIGH,
    PROB_LOW,
    default_blueprint,
    legend_markdown,
)
from rcvbench.recording.reader import _store, recording_ids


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
