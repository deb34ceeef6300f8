"""Typed configuration, the three presets, and TOML loading with validation.

A run is described by one :class:`Config`: nested frozen dataclasses, one per pipeline
stage. Presets (``ci``, ``smoke``, ``paper``) differ only in sizes (points, epochs, widths,
dataset size), never in semantics; ``paper`` holds the paper's defaults (Sec. 5.2).

A TOML file names a preset and overrides any field::

    preset = "smoke"
    seed = 1
    [model]
    backend = "dgcnn"
    [train]
    epochs = 20

Unknown sections or keys, and values of the wrong type or outside their domain, raise
:class:`~rcvbench.errors.ConfigError` naming the file and the dotted key.
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import tomllib
import types
import typing
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any

from rcvbench.errors import ConfigError

PRESETS = ("ci", "smoke", "paper")
ARCHITECTURES = ("cascade", "parallel")
BACKENDS = ("pointnet2", "point_transformer", "dgcnn", "subdivnet", "lppf", "lfpfh")
LOSSES = ("Lr+Lbce", "Leps+Lbce", "Ls")
KEYPOINT_STRATEGIES = ("disperse", "fps", "bbox")
SHELLS = ("default", "reference")
ICP_MODES = ("point_to_point", "point_to_plane")
DEVICES = ("auto", "cpu", "cuda")


@dataclass(frozen=True)
class SynthConfig:
    """Size of the generated BOP dataset (``rcvbench synth``)."""

    n_objects: int = 8
    train_scenes: int = 4
    train_frames_per_scene: int = 50
    test_scenes: int = 2
    test_frames_per_scene: int = 25
    objects_per_scene: int = 5  # target objects placed in each scene (<= n_objects)
    distractors_per_scene: int = 4
    noise: bool = True  # sensor model on; off gives exact ray-cast depth


@dataclass(frozen=True)
class DataConfig:
    """What a sample is: scene points, foreground voters and keypoints (Sec. 5.2)."""

    root: str = ""  # BOP dataset root; empty -> the run's synthetic dataset
    train_split: str = "train"
    test_split: str = "test"
    objects: tuple[int, ...] = (1,)  # target obj_ids; one network per object as in the paper
    n_points: int = 2**15  # N, scene points after sampling
    n_foreground: int = 1024  # M, voters fed to ED_M
    n_keypoints: int = 3  # K
    keypoint_strategy: str = "disperse"
    keypoint_scale: float = 2.0  # disperse/bbox: keypoints this far out, in half-extents
    min_visib_fract: float = 0.0  # instances below are skipped (and counted)
    max_frames: int = 0  # 0 -> every frame of the split


@dataclass(frozen=True)
class ModelConfig:
    """Which architecture and backend, at which width."""

    architecture: str = "cascade"
    backend: str = "pointnet2"
    size: str = "paper"  # backend width: ci | smoke | paper | standard (dgcnn)


@dataclass(frozen=True)
class LossConfig:
    """The loss variant (Tab. e2evs2s) and the alpha/beta schedule of L_r (Eq. 6)."""

    name: str = "Lr+Lbce"
    alpha_beta_switch_epoch: int = 100
    alpha_beta_before: tuple[float, float] = (0.8, 0.2)
    alpha_beta_after: tuple[float, float] = (0.2, 0.8)


@dataclass(frozen=True)
class TrainConfig:
    """Adam with step decay (Sec. 5.2)."""

    epochs: int = 250
    lr: float = 1e-4
    lr_decay: float = 0.1
    lr_step_epochs: int = 50
    batch_seg: int = 8
    batch_reg: int = 32
    samples_per_epoch: int = 0  # 0 -> every training sample once per epoch
    device: str = "auto"
    threads: int = 0  # torch intra-op threads; 0 -> os.cpu_count()
    val_fraction: float = 0.1  # share of the training split held out for validation


@dataclass(frozen=True)
class VotingConfig:
    """Radial voting (DESIGN.md, "Radial voting, precisely")."""

    rho: float = 0.005  # voxel edge, metres
    shell: str = "default"
    margin_voxels: int = 2
    voxel_budget: int = 64_000_000  # refuse accumulators larger than this many voxels


@dataclass(frozen=True)
class EvalConfig:
    """Inference settings that do not need retraining."""

    seg_threshold: float = 0.5
    icp: bool = True
    icp_mode: str = "point_to_plane"
    icp_max_corr_rel: float = 0.1  # max correspondence distance, fraction of diameter
    icp_iterations: int = 30


@dataclass(frozen=True)
class RecordConfig:
    """What goes into recording.rrd."""

    enabled: bool = True
    detail_first: int = 10
    detail_worst: int = 5
    detail_best: int = 0  # the best frames by the cell's ADD(S) error (a good frame to view)
    accumulator_fraction: float = 0.5  # voxels above this fraction of the peak are logged


@dataclass(frozen=True)
class Config:
    """Everything one run needs. ``preset`` records which preset the defaults came from."""

    preset: str = "paper"
    name: str = "run"
    seed: int = 0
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

    def hash(self, *sections: str) -> str:
        """Stable 12-hex digest of the whole config, or of the named sections only."""
        d = self.to_dict()
        if sections:
            d = {s: d[s] for s in sections}
        blob = json.dumps(d, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:12]


def _paper() -> Config:
    return Config(preset="paper")


def _smoke() -> Config:
    # CPU-sized: about ten minutes of training for one object on 2 cores. 30 epochs of 128
    # samples instead of 250 of the whole split, so the learning rate starts 10x higher and
    # the step decay and alpha/beta switch keep the paper's proportions (2/5 of training).
    return Config(
        preset="smoke",
        # 40 scenes of 15 views: each scene rests every object in one pose, so many short
        # scenes show the networks many poses (600 frames, ~30 s to generate).
        synth=SynthConfig(
            train_scenes=40, train_frames_per_scene=15, test_scenes=2, test_frames_per_scene=20
        ),
        data=DataConfig(n_points=2048, n_foreground=128),
        model=ModelConfig(size="smoke"),
        loss=LossConfig(alpha_beta_switch_epoch=12),
        train=TrainConfig(
            epochs=30, lr=1e-3, lr_step_epochs=12, batch_seg=8, batch_reg=16, samples_per_epoch=128
        ),
        voting=VotingConfig(rho=0.005),
    )


def _ci() -> Config:
    # Seconds on 2 cores: enough to exercise every stage, not to learn much.
    return Config(
        preset="ci",
        synth=SynthConfig(
            train_scenes=2,
            train_frames_per_scene=3,
            test_scenes=1,
            test_frames_per_scene=3,
            objects_per_scene=4,
            distractors_per_scene=2,
        ),
        data=DataConfig(n_points=1024, n_foreground=128),
        model=ModelConfig(size="ci"),
        loss=LossConfig(alpha_beta_switch_epoch=1),
        train=TrainConfig(epochs=2, lr=1e-3, lr_step_epochs=1, batch_seg=4, batch_reg=4),
        voting=VotingConfig(rho=0.01),
        eval=EvalConfig(icp_iterations=10),
        record=RecordConfig(detail_first=2, detail_worst=1),
    )


_PRESET_FACTORIES = {"ci": _ci, "smoke": _smoke, "paper": _paper}


def preset(name: str) -> Config:
    """The named preset's config (``ci``, ``smoke`` or ``paper``)."""
    if name not in _PRESET_FACTORIES:
        raise ConfigError(f"preset: unknown preset {name!r} (expected one of {', '.join(PRESETS)})")
    return _PRESET_FACTORIES[name]()


