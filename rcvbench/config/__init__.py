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

Modules: :mod:`~rcvbench.config.schema` (the sections and their fields with their scopes,
the ids, dotted-key helpers), :mod:`~rcvbench.config.checks` (domains and cross-field
rules: :func:`validate`) and :mod:`~rcvbench.config.roundtrip` (dicts and TOML files in
and out). Everything is imported from here.
"""

from rcvbench.config.checks import validate
from rcvbench.config.roundtrip import dumps, from_dict, load, save
from rcvbench.config.schema import (
    ARCHITECTURES,
    BACKENDS,
    BN_SOURCES,
    CHECKPOINTS,
    DATASET,
    DEVICES,
    ED_M,
    ED_S,
    ED_SM,
    EVAL,
    ICP_MODES,
    KEYPOINT_STRATEGIES,
    LEVELS,
    LOSS_VARIANTS,
    LOSSES,
    NETWORKS,
    NETWORKS_OF,
    OBJECTS,
    PRECISIONS,
    PRESETS,
    RECORD,
    SAMPLES,
    SCOPE_VERSIONS,
    SCOPES,
    SHELLS,
    VOTER_CENTRES,
    Config,
    DataConfig,
    EvalConfig,
    LossConfig,
    ModelConfig,
    RecordConfig,
    SynthConfig,
    TrainConfig,
    VotingConfig,
    digest,
    field_of,
    flatten,
    nest,
    networks_of,
    preset,
    scoped,
    scopes_of,
    setting,
    to_dict,
)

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
    "KEYPOINT_STRATEGIES",
    "SHELLS",
    "ICP_MODES",
    "DEVICES",
    "CHECKPOINTS",
    "VOTER_CENTRES",
    "PRECISIONS",
    "BN_SOURCES",
    "LEVELS",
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
