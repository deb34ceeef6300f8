"""The columns the stages hand each other, declared once: evaluate writes its per-frame rows
(a run's results.parquet, :data:`FRAME_COLUMNS`) and their per-object summary
(summary.json, :data:`SUMMARY_COLUMNS`), ablation gathers those into one row per cell and
object (a store's results.parquet: :data:`GATHERED_COLUMNS` with the axes and the summary),
and report and paper read them.

Two errors are easy to confuse and so are their AUCs:

- ADD(S): ADD for an object without symmetry, ADD-S for a symmetric one (the paper's and
  the YCB-V/LM-O tables' "ADD(S)"); spelled ``add_or_adds`` in every key.
- ADD-S: the symmetric error (closest model point) for every object; spelled ``adds``.

Keys once were ``add_s_auc`` (ADD(S)) beside ``adds_auc`` (ADD-S): one underscore apart.
Now each key starts with what it is (``acc_`` accuracy at 10 % of the diameter, ``auc_``
area under the accuracy-threshold curve up to 10 cm; both in %), then the error, then
``_icp`` when measured after ICP. Files written under the old names are read through
:func:`upgrade` (results CSV/parquet, summary.json); a matrix naming an old key is
refused with the new name (:func:`renamed`).
"""

from __future__ import annotations

from typing import Any

ADD_OR_ADDS = "add_or_adds"  # ADD(S): ADD, or ADD-S for a symmetric object
ADDS = "adds"  # ADD-S, for every object
ICP = "_icp"  # suffix: after ICP refinement

ACC_ADD_OR_ADDS = f"acc_{ADD_OR_ADDS}"  # % of rows whose ADD(S) < 10 % of the diameter
AUC_ADD_OR_ADDS = f"auc_{ADD_OR_ADDS}"  # ADD(S) AUC, %
AUC_ADDS = f"auc_{ADDS}"  # ADD-S AUC, %

# Per-object summary keys (summary.json), before ICP then after it.
ACCURACY = (ACC_ADD_OR_ADDS, AUC_ADDS, AUC_ADD_OR_ADDS)
SUMMARY_ACCURACY = (*ACCURACY, *(k + ICP for k in ACCURACY))

SCORE = "score_"  # ablation results: the cell's own ICP setting applied


def score(key: str) -> str:
    """The ablation results column of ``key`` with the cell's ICP setting: ``score_<key>``."""
    return SCORE + key


SCORE_ACC_ADD_OR_ADDS = score(ACC_ADD_OR_ADDS)
SCORE_AUC_ADD_OR_ADDS = score(AUC_ADD_OR_ADDS)
SCORE_AUC_ADDS = score(AUC_ADDS)
SCORES = tuple(score(k) for k in ACCURACY)

# --- the evaluation's rows: one per (frame, object), a run's results.parquet ----------------
# Every column evaluate writes, in its order; a column marked "posed" is there only when a
# row has a pose, one marked "ICP" only when ICP ran (both: their ``*_icp`` pose columns).

SCENE_ID, IM_ID, OBJ_ID = "scene_id", "im_id", "obj_id"  # which frame and object
GT_INDEX = "gt_index"  # the instance's index in the frame's scene_gt (-1: not known)
VISIB_FRACT = "visib_fract"  # BOP's visible fraction of the instance
SYMMETRIC = "symmetric"  # the object is scored with ADD-S (in ADD(S))
DIAMETER = "diameter"  # the object's, metres
FAILED = "failed"  # no pose: errors are infinite, FAILURE says why
FAILURE = "failure"
ICP_RAN = "icp"  # this evaluation runs ICP (the ``*_icp`` columns are NaN when not)
MIOU = "miou"  # segmentation of the scene points, fraction
N_VOTERS = "n_voters"
VCS = "vcs"  # share of voters whose radii are within rho, fraction
# Pose errors in metres: ADD, ADD-S, and ADD(S) under its historic row name ``add_s``.
ERR_ADD, ERR_ADDS, ERR_ADD_OR_ADDS = "add", ADDS, "add_s"
POSE_ERRORS = (ERR_ADD, ERR_ADDS, ERR_ADD_OR_ADDS)
KP_ERR_MM = "kp_err_mm"  # mean keypoint error, millimetres
R_EST, T_EST = "R_est", "t_est"  # posed: the estimate, R row-major (9,), t (3,) metres
ICP_FITNESS, ICP_RMSE = "icp_fitness", "icp_rmse"  # posed and ICP
CORRECT = "correct"  # ADD(S) < 10 % of the diameter (CORRECT + ICP: after ICP)
STAGES = ("segment", "sample", "regress", "vote", "fit", "icp")  # the timed stages
T_TOTAL = "t_total"  # seconds, every stage
FPS = "fps"


