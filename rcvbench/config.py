"""Typed configuration, run identity, and TOML loading with validation (the presets'
values are in :mod:`rcvbench.presets`).

A run is described by one :class:`Config`: nested frozen dataclasses, one per pipeline
stage. Presets differ in sizes and budgets (points, steps, widths, dataset size and level),
never in semantics: ``paper`` holds the paper's defaults (Sec. 5.2) on the LM-O-like level;
``easy``, ``medium`` and ``lmo`` are the CPU presets of the built-in dataset's levels; ``ci``
exercises every stage in seconds. A departure from the paper a CPU preset needs is an
option (e.g. ``model.reg_radius_scale``), at the paper's value in ``paper``.

A TOML file names a preset and overrides any field::

    preset = "medium"
    seed = 1
    [model]
    backend = "dgcnn"
    [train]
    epochs = 20

Unknown sections or keys, and values of the wrong type or outside their domain, raise
:class:`~rcvbench.errors.ConfigError` naming the file and the dotted key.

Run identity: every field declares its *scope* (:func:`setting`), the artefacts whose
identity it enters: the synthetic dataset, the samples cache, each network's weights, the
objects of a run, the evaluation, the recording; runtime fields (name, device, threads)
enter none. Every id (dataset, sample cache, network, training job, ablation cell) is
:func:`digest` of some scopes, so "may this trained network be reused?" is answered by the
declarations here and nowhere else.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import tomllib
import types
import typing
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any

from rcvbench.atomic import atomic_write_text
from rcvbench.errors import ConfigError

PRESETS = ("ci", "easy", "medium", "lmo", "paper")
ARCHITECTURES = ("cascade", "parallel")
BACKENDS = ("pointnet2", "point_transformer", "dgcnn", "subdivnet", "lppf", "lfpfh")
KEYPOINT_STRATEGIES = ("disperse", "fps", "bbox")
SHELLS = ("default", "reference")
ICP_MODES = ("point_to_point", "point_to_plane")
DEVICES = ("auto", "cpu", "cuda")
CHECKPOINTS = ("best", "last")  # which epoch eval.checkpoint loads (runs.load_trained)
VOTER_CENTRES = ("bbox", "median")  # where ED_M's voter cloud is centred (models)
LEVELS = ("easy", "medium", "lmo")  # the built-in dataset's difficulty (data.synth.LEVELS)


# --- scopes: what a setting can change -----------------------------------------------------
#
# Every field below declares its scope: the set of artefacts whose identity it enters. Each
# id is :func:`digest` of the fields of some scopes, so which settings may share a dataset,
# a sample cache, a trained network, a training job or an ablation cell is written once,
# here, and nowhere else. A field with an empty scope (run name, device, threads) is
# runtime: it changes no result, so it is in no id.
DATASET = "dataset"  # the generated synthetic dataset (rcvbench.data.synth)
SAMPLES = "samples"  # one built sample of a (root, split, frame, object): the samples cache
ED_S, ED_M, ED_SM = "ed_s", "ed_m", "ed_sm"  # a network's weights, its best epoch included
OBJECTS = "objects"  # which objects a run trains and evaluates (its networks are per object)
EVAL = "eval"  # the evaluation of trained networks (result rows)
RECORD = "record"  # what the recording holds
NETWORKS = (ED_S, ED_M, ED_SM)
SCOPES = (DATASET, SAMPLES, *NETWORKS, OBJECTS, EVAL, RECORD)
# The networks each architecture trains, by the names their checkpoints use.
NETWORKS_OF = {"cascade": (ED_S, ED_M), "parallel": (ED_SM,)}
# Code versions: bump one when the code changes what its artefact holds, so that stored
# ones are refused or rebuilt instead of misread (the generator's output: DATASET; a built
# sample: SAMPLES; what trained weights mean: the networks).
SCOPE_VERSIONS = {
    DATASET: 2,
    SAMPLES: 2,
    ED_S: 3,
    ED_M: 3,
    ED_SM: 3,
    OBJECTS: 1,
    EVAL: 1,
    RECORD: 1,
}

# The loss variants (Tab. e2evs2s): name -> (segmentation loss, radial pair term L_P used).
# ED_S sees only the first part, so L_eps and L_r cascades share one ED_S.
LOSS_VARIANTS = {
    "Lr+Lbce": ("bce", True),
    "Leps+Lbce": ("bce", False),
    "Ls": ("smooth_l1", False),
}
LOSSES = tuple(LOSS_VARIANTS)


def setting(
    default: Any,
    *scope: str,
    views: dict[str, Any] | None = None,
    omit_default: bool = False,
) -> Any:
    """A config field with its scope (see above). ``views`` maps a scope to a function of
    the value giving what that scope sees of it (default: the value itself).
    ``omit_default``: the field is left out of ids while it holds its default, for an
    option added after ids were published whose default is what the code did before it
    (the stored networks without it are the same networks, and keep their ids)."""
    unknown = set(scope) - set(SCOPES)
    if unknown:
        raise ValueError(f"unknown scope {unknown}")
    meta = {"scope": frozenset(scope), "views": dict(views or {}), "omit_default": omit_default}
    if isinstance(default, (list, dict, set)):
        raise TypeError("config defaults must be immutable")
    return field(default=default, metadata=meta)


def _seg_loss(name: str) -> str:
    return LOSS_VARIANTS[name][0] if name in LOSS_VARIANTS else name


_ALL_NETS = NETWORKS
_REG_NETS = (ED_M, ED_SM)
_SEG_NETS = (ED_S, ED_SM)


@dataclass(frozen=True)
class SynthConfig:
    """Size of the generated BOP dataset (``rcvbench synth``)."""

    n_objects: int = setting(8, DATASET, *_ALL_NETS)
    train_scenes: int = setting(4, DATASET, *_ALL_NETS)
    train_frames_per_scene: int = setting(50, DATASET, *_ALL_NETS)
    # The synthetic test split's scenes are seeded by (seed, split, scene): its size does
    # not change the training split, hence no network.
    test_scenes: int = setting(2, DATASET, EVAL)
    test_frames_per_scene: int = setting(25, DATASET, EVAL)
    objects_per_scene: int = setting(5, DATASET, *_ALL_NETS)  # target objects per scene
    distractors_per_scene: int = setting(4, DATASET, *_ALL_NETS)
    noise: bool = setting(True, DATASET, *_ALL_NETS)  # sensor model; off: exact depth
    # Difficulty (data.synth.LEVELS): easy | medium | lmo, how scenes are laid out and seen.
    level: str = setting("lmo", DATASET, *_ALL_NETS)


@dataclass(frozen=True)
class DataConfig:
    """What a sample is: scene points, foreground voters and keypoints (Sec. 5.2)."""

    # BOP dataset root; empty -> the run's synthetic dataset (then synth.* names it).
    root: str = setting("", *_ALL_NETS, EVAL)
    train_split: str = setting("train", *_ALL_NETS)
    test_split: str = setting("test", EVAL)
    # Target obj_ids; one network per object as in the paper (each in its own folder).
    objects: tuple[int, ...] = setting((1,), OBJECTS)
    n_points: int = setting(2**15, SAMPLES, *_ALL_NETS)  # N, scene points after sampling
    # M, voters fed to ED_M. ED_S does not see it: the voters are drawn after the scene
    # points, from the same generator.
    n_foreground: int = setting(1024, SAMPLES, *_REG_NETS, EVAL)
    # K and the keypoints' placement: from the model alone, they shape only the radii.
    n_keypoints: int = setting(3, SAMPLES, *_REG_NETS)
    keypoint_strategy: str = setting("disperse", SAMPLES, *_REG_NETS)
    keypoint_scale: float = setting(2.0, SAMPLES, *_REG_NETS)  # in half-extents
    min_visib_fract: float = setting(0.0, SAMPLES, *_ALL_NETS, EVAL)  # skipped below (counted)
    max_frames: int = setting(0, *_ALL_NETS, EVAL)  # 0 -> every frame of the split


@dataclass(frozen=True)
class ModelConfig:
    """Which architecture and backend, at which width."""

    architecture: str = setting("cascade", *_ALL_NETS)
    backend: str = setting("pointnet2", *_ALL_NETS)
    size: str = setting("paper", *_ALL_NETS)  # backend width: ci | smoke | paper | standard
    # Neighbourhood radii x this (backends.RADIUS_BACKENDS; the widths assume a unit scene):
    # for ED_S / ED_SM on the normalised scene and for ED_M on the voters in object radii.
    seg_radius_scale: float = setting(1.0, *_SEG_NETS)
    reg_radius_scale: float = setting(1.0, ED_M)
    # Foreground prior p of the segmentation output (0: the backend's own init, the
    # paper's). The output bias starts at log(p / (1 - p)), so an untrained ED_S predicts
    # the foreground's share instead of 0.5 and does not spend its first steps learning
    # how rare the object is (docs/decisions.md has the measured effect).
    seg_prior: float = setting(0.0, *_SEG_NETS, omit_default=True)
    # Where the cascade's ED_M centres each voter cloud: its bounding box's centre (ours so
    # far; the paper does not say) or the voters' per-axis median, which a few voters
    # ED_S let through from a neighbour barely move (the box's centre moves by half their
    # offset, and with it every radius ED_M regresses).
    voter_centre: str = setting("bbox", ED_M, omit_default=True)


@dataclass(frozen=True)
class LossConfig:
    """The loss variant (Tab. e2evs2s) and the alpha/beta schedule of L_r (Eq. 6)."""

    name: str = setting("Lr+Lbce", *_ALL_NETS, views={ED_S: _seg_loss})
    alpha_beta_switch_epoch: int = setting(100, *_REG_NETS)
    alpha_beta_before: tuple[float, float] = setting((0.8, 0.2), *_REG_NETS)
    alpha_beta_after: tuple[float, float] = setting((0.2, 0.8), *_REG_NETS)


@dataclass(frozen=True)
class TrainConfig:
    """Adam with step decay (Sec. 5.2)."""

    epochs: int = setting(250, *_ALL_NETS)
    lr: float = setting(1e-4, *_ALL_NETS)
    lr_decay: float = setting(0.1, *_ALL_NETS)
    lr_step_epochs: int = setting(50, *_ALL_NETS)
    batch_seg: int = setting(8, *_SEG_NETS)
    batch_reg: int = setting(32, ED_M)
    # Budgets in optimizer steps (0: `epochs` passes over the training frames, the paper's).
    # With steps, an epoch is a 1/epochs share of them: lr steps, the alpha/beta switch,
    # validation and checkpoints keep their places in epochs (train.Budget).
    seg_steps: int = setting(0, *_SEG_NETS)  # ED_S (ED_SM)
    reg_steps: int = setting(0, ED_M)
    # Training frames each network draws from, evenly spaced (0: every training frame).
    seg_frames: int = setting(0, *_SEG_NETS)
    reg_frames: int = setting(0, ED_M)
    # Fixed seeded validation subsets (0: the whole held-out share), one per network: an ED_S
    # sample costs ~16x an ED_M one (N points, not M voters), so each gets its own size to
    # keep validation near a tenth of its training.
    seg_val_samples: int = setting(0, *_SEG_NETS)
    reg_val_samples: int = setting(0, ED_M)
    # Before each validation, BatchNorm's running statistics re-estimated at the current
    # weights from this many training batches (train mode, no gradient, each batch weighing
    # the same); 0: PyTorch's running averages, the paper's. At a high learning rate the
    # running averages trail the weights, and validation (and the test) then run a network
    # normalised for an older one (docs/decisions.md has the measured effect).
    bn_batches: int = setting(0, *_ALL_NETS, omit_default=True)
    device: str = setting("auto")
    threads: int = setting(0)  # torch intra-op threads; 0 -> os.cpu_count()
    val_fraction: float = setting(0.1, *_ALL_NETS)  # training split held out for validation
    # What ranks the epochs for ``<network>_best.pt``: mIoU at this threshold (ED_S, ED_SM)
    # and VCS at this rho in metres (ED_M, ED_SM). Training settings, so that evaluating at
    # another eval.seg_threshold or voting.rho reuses the trained networks.
    val_threshold: float = setting(0.5, *_SEG_NETS)
    val_rho: float = setting(0.005, *_REG_NETS)


@dataclass(frozen=True)
class VotingConfig:
    """Radial voting (DESIGN.md, "Radial voting, precisely")."""

    rho: float = setting(0.005, EVAL)  # voxel edge, metres
    shell: str = setting("default", EVAL)
    margin_voxels: int = setting(2, EVAL)
    voxel_budget: int = setting(64_000_000, EVAL)  # refuse larger accumulators (voxels)


@dataclass(frozen=True)
class EvalConfig:
    """Inference settings that do not need retraining."""

    seg_threshold: float = setting(0.5, EVAL)
    icp: bool = setting(True, EVAL)
    icp_mode: str = setting("point_to_plane", EVAL)
    icp_max_corr_rel: float = setting(0.1, EVAL)  # max correspondence, fraction of diameter
    icp_iterations: int = setting(30, EVAL)
    # > 0: ICP first at this max correspondence (fraction of the diameter), then from there
    # at icp_max_corr_rel: a wider basin for a keypoint pose a few centimetres off, the fine
    # stage's accuracy (0: one stage, the paper's "a few ICP iterations")
    icp_coarse_rel: float = setting(0.0, EVAL, omit_default=True)
    # > 0: the fine ICP stage (point-to-plane) weighs residuals with Tukey's biweight at this
    # scale (fraction of the diameter), so scene points off the model (ED_S's false
    # positives on the table or a neighbour) stop pulling the pose; the coarse stage stays
    # least squares (weighing both cost 5.6-15.6 points: docs/decisions.md). 0: least
    # squares (the paper's ICP).
    icp_robust_rel: float = setting(0.0, EVAL, omit_default=True)
    # > 0: keep only the thresholded foreground within this many object diameters of its
    # densest part before voters are drawn and ICP runs (models.gate_foreground): patches of
    # neighbouring objects that ED_S also marks leave. 0: every candidate (the paper).
    fg_gate: float = setting(0.0, EVAL, omit_default=True)
    # Which epoch of each network is evaluated: "best" (its validation ranks it, train.py)
    # or "last" (the end of the schedule; a small validation subset can rank a lucky epoch
    # of a still-swinging network first).
    checkpoint: str = setting("best", EVAL, omit_default=True)


@dataclass(frozen=True)
class RecordConfig:
    """What goes into recording.rrd."""

    enabled: bool = setting(True, RECORD)
    detail_first: int = setting(10, RECORD)
    detail_worst: int = setting(5, RECORD)
    detail_best: int = setting(0, RECORD)  # the best frames by the cell's ADD(S) error
    accumulator_fraction: float = setting(0.5, RECORD)  # voxels above it of the peak logged


@dataclass(frozen=True)
class Config:
    """Everything one run needs. ``preset`` records which preset the defaults came from."""

    preset: str = setting("paper")
    name: str = setting("run")
    seed: int = setting(0, DATASET, SAMPLES, *_ALL_NETS, EVAL)
    synth: SynthConfig = field(default_factory=SynthConfig)
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    voting: VotingConfig = field(default_factory=VotingConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    record: RecordConfig = field(default_factory=RecordConfig)

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)


def scoped(obj: Any, *scopes: str, prefix: str = "") -> dict[str, Any]:
    """``{dotted key: value}`` of the fields of ``obj`` (a Config or one of its sections)
    whose scope meets ``scopes``, each seen through its view for the first scope it has;
    an ``omit_default`` field at its default is left out."""
    out: dict[str, Any] = {}
    for f in fields(obj):
        value = getattr(obj, f.name)
        if is_dataclass(value):
            out.update(scoped(value, *scopes, prefix=f"{prefix}{f.name}."))
            continue
        hit = [s for s in scopes if s in f.metadata["scope"]]
        if f.metadata["omit_default"] and value == f.default:
            continue
        if hit:
            # A view applies only when every scope asked for sees the field through it.
            views = {f.metadata["views"].get(s) for s in hit}
            view = views.pop() if len(views) == 1 else None
            out[f"{prefix}{f.name}"] = to_dict(view(value) if view else value)
    return out


def digest(obj: Any, *scopes: str, **context: Any) -> str:
    """The 12-hex id of ``scopes`` of ``obj`` (a Config or a section): the fields whose
    scope meets them, the scopes' code versions and ``context`` (what the id also depends
    on that is not a setting: a split, an object, files). Every id of rcvbench is one."""
    if not scopes or set(scopes) - set(SCOPES):
        raise ValueError(f"digest: scopes must be among {SCOPES}, got {scopes}")
    blob = {
        "scopes": {s: SCOPE_VERSIONS[s] for s in sorted(set(scopes))},
        "fields": scoped(obj, *scopes),
        "context": context,
    }
    text = json.dumps(blob, sort_keys=True, separators=(",", ":"), default=list)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def networks_of(cfg: Config) -> tuple[str, ...]:
    """The networks ``cfg``'s architecture trains (``ed_s``, ``ed_m`` or ``ed_sm``)."""
    return NETWORKS_OF[cfg.model.architecture]


