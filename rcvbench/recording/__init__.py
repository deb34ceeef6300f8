"""Rerun recording of a run: the only package that imports rerun.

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

Modules: :mod:`~rcvbench.recording.layout` (entity paths, colours, the viewer's layout),
:mod:`~rcvbench.recording.detail` (:class:`FrameDetail`, which frames get it),
:mod:`~rcvbench.recording.writer` (:class:`Recorder`, :class:`NullRecorder`),
:mod:`~rcvbench.recording.reader` (reading a file back), :mod:`~rcvbench.recording.viewer`
(opening it in the viewer), :mod:`~rcvbench.recording.headless` (a PNG of one frame) and
:mod:`~rcvbench.recording.protocol` (what the stages call on a recorder). Each imports
rerun only inside the functions that need it.
"""

from rcvbench.recording.detail import AccumulatorGrid, FrameDetail, Pose, select_detail_frames
from rcvbench.recording.headless import (
    Snapshot,
    snapshot,
    vulkan_drivers,
    vulkan_icd_dirs,
    vulkan_missing,
)
from rcvbench.recording.layout import (
    APPLICATION_ID,
    CLASS_LABELS,
    COLOR_EST,
    COLOR_GT,
    COLOR_ICP,
    COLOR_NAMES,
    COLOR_PEAK,
    COLOR_VOTERS,
    MAX_ACCUMULATOR_VOXELS,
    MAX_MODEL_POINTS,
    METRIC_UNITS,
    PATHS,
    RECORDING_FILE,
    EntityPaths,
    default_blueprint,
    legend_markdown,
    metric_unit,
)
from rcvbench.recording.protocol import RunRecorder, TrainingRecorder
from rcvbench.recording.reader import (
    EntitySummary,
    format_rrd_summary,
    read_component,
    recording_ids,
    rrd_summary,
    timeline_range,
)
from rcvbench.recording.viewer import rerun_binary, resolve_recording, view, viewer_command
from rcvbench.recording.writer import NullRecorder, Recorder, open_recorder, remove_stale_parts

__all__ = [
    "APPLICATION_ID",
    "RECORDING_FILE",
    "EntityPaths",
    "PATHS",
    "METRIC_UNITS",
    "metric_unit",
    "COLOR_GT",
    "COLOR_EST",
    "COLOR_ICP",
    "COLOR_VOTERS",
    "COLOR_PEAK",
    "CLASS_LABELS",
    "COLOR_NAMES",
    "legend_markdown",
    "MAX_MODEL_POINTS",
    "MAX_ACCUMULATOR_VOXELS",
    "default_blueprint",
    "Pose",
    "AccumulatorGrid",
    "FrameDetail",
    "select_detail_frames",
    "TrainingRecorder",
    "RunRecorder",
    "open_recorder",
    "NullRecorder",
    "Recorder",
    "remove_stale_parts",
    "EntitySummary",
    "recording_ids",
    "rrd_summary",
    "format_rrd_summary",
    "read_component",
    "timeline_range",
    "rerun_binary",
    "resolve_recording",
    "viewer_command",
    "view",
    "vulkan_icd_dirs",
    "vulkan_drivers",
    "vulkan_missing",
    "Snapshot",
    "snapshot",
]
