"""The presets: ``paper`` (the paper's defaults, Sec. 5.2), the CPU presets of the built-in
dataset's levels (``easy``, ``medium``, ``lmo``) and ``ci`` (every stage in seconds).

They differ in sizes and budgets, never in semantics (rcvbench.config says how a field
enters the ids); :func:`rcvbench.config.preset` is the way in.
"""

from __future__ import annotations

from rcvbench.config import (
    PRESETS,
    Config,
    DataConfig,
    EvalConfig,
    LossConfig,
    ModelConfig,
    RecordConfig,
    SynthConfig,
    TrainConfig,
    VotingConfig,
)
from rcvbench.errors import ConfigError

# ICP's model cloud in every preset but ci (whose pinned demo cells keep their ids): this
# many area-uniform samples of the model's mesh (eval.icp_model_points says why; the
# measurements are in docs/decisions.md, "ICP's model cloud").
ICP_MODEL_POINTS = 20_000


def _paper() -> Config:
    return Config(preset="paper", eval=EvalConfig(icp_model_points=ICP_MODEL_POINTS))


def _cpu(
    name: str,
    train_scenes: int,
    seg_steps: int,
    reg_steps: int,
    voter_centre: str = "bbox",
    fg_gate: float = 0.0,
    seg_threshold: float = 0.3,
    seg_bn_batches: int = 0,
    bn_source: str = "seeded",
    **synth,
) -> Config:
    """A CPU preset: the paper's networks and losses at CPU sizes, budgets in steps.

    N = 4096 scene points (at 2048 an object has a median of 50 voters, at 4096 twice as
    many), M = 128 voters, the narrow ``smoke`` widths, ED_M's ball radii x3 (pointnet2's
    radii assume a unit scene; ED_M's voters are in object radii, where the first balls held
    about two voters), keypoints 1 half-extent out instead of 2 (the same radius error moves
    them half as far; docs/decisions.md has both measured). 10 epochs of validation and
    checkpoints (20 made ED_S's validation ~20 % of its training); lr 3e-3 (the paper starts
    at 1e-4 for 250 epochs), x0.1 once, at 4/5 (a decay at 2/5 left ED_S 64 steps at full
    rate, and it had only just left "all background"); ED_S's output starts at a 3 %
    foreground prior (``model.seg_prior``, the easy level's share); alpha/beta switch at 2/5
    of training, as the paper's 100 of 250 epochs. BatchNorm's statistics re-estimated from
    8 training batches before each validation (``train.bn_batches``; ``seg_bn_batches`` and
    ``bn_source`` say how many and which for ED_S): with the running averages an ED_S
    validated as "all background" for its first 64 of 160 steps and swung by up to 0.3 mIoU
    between epochs. ED_S's foreground at inference: probability >= ``seg_threshold``, 0.3
    unless the level says (from the prior its probabilities sit low;
    ablations/easy_steps.toml: +2.5 to +7.5 points of ADD(S) after ICP against 0.5 in each
    of its 4 budgets). ICP in two stages, first at 0.2 diameters of max correspondence, then
    at 0.1 (``eval.icp_coarse_rel``): a keypoint pose 0.1-0.25 diameters off is outside the
    fine stage's basin, and CPU-trained radii leave many there (on 160 frames of 40 scenes,
    four networks: +1.9 to +12.5 points after ICP, medium +5.6 +- 2.1;
    reports/eval_levers_paired.csv). The synthetic set: ``train_scenes`` of 12 frames, 80
    test frames of 20 scenes (4 each: frames of a scene share its layout, and on 4 scenes of
    20 frames one cell's ADD(S) had a standard error of ~10 points over scenes, ~5 on 40
    scenes of 4; reports/easy_steps_wide_split.csv), the level named like the preset,
    ``synth`` for the rest (clutter). ``voter_centre``: where ED_M's voter clouds are
    centred (``model.voter_centre``); ``fg_gate``: voters and ICP only from the foreground
    within that many object diameters of its densest part (``eval.fg_gate``, 0: all of it;
    docs/decisions.md has both measured).
    """
    return Config(
        preset=name,
        synth=SynthConfig(
            level=name,
            train_scenes=train_scenes,
            train_frames_per_scene=12,
            test_scenes=20,
            test_frames_per_scene=4,
            **synth,
        ),
        data=DataConfig(n_points=4096, n_foreground=128, keypoint_scale=1.0),
        model=ModelConfig(
            size="smoke", reg_radius_scale=3.0, seg_prior=0.03, voter_centre=voter_centre
        ),
        loss=LossConfig(alpha_beta_switch_epoch=4),
        train=TrainConfig(
            epochs=10,
            lr=3e-3,
            lr_step_epochs=8,
            batch_seg=8,
            batch_reg=16,
            seg_steps=seg_steps,
            reg_steps=reg_steps,
            seg_val_samples=16,
            reg_val_samples=48,
            bn_batches=8,
            seg_bn_batches=seg_bn_batches,
            bn_source=bn_source,
        ),
        voting=VotingConfig(rho=0.005),
        eval=EvalConfig(
            seg_threshold=seg_threshold,
            icp_coarse_rel=0.2,
            fg_gate=fg_gate,
            icp_model_points=ICP_MODEL_POINTS,
        ),
    )