def preset(name: str) -> Config:
    """The named preset's config (one of :data:`PRESETS`; they are built in
    :mod:`rcvbench.presets`)."""
    from rcvbench import presets  # it builds on this module's dataclasses

    return presets.preset(name)


# --- validation ------------------------------------------------------------------------

_CHOICES = {
    "preset": PRESETS,
    "model.architecture": ARCHITECTURES,
    "model.backend": BACKENDS,
    "model.size": ("ci", "smoke", "paper", "standard"),
    "loss.name": LOSSES,
    "data.keypoint_strategy": KEYPOINT_STRATEGIES,
    "voting.shell": SHELLS,
    "model.voter_centre": VOTER_CENTRES,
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
        + ("seg_val_samples", "reg_val_samples", "bn_batches", "threads")
    ),
    "eval.fg_gate": "object diameters; 0: no gate",
    "eval.icp_coarse_rel": "0: one ICP stage",
    "eval.icp_robust_rel": "0: least squares",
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


# --- dict / TOML round trip --------------------------------------------------------------


def to_dict(obj: Any) -> Any:
    """Nested plain dict/list/scalar form of a config (tuples become lists)."""
    if is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [to_dict(v) for v in obj]
    return obj


def nest(flat: dict[str, Any]) -> dict[str, Any]:
    """``{"model.backend": x}`` -> ``{"model": {"backend": x}}`` (for :func:`from_dict`)."""
    out: dict[str, Any] = {}
    for key, value in flat.items():
        *parents, leaf = key.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def field_of(key: str) -> Any:
    """The dataclass field of the setting at dotted ``key``; None for no such setting or
    for a section (``"model"``)."""
    node: Any = Config()
    *parents, leaf = key.split(".")
    for name in parents:
        node = getattr(node, name, None)
        if not is_dataclass(node):
            return None
    hit = next((f for f in fields(node) if f.name == leaf), None)
    return None if hit is None or is_dataclass(getattr(node, leaf)) else hit


