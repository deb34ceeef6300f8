"""The config's schema: one frozen dataclass per pipeline stage, each field with its scope
(:func:`setting`), and the ids built from the scopes (:func:`scoped`, :func:`digest`)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any

PRESETS = ("ci", "easy", "medium", "lmo", "paper")
ARCHITECTURES = ("cascade", "parallel")
BACKENDS = ("pointnet2", "point_transformer", "dgcnn", "subdivnet", "lppf", "lfpfh")
KEYPOINT_STRATEGIES = ("disperse", "fps", "bbox")
SHELLS = ("default", "reference")
ICP_MODES = ("point_to_point", "point_to_plane")
DEVICES = ("auto", "cpu", "cuda")
CHECKPOINTS = ("best", "last")  # which epoch eval.checkpoint loads (runs.load_trained)
VOTER_CENTRES = ("bbox", "median")  # where ED_M's voter cloud is centred (models)
PRECISIONS = ("float32", "bfloat16")  # the networks' dense layers (models.run_network)
LEVELS = ("easy", "medium", "lmo")  # the built-in dataset's difficulty (data.synth.LEVELS)
BN_SOURCES = ("seeded", "epoch")  # which training batches re-estimate BatchNorm (train)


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
    # The share of the training split's scenes laid out and viewed in the level's *test*
    # style (evenly spread over the scene ids; scenes of their own, not the test split's).
    # 0: the level as defined. Only lmo's two styles differ: there it gives the training
    # split packed, occluded, low views like BOP's rendered training images (docs/decisions.md).
    train_like_test: float = setting(0.0, DATASET, *_ALL_NETS, omit_default=True)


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
    # The dtype each network's dense layers compute in (torch.autocast; weights, optimiser,
    # losses and everything outside the networks stay float32): ED_S / ED_SM, and ED_M.
    # bfloat16 is not the paper's: a CPU with AVX512-BF16 (or AMX) runs its GEMMs ~5x
    # faster, one without emulates them (slower than float32). Measured (docs/decisions.md,
    # "The dense layers' precision"): ED_S trains 2x faster and segments as well; ED_M loses
    # radius accuracy.
    seg_precision: str = setting("float32", *_SEG_NETS, omit_default=True)
    reg_precision: str = setting("float32", ED_M, omit_default=True)


@dataclass(frozen=True)
class LossConfig:
    """The loss variant (Tab. e2evs2s) and the alpha/beta schedule of L_r (Eq. 6)."""

    name: str = setting("Lr+Lbce", *_ALL_NETS, views={ED_S: _seg_loss})
    # Weight w of a foreground point in the segmentation loss (1: the paper's unweighted
    # L_bce). Not the paper's; for objects whose foreground is ~1 % of the N points, where
    # an ED_S can stay "all background" (docs/decisions.md has the measured effect).
    seg_pos_weight: float = setting(1.0, *_SEG_NETS, omit_default=True)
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
    # Which batches: fresh seeded draws of the training set ("seeded"), or the epoch's own
    # last ones run again at its final weights ("epoch"): the ops cache already holds their
    # neighbour structure, which is about half of a forward pass without gradient.
    bn_source: str = setting("seeded", *_ALL_NETS, omit_default=True)
    # ED_S's (ED_SM's) own count (0: bn_batches): an ED_S batch holds N points a cloud, an
    # ED_M one M voters, so ED_S's statistics need fewer batches and each costs far more.
    seg_bn_batches: int = setting(0, *_SEG_NETS, omit_default=True)
    device: str = setting("auto")
    threads: int = setting(0)  # torch intra-op threads; 0 -> os.cpu_count()
    # A cascade on the CPU with 2 or more threads trains ED_M in a second process beside
    # ED_S (ED_S on threads - 1, ED_M on 1): ED_M learns from GT voters, so it needs nothing
    # of ED_S, and its small steps gain nothing from a second thread (train.py).
    side_process: bool = setting(True)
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
    # > 0: ICP registers onto this many points spread uniformly by area over the model's
    # mesh (normals interpolated), not onto its vertices: sparse or uneven vertices leave
    # every scene point millimetres from its counterpart, and ICP started at the GT pose
    # walked up to 0.05 diameters away (docs/decisions.md). 0: the vertices.
    icp_model_points: int = setting(0, EVAL, omit_default=True)
    # > 0: keep only the thresholded foreground within this many object diameters of its
    # densest part before voters are drawn and ICP runs (models.gate_foreground): patches of
    # neighbouring objects that ED_S also marks leave. 0: every candidate (the paper).
    fg_gate: float = setting(0.0, EVAL, omit_default=True)
    # > 0: a frame where fewer points pass seg_threshold takes this many of its most probable
    # valid points instead (then the gate), so an ED_S whose probabilities sit below the
    # threshold on a small or rare object still hands ED_M voters where it ranks them
    # highest. 0: the thresholded points only (the paper).
    seg_min_points: int = setting(0, EVAL, omit_default=True)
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


# --- dotted keys ----------------------------------------------------------------------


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


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested and dotted keys alike -> ``{"model.backend": x}``."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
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
