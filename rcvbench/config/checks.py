"""Domains and cross-field rules of a config: :func:`validate`."""

from __future__ import annotations

from rcvbench.config.schema import (
    ARCHITECTURES,
    BACKENDS,
    BN_SOURCES,
    CHECKPOINTS,
    DEVICES,
    ICP_MODES,
    KEYPOINT_STRATEGIES,
    LEVELS,
    LOSSES,
    PRECISIONS,
    PRESETS,
    SHELLS,
    VOTER_CENTRES,
    Config,
    flatten,
    to_dict,
)
from rcvbench.errors import ConfigError

_CHOICES = {
    "preset": PRESETS,
    "model.architecture": ARCHITECTURES,
    "model.backend": BACKENDS,
    "model.size": ("ci", "smoke", "paper", "standard"),
    "loss.name": LOSSES,
    "data.keypoint_strategy": KEYPOINT_STRATEGIES,
    "voting.shell": SHELLS,
    "model.voter_centre": VOTER_CENTRES,
    "model.seg_precision": PRECISIONS,
    "model.reg_precision": PRECISIONS,
    "train.bn_source": BN_SOURCES,
    "eval.icp_mode": ICP_MODES,
    "eval.checkpoint": CHECKPOINTS,
    "train.device": DEVICES,
    "synth.level": LEVELS,
}
_POSITIVE = {
    "data.n_points",
    "data.n_foreground",
    "train.epochs",
    "train.lr",
    "train.batch_seg",
    "train.batch_reg",
    "train.lr_step_epochs",
    "voting.rho",
    "train.val_rho",
    "voting.voxel_budget",
    "synth.n_objects",
    "synth.train_scenes",
    "synth.test_scenes",
    "synth.train_frames_per_scene",
    "synth.test_frames_per_scene",
    "synth.objects_per_scene",
    "eval.icp_max_corr_rel",
    "eval.icp_iterations",
    "data.keypoint_scale",
    "model.seg_radius_scale",
    "model.reg_radius_scale",
}
# key -> what 0 means, said in its error
_NON_NEGATIVE = {
    **dict.fromkeys(
        f"train.{k}"
        for k in ("seg_steps", "reg_steps", "seg_frames", "reg_frames")
        + ("seg_val_samples", "reg_val_samples", "bn_batches", "seg_bn_batches", "threads")
    ),
    "eval.fg_gate": "object diameters; 0: no gate",
    "eval.seg_min_points": "0: the thresholded points only",
    "eval.icp_coarse_rel": "0: one ICP stage",
    "eval.icp_robust_rel": "0: least squares",
    "eval.icp_model_points": "0: the model's vertices",
}
_UNIT_INTERVAL = {
    "eval.seg_threshold",
    "data.min_visib_fract",
    "record.accumulator_fraction",
    "train.val_fraction",
    "train.val_threshold",
}


def validate(cfg: Config, source: str = "config") -> Config:
    """Check domains and cross-field rules; raise ConfigError naming ``source`` and the key."""
    flat = flatten(to_dict(cfg))
    for key, choices in _CHOICES.items():
        if flat[key] not in choices:
            raise ConfigError(f"{source}: {key} = {flat[key]!r} is not one of {', '.join(choices)}")
    for key in _POSITIVE:
        if not flat[key] > 0:
            raise ConfigError(f"{source}: {key} = {flat[key]!r} must be > 0")
    for key in _UNIT_INTERVAL:
        if not 0.0 <= flat[key] <= 1.0:
            raise ConfigError(f"{source}: {key} = {flat[key]!r} must lie in [0, 1]")
    if cfg.data.n_keypoints < 3:
        raise ConfigError(
            f"{source}: data.n_keypoints = {cfg.data.n_keypoints} must be >= 3 "
            "(a rigid fit needs three keypoints)"
        )
    if cfg.data.n_foreground > cfg.data.n_points:
        raise ConfigError(
            f"{source}: data.n_foreground = {cfg.data.n_foreground} exceeds "
            f"data.n_points = {cfg.data.n_points}"
        )
    for key in ("seg_steps", "reg_steps"):
        steps = getattr(cfg.train, key)
        if steps and steps < cfg.train.epochs:
            raise ConfigError(
                f"{source}: train.{key} = {steps} is below train.epochs = {cfg.train.epochs} "
                "(an epoch is a 1/epochs share of the steps; 0 means epochs passes)"
            )
    for key, zero in _NON_NEGATIVE.items():
        if flat[key] < 0:
            why = f" ({zero})" if zero else ""
            raise ConfigError(f"{source}: {key} = {flat[key]!r} must be >= 0{why}")
    if not 0.0 <= cfg.model.seg_prior < 1.0:
        raise ConfigError(
            f"{source}: model.seg_prior = {cfg.model.seg_prior!r} must lie in [0, 1) "
            "(a foreground share; 0 keeps the backend's init)"
        )
    if not 0.0 <= cfg.synth.train_like_test <= 1.0:
        raise ConfigError(
            f"{source}: synth.train_like_test = {cfg.synth.train_like_test!r} must lie in "
            "[0, 1] (the share of training scenes in the test split's style)"
        )
    if not cfg.loss.seg_pos_weight > 0.0:
        raise ConfigError(
            f"{source}: loss.seg_pos_weight = {cfg.loss.seg_pos_weight!r} must be > 0 "
            "(the foreground's weight in the segmentation loss; 1 is the paper's)"
        )
    if not cfg.data.objects:
        raise ConfigError(f"{source}: data.objects is empty (expected at least one obj_id)")
    if cfg.synth.objects_per_scene > cfg.synth.n_objects:
        raise ConfigError(
            f"{source}: synth.objects_per_scene = {cfg.synth.objects_per_scene} "
            f"exceeds synth.n_objects = {cfg.synth.n_objects}"
        )
    if cfg.eval.icp_robust_rel > 0 and cfg.eval.icp_mode != "point_to_plane":
        raise ConfigError(
            f"{source}: eval.icp_robust_rel = {cfg.eval.icp_robust_rel!r} needs "
            f"eval.icp_mode = 'point_to_plane' (is {cfg.eval.icp_mode!r})"
        )
    if cfg.model.size == "standard" and cfg.model.backend != "dgcnn":
        raise ConfigError(f"{source}: model.size = 'standard' exists only for backend 'dgcnn'")
    return cfg