def scopes_of(key: str) -> tuple[str, ...]:
    """The scopes of the setting at dotted ``key`` (``()`` for no such setting)."""
    hit = field_of(key)
    return tuple(hit.metadata.get("scope", ())) if hit else ()


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested and dotted keys alike -> ``{"model.backend": x}``."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _coerce(value: Any, hint: Any, key: str, source: str) -> Any:
    """Convert a TOML value to the dataclass field's type, or raise naming the key."""
    origin = typing.get_origin(hint)
    if hint is bool:
        if isinstance(value, bool):
            return value
    elif hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif hint is str:
        if isinstance(value, str):
            return value
    elif origin is tuple and isinstance(value, list):
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], key, source) for v in value)
        if len(args) == len(value):
            return tuple(_coerce(v, a, key, source) for v, a in zip(value, args))
    elif origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(hint):
            try:
                return _coerce(value, arg, key, source)
            except ConfigError:
                pass
    name = getattr(hint, "__name__", str(hint))
    raise ConfigError(f"{source}: {key} = {value!r} has the wrong type (expected {name})")


def _merge(obj: Any, overrides: dict[str, Any], source: str, prefix: str = "") -> Any:
    hints = typing.get_type_hints(type(obj))
    known = {f.name for f in fields(obj)}
    changes: dict[str, Any] = {}
    for k, v in overrides.items():
        key = f"{prefix}{k}"
        if k not in known:
            raise ConfigError(
                f"{source}: unknown key {key!r} (expected one of {', '.join(sorted(known))})"
            )
        current = getattr(obj, k)
        if is_dataclass(current):
            if not isinstance(v, dict):
                raise ConfigError(f"{source}: {key} must be a table ([{key}])")
            changes[k] = _merge(current, v, source, f"{key}.")
        else:
            changes[k] = _coerce(v, hints[k], key, source)
    return replace(obj, **changes)