def stage_seconds(stage: str) -> str:
    """The row's seconds of ``stage`` (one of :data:`STAGES`): ``t_<stage>``."""
    return f"t_{stage}"


def stage_ms(stage: str) -> str:
    """The summary's mean milliseconds of ``stage`` per row: ``t_<stage>_ms``."""
    return f"t_{stage}_ms"


FRAME_COLUMNS = (
    SCENE_ID,
    IM_ID,
    OBJ_ID,
    GT_INDEX,
    VISIB_FRACT,
    SYMMETRIC,
    DIAMETER,
    FAILED,
    FAILURE,
    ICP_RAN,
    MIOU,
    N_VOTERS,
    VCS,
    *POSE_ERRORS,
    *(k + ICP for k in POSE_ERRORS),
    KP_ERR_MM,
    R_EST,  # posed
    T_EST,  # posed
    ICP_FITNESS,  # posed, ICP
    ICP_RMSE,  # posed, ICP
    R_EST + ICP,  # posed, ICP
    T_EST + ICP,  # posed, ICP
    CORRECT,
    CORRECT + ICP,
    *(stage_seconds(s) for s in STAGES),
    T_TOTAL,
    FPS,
)

# --- the per-object summary (summary.json; ablation gathers it) ------------------------------

N = "n"  # rows of the object
SUMMARY_COLUMNS = (
    N,
    *SUMMARY_ACCURACY,
    MIOU,  # %
    VCS,  # %
    KP_ERR_MM,
    FAILED,  # rows without a pose
    FPS,
    *(stage_ms(s) for s in STAGES),
)

# --- an ablation's results: one row per (cell, object), a store's results.parquet -----------
# cell_id, group, the axis values (dotted keys), seed, icp, obj_id, the summary's columns,
# score_*, the training of the cell's group (best-epoch validation %, seconds, size), and
# symmetric: GATHERED_COLUMNS are all of them but the axes and the summary.

CELL_ID, GROUP, SEED = "cell_id", "group", "seed"
TRAIN_MIOU = "train_miou"  # ED_S's (or ED_SM's) best-epoch validation mIoU, %
TRAIN_VCS = "train_vcs"  # ED_M's (or ED_SM's) best-epoch validation VCS, %
TRAIN_RADIUS_ERR_MM = "train_radius_err_mm"  # ... its median radius error
TRAIN_VCS_CONST = "train_vcs_const"  # ... the no-shape baselines' VCS (rcvbench.train)
TRAIN_VCS_FRAME_MEAN = "train_vcs_frame_mean"
TRAIN_SECONDS = "train_seconds"  # every epoch of the object's networks
CONVERGE_SECONDS = "converge_seconds"  # the epochs up to each network's best
PARAMS = "params"  # every network of the architecture; params_<network> each
MEMORY_MB = "memory_mb"  # the training's peak (CUDA max allocated, else CPU peak RSS)


def params_of(network: str) -> str:
    """The gathered parameter count of one network: ``params_<network>``."""
    return f"{PARAMS}_{network}"


TRAINING_COLUMNS = (
    TRAIN_MIOU,
    TRAIN_VCS,
    TRAIN_RADIUS_ERR_MM,
    TRAIN_VCS_CONST,
    TRAIN_VCS_FRAME_MEAN,
    TRAIN_SECONDS,
    CONVERGE_SECONDS,
)
SIZE_COLUMNS = (PARAMS, *(params_of(n) for n in ("ed_s", "ed_m", "ed_sm")), MEMORY_MB)
GATHERED_COLUMNS = (
    CELL_ID,
    GROUP,
    SEED,
    ICP_RAN,
    OBJ_ID,
    *SCORES,
    *TRAINING_COLUMNS,
    *SIZE_COLUMNS,
    SYMMETRIC,
)

