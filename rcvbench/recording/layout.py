"""Where each thing lives in a recording and how the viewer lays it out: entity paths,
units of the per-frame plots, colours and their legend, the default blueprint."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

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