def from_dict(d: dict[str, Any], source: str = "config", base: Config | None = None) -> Config:
    """A validated Config: ``base`` (else the preset named in ``d``, else paper) + ``d``.

    A whole config as :func:`dumps` writes it (every field but ``omit_default`` ones, e.g. a
    run's config.toml) goes onto the fields' defaults instead of its preset: an option it
    lacks was added after it was written, so it had the option's default (the old
    behaviour), whatever the preset says now."""
    d = dict(d)
    name = d.get("preset", base.preset if base else "paper")
    if not isinstance(name, str):
        raise ConfigError(f"{source}: preset = {name!r} must be a string")
    if base is None:
        if name not in PRESETS:
            raise ConfigError(f"{source}: preset = {name!r} is not one of {', '.join(PRESETS)}")
        base = Config(preset=name) if _is_whole(d) else preset(name)
    return validate(_merge(base, d, source), source)


@functools.cache
def _whole_keys() -> frozenset[str]:
    return frozenset(_required_keys(Config()))


def _required_keys(obj: Any, prefix: str = "") -> set[str]:
    """Dotted keys of every field a whole config holds (``omit_default`` ones excepted)."""
    keys: set[str] = set()
    for f in fields(obj):
        value = getattr(obj, f.name)
        if is_dataclass(value):
            keys |= _required_keys(value, f"{prefix}{f.name}.")
        elif not f.metadata["omit_default"]:
            keys.add(f"{prefix}{f.name}")
    return keys