# What the old names mean now.
LEGACY = {
    "add_s_acc": ACC_ADD_OR_ADDS,
    "adds_auc": AUC_ADDS,
    "add_s_auc": AUC_ADD_OR_ADDS,
    **{
        f"{old}{ICP}": f"{new}{ICP}"
        for old, new in (
            ("add_s_acc", ACC_ADD_OR_ADDS),
            ("adds_auc", AUC_ADDS),
            ("add_s_auc", AUC_ADD_OR_ADDS),
        )
    },
    "score_add_s": SCORE_ACC_ADD_OR_ADDS,
    "score_adds_auc": SCORE_AUC_ADDS,
    "score_add_s_auc": SCORE_AUC_ADD_OR_ADDS,
}


def renamed(name: str) -> str | None:
    """The current name of an old accuracy key, or None when ``name`` is not one."""
    return LEGACY.get(name)


def upgrade(values: dict[str, Any]) -> dict[str, Any]:
    """``values`` (a summary's per-object metrics) with old keys under their new names; a
    key present under both keeps the new one's value."""
    out = {k: v for k, v in values.items() if k not in LEGACY}
    for old, new in LEGACY.items():
        if old in values and new not in values:
            out[new] = values[old]
    return out


def upgrade_frame(df: Any) -> Any:
    """A results DataFrame (CSV or parquet of an older rcvbench) with the current column
    names; one already current is returned as it is. A column present under both names
    keeps the current one."""
    present = [old for old in LEGACY if old in df.columns]
    if not present:
        return df
    stale = [old for old in present if LEGACY[old] in df.columns]
    df = df.drop(columns=stale) if stale else df
    return df.rename(columns={old: LEGACY[old] for old in present if old not in stale})


__all__ = [
    "ADD_OR_ADDS",
    "ADDS",
    "ICP",
    "ACC_ADD_OR_ADDS",
    "AUC_ADD_OR_ADDS",
    "AUC_ADDS",
    "ACCURACY",
    "SUMMARY_ACCURACY",
    "SCORE",
    "score",
    "SCORES",
    "SCORE_ACC_ADD_OR_ADDS",
    "SCORE_AUC_ADD_OR_ADDS",
    "SCORE_AUC_ADDS",
    "LEGACY",
    "renamed",
    "upgrade",
    "upgrade_frame",
    "SCENE_ID",
    "IM_ID",
    "OBJ_ID",
    "GT_INDEX",
    "VISIB_FRACT",
    "SYMMETRIC",
    "DIAMETER",
    "FAILED",
    "FAILURE",
    "ICP_RAN",
    "MIOU",
    "N_VOTERS",
    "VCS",
    "ERR_ADD",
    "ERR_ADDS",
    "ERR_ADD_OR_ADDS",
    "POSE_ERRORS",
    "KP_ERR_MM",
    "R_EST",
    "T_EST",
    "ICP_FITNESS",
    "ICP_RMSE",
    "CORRECT",
    "STAGES",
    "T_TOTAL",
    "FPS",
    "stage_seconds",
    "stage_ms",
    "FRAME_COLUMNS",
    "N",
    "SUMMARY_COLUMNS",
    "CELL_ID",
    "GROUP",
    "SEED",
    "TRAIN_MIOU",
    "TRAIN_VCS",
    "TRAIN_RADIUS_ERR_MM",
    "TRAIN_VCS_CONST",
    "TRAIN_VCS_FRAME_MEAN",
    "TRAIN_SECONDS",
    "CONVERGE_SECONDS",
    "PARAMS",
    "MEMORY_MB",
    "params_of",
    "TRAINING_COLUMNS",
    "SIZE_COLUMNS",
    "GATHERED_COLUMNS",
]