def _easy() -> Config:
    # Does the pipeline learn: ED_S 160 steps (~5 min on one core), ED_M 2,500 (~6 min on
    # the other, beside it: train.side_process); ablations/easy_budget.toml, easy_steps.toml
    # and easy_reg.toml measured the alternatives. ED_M's voters centred on their median:
    # with it 2,500 steps gave +11 to +15 points of ADD(S) before ICP over 1,000 on 40 other
    # scenes (3 seeds; with the box centre more steps lost them, reports/voter_centre.md).
    # 2,400 training frames of light clutter (~2 min to generate, once); 80 test frames.
    # The foreground gated at 0.5 diameters: ED_S also marks patches of the neighbours, and
    # on 40 other scenes the gate gave +10.0 +- 4.3 points of ADD(S) after ICP. BatchNorm
    # from the epoch's own last batches, 2 for ED_S: from 8 fresh ones it was 27 % of ED_S's
    # training for the same validation mIoU; ED_M keeps 8, which cost it 3-4 % and which its
    # validation VCS needed (docs/decisions.md). medium and lmo keep 8 fresh ones until
    # their matrices are trained again.
    return _cpu(
        "easy",
        200,
        160,
        2500,
        voter_centre="median",
        fg_gate=0.5,
        seg_bn_batches=2,
        bn_source="epoch",
        objects_per_scene=3,
        distractors_per_scene=2,
    )


def _medium() -> Config:
    # CPU ablations: the easy budget x2 on LM-O's clutter (5 targets, 4 distractors) with
    # some occlusion; obj 1 is in all 80 test frames, the others in some. ED_M's voters
    # centred on their median: a neighbour's stray voters move the box's centre, and at
    # this level that cost 3.1-10.6 points of ADD(S) after ICP (reports/voter_centre.md).
    # The foreground gated at 0.6 diameters: +6.0 points before ICP, +2.7 after, over the
    # 3 seeds' networks on 40 other scenes (docs/decisions.md).
    return _cpu("medium", 200, 320, 2000, voter_centre="median", fg_gate=0.6)


def _lmo() -> Config:
    # The LM-O-like level on a CPU: a learning curve's worth (ED_M ~1 h), not the paper's
    # budget (which is the paper preset, on a GPU). 4,800 training frames. The foreground
    # gated at 0.5 diameters: +5.6 +- 2.4 and +6.9 +- 2.8 points of ADD(S) after ICP for two
    # lmo networks on 40 other scenes (docs/decisions.md). ED_S's foreground at probability
    # >= 0.1: its 480 steps leave the rarer objects' probabilities low, and on 40 other
    # scenes 0.1 against 0.3 gave obj_3 +16.3 +- 4.4 and obj_4 +6.5 +- 2.7 points after ICP
    # (from 0 and 1 %), obj_1, obj_2, obj_5 0 / +5.6 / 0 (reports/seg_threshold_lmo_wide*).
    return _cpu("lmo", 400, 480, 12000, fg_gate=0.5, seg_threshold=0.1)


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
        train=TrainConfig(
            epochs=2, lr=1e-3, lr_step_epochs=1, batch_seg=4, batch_reg=4, val_rho=0.01
        ),
        voting=VotingConfig(rho=0.01),
        eval=EvalConfig(icp_iterations=10),
        record=RecordConfig(detail_first=2, detail_worst=1),
    )


_PRESET_FACTORIES = {
    "ci": _ci,
    "easy": _easy,
    "medium": _medium,
    "lmo": _lmo,
    "paper": _paper,
}


def preset(name: str) -> Config:
    """The named preset's config (one of :data:`PRESETS`)."""
    if name not in _PRESET_FACTORIES:
        raise ConfigError(f"preset: unknown preset {name!r} (expected one of {', '.join(PRESETS)})")
    return _PRESET_FACTORIES[name]()