def _is_whole(d: dict[str, Any]) -> bool:
    return _whole_keys() <= set(flatten(d))


def load(path: str | os.PathLike[str], overrides: dict[str, Any] | None = None) -> Config:
    """Read a TOML config file; ``overrides`` (nested dict) are applied on top."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None
    cfg = from_dict(d, str(path))
    if overrides:
        cfg = from_dict(overrides, str(path), base=cfg)
    return cfg


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def dumps(cfg: Config) -> str:
    """The resolved config as TOML text that :func:`load` reads back to an equal Config."""
    d = to_dict(cfg)
    lines = [f"{k} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for section, table in d.items():
        if isinstance(table, dict):
            lines.append(f"\n[{section}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def save(cfg: Config, path: str | os.PathLike[str]) -> None:
    """Write the resolved config atomically."""
    atomic_write_text(path, dumps(cfg))


__all__ = [
    "Config",
    "SynthConfig",
    "DataConfig",
    "ModelConfig",
    "LossConfig",
    "TrainConfig",
    "VotingConfig",
    "EvalConfig",
    "RecordConfig",
    "preset",
    "load",
    "from_dict",
    "dumps",
    "save",
    "validate",
    "flatten",
    "nest",
    "field_of",
    "scopes_of",
    "to_dict",
    "PRESETS",
    "BACKENDS",
    "ARCHITECTURES",
    "LOSSES",
    "LOSS_VARIANTS",
    "setting",
    "scoped",
    "digest",
    "networks_of",
    "SCOPES",
    "SCOPE_VERSIONS",
    "NETWORKS",
    "NETWORKS_OF",
    "DATASET",
    "SAMPLES",
    "ED_S",
    "ED_M",
    "ED_SM",
    "OBJECTS",
    "EVAL",
    "RECORD",
]