# --- validation ------------------------------------------------------------------------

_CHOICES = {
    "preset": PRESETS,
    "model.architecture": ARCHITECTURES,
    "model.backend": BACKENDS,
    "model.size": ("ci", "smoke", "paper", "standard"),
    "loss.name": LOSSES,
    "data.keypoint_strategy": KEYPOINT_STRATEGIES,
    "voting.shell": SHELLS,
    "eval.icp_mode": ICP_MODES,
    "train.device": DEVICES,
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
}
_UNIT_INTERVAL = {
    "eval.seg_threshold",
    "data.min_visib_fract",
    "record.accumulator_fraction",
    "train.val_fraction",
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
    if not cfg.data.objects:
        raise ConfigError(f"{source}: data.objects is empty (expected at least one obj_id)")
    if cfg.synth.objects_per_scene > cfg.synth.n_objects:
        raise ConfigError(
            f"{source}: synth.objects_per_scene = {cfg.synth.objects_per_scene} "
            f"exceeds synth.n_objects = {cfg.synth.n_objects}"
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
    """A validated Config: ``base`` (else the preset named in ``d``, else paper) + ``d``."""
    d = dict(d)
    name = d.get("preset", base.preset if base else "paper")
    if not isinstance(name, str):
        raise ConfigError(f"{source}: preset = {name!r} must be a string")
    if base is None:
        if name not in _PRESET_FACTORIES:
            raise ConfigError(f"{source}: preset = {name!r} is not one of {', '.join(PRESETS)}")
        base = preset(name)
    return validate(_merge(base, d, source), source)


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


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to a temporary file beside ``path`` and rename it into place."""
    atomic_write_bytes(path, text.encode())


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path`` and rename it into place.

    The file gets the permissions a plain ``open(path, "wb")`` would (0666 minus the umask;
    ``tempfile.mkstemp`` would make every output 0600). A ``path`` that is a directory is
    refused with an InputError naming it.
    """
    from rcvbench.errors import InputError

    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a directory (expected a file path to write)")
    path.parent.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):  # a random name beside the target, created exclusively
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:
            fd = os.open(tmp, flags, 0o666)  # the umask applies, as for any new file
            break
        except FileExistsError:
            continue
    else:
        raise FileExistsError(f"{path.parent}: no free temporary name for {path.name}")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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
    "to_dict",
    "atomic_write_text",
    "atomic_write_bytes",
    "PRESETS",
    "BACKENDS",
    "ARCHITECTURES",
    "LOSSES",
]
