"""Config presets, TOML round trip, and validation that names the bad key."""

from __future__ import annotations

import dataclasses

import pytest

from rcvbench import config
from rcvbench.errors import ConfigError


def test_paper_preset_holds_the_paper_defaults():
    cfg = config.preset("paper")
    assert cfg.data.n_points == 2**15
    assert cfg.data.n_foreground == 1024
    assert cfg.data.n_keypoints == 3
    assert (cfg.train.lr, cfg.train.lr_decay, cfg.train.lr_step_epochs) == (1e-4, 0.1, 50)
    assert cfg.train.epochs == 250
    assert (cfg.train.batch_seg, cfg.train.batch_reg) == (8, 32)
    assert cfg.loss.alpha_beta_switch_epoch == 100
    assert cfg.loss.alpha_beta_before == (0.8, 0.2)
    assert cfg.loss.alpha_beta_after == (0.2, 0.8)
    assert cfg.voting.rho == 0.005


@pytest.mark.parametrize("name", config.PRESETS)
def test_presets_are_valid_and_round_trip_through_toml(name, tmp_path):
    cfg = config.validate(config.preset(name))
    path = tmp_path / "c.toml"
    config.save(cfg, path)
    assert config.load(path) == cfg
    assert config.digest(config.load(path), *config.SCOPES) == config.digest(cfg, *config.SCOPES)


def test_overrides_apply_on_top_of_the_named_preset(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(
        'preset = "ci"\nseed = 3\n[model]\nbackend = "dgcnn"\n[data]\nobjects = [2, 5]\n'
    )
    cfg = config.load(path)
    assert cfg.preset == "ci" and cfg.seed == 3
    assert cfg.model.backend == "dgcnn"
    assert cfg.data.objects == (2, 5)
    assert cfg.data.n_points == config.preset("ci").data.n_points


@pytest.mark.parametrize(
    "text, expected",
    [
        ("[train]\nlrr = 1.0\n", "unknown key 'train.lrr'"),
        ("[trainn]\nlr = 1.0\n", "unknown key 'trainn'"),
        ('[train]\nlr = "fast"\n', "train.lr"),
        ('[model]\nbackend = "resnet"\n', "model.backend"),
        ("[data]\nn_keypoints = 2\n", "data.n_keypoints"),
        ("[data]\nn_foreground = 99999999\n", "data.n_foreground"),
        ("[voting]\nrho = -1.0\n", "voting.rho"),
        ("[model]\nseg_prior = 1.0\n", "model.seg_prior"),
        ('[model]\nseg_precision = "float16"\n', "model.seg_precision"),
        ('[model]\nreg_precision = "half"\n', "model.reg_precision"),
        ("[loss]\nseg_pos_weight = 0.0\n", "loss.seg_pos_weight"),
        ('[eval]\ncheckpoint = "first"\n', "eval.checkpoint"),
        ("[eval]\nfg_gate = -0.5\n", "eval.fg_gate"),
        ("[eval]\nseg_min_points = -1\n", "eval.seg_min_points"),
        ("[eval]\nicp_robust_rel = -0.1\n", "eval.icp_robust_rel"),
        ("[eval]\nicp_model_points = -1\n", "eval.icp_model_points"),
        ('[eval]\nicp_robust_rel = 0.05\nicp_mode = "point_to_point"\n', "eval.icp_robust_rel"),
        ('preset = "huge"\n', "preset"),
        ("[train\n", "not valid TOML"),
    ],
)
def test_bad_config_names_the_file_and_key(tmp_path, text, expected):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        config.load(path)
    assert expected in str(err.value)
    assert str(path) in str(err.value)


def test_missing_config_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="no such config file"):
        config.load(tmp_path / "absent.toml")


def test_a_digest_follows_its_scopes_only():
    a = config.preset("ci")
    b = config.from_dict({"train": {"batch_reg": 3}}, base=a)
    assert config.digest(a, config.ED_M) != config.digest(b, config.ED_M)
    assert config.digest(a, config.ED_S) == config.digest(b, config.ED_S)
    assert config.digest(a, config.ED_S) != config.digest(a, config.ED_M)  # scopes differ


def test_a_digest_moves_with_its_scopes_code_version(monkeypatch):
    cfg = config.preset("ci")
    before = config.digest(cfg, config.ED_M)
    monkeypatch.setitem(config.SCOPE_VERSIONS, config.ED_M, config.SCOPE_VERSIONS["ed_m"] + 1)
    assert config.digest(cfg, config.ED_M) != before
    assert config.digest(cfg, config.ED_S) == config.digest(config.preset("ci"), config.ED_S)


def test_every_field_declares_a_known_scope():
    def walk(obj, prefix=""):
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                yield from walk(value, f"{prefix}{f.name}.")
            else:
                yield f"{prefix}{f.name}", f.metadata.get("scope")

    for key, scope in walk(config.preset("paper")):
        assert scope is not None, f"{key} declares no scope (use config.setting)"
        assert scope <= set(config.SCOPES), key


# --- run identity: which ids a change of each field moves -----------------------------------

NETS = {"ed_s", "ed_m", "ed_sm", "training", "group", "cell"}
TRAINING = NETS  # a change that shapes every network moves every id downstream of them
REG = {"ed_m", "ed_sm", "training", "group", "cell"}
SEG = {"ed_s", "ed_sm", "training", "group", "cell"}
# field -> (a new value, the ids that must move); what is not listed must stay.
MOVES = {
    "preset": ("medium", set()),
    "name": ("other", set()),
    "seed": (7, {"dataset", "samples"} | TRAINING),
    "synth.n_objects": (7, {"dataset"} | TRAINING),
    "synth.train_scenes": (3, {"dataset"} | TRAINING),
    "synth.train_frames_per_scene": (4, {"dataset"} | TRAINING),
    "synth.test_scenes": (3, {"dataset", "cell"}),
    "synth.test_frames_per_scene": (4, {"dataset", "cell"}),
    "synth.objects_per_scene": (3, {"dataset"} | TRAINING),
    "synth.distractors_per_scene": (1, {"dataset"} | TRAINING),
    "synth.noise": (False, {"dataset"} | TRAINING),
    "synth.level": ("easy", {"dataset"} | TRAINING),
    "synth.train_like_test": (0.5, {"dataset"} | TRAINING),
    # in an ablation the dataset enters cell and group ids by its label, not its path
    "data.root": ("/data/lmo", {"ed_s", "ed_m", "ed_sm", "training"}),
    "data.train_split": ("train_pbr", TRAINING),
    "data.test_split": ("val", {"cell"}),
    "data.objects": ((1, 2), {"group", "cell"}),
    "data.n_points": (512, {"samples"} | TRAINING),
    "data.n_foreground": (64, {"samples"} | REG),
    "data.n_keypoints": (4, {"samples"} | REG),
    "data.keypoint_strategy": ("fps", {"samples"} | REG),
    "data.keypoint_scale": (1.0, {"samples"} | REG),
    "data.min_visib_fract": (0.1, {"samples"} | TRAINING),
    "data.max_frames": (5, TRAINING),
    "model.architecture": ("parallel", TRAINING),
    "model.backend": ("dgcnn", TRAINING),
    "model.size": ("smoke", TRAINING),
    "model.seg_radius_scale": (2.0, SEG),
    "model.reg_radius_scale": (2.0, {"ed_m", "training", "group", "cell"}),
    "model.seg_prior": (0.03, {"ed_s", "ed_sm", "training", "group", "cell"}),
    "model.voter_centre": ("median", {"ed_m", "training", "group", "cell"}),
    "model.seg_precision": ("bfloat16", SEG),
    "model.reg_precision": ("bfloat16", {"ed_m", "training", "group", "cell"}),
    "loss.name": ("Leps+Lbce", REG),  # ED_S sees only the segmentation loss: BCE in both
    "loss.seg_pos_weight": (4.0, SEG),
    "loss.alpha_beta_switch_epoch": (2, REG),
    "loss.alpha_beta_before": ((0.5, 0.5), REG),
    "loss.alpha_beta_after": ((0.5, 0.5), REG),
    "train.epochs": (3, TRAINING),
    "train.bn_batches": (4, TRAINING),
    "train.bn_source": ("epoch", TRAINING),
    "train.seg_bn_batches": (2, SEG),
    "train.lr": (1e-2, TRAINING),
    "train.lr_decay": (0.5, TRAINING),
    "train.lr_step_epochs": (2, TRAINING),
    "train.batch_seg": (2, SEG),
    "train.batch_reg": (2, {"ed_m", "training", "group", "cell"}),  # ED_SM takes batch_seg
    "train.seg_steps": (4, SEG),
    "train.reg_steps": (4, {"ed_m", "training", "group", "cell"}),
    "train.seg_frames": (4, SEG),
    "train.reg_frames": (4, {"ed_m", "training", "group", "cell"}),
    "train.seg_val_samples": (4, SEG),
    "train.reg_val_samples": (4, {"ed_m", "training", "group", "cell"}),
    "train.device": ("cpu", set()),
    "train.threads": (1, set()),
    "train.side_process": (False, set()),
    "train.val_fraction": (0.2, TRAINING),
    "train.val_threshold": (0.4, SEG),  # it ranks ED_S's epochs by mIoU
    "train.val_rho": (0.02, REG),  # it ranks ED_M's epochs by VCS
    "voting.rho": (0.02, {"cell"}),
    "voting.shell": ("reference", {"cell"}),
    "voting.margin_voxels": (3, {"cell"}),
    "voting.voxel_budget": (1000, {"cell"}),
    "eval.seg_threshold": (0.4, {"cell"}),
    "eval.icp": (False, {"cell"}),
    "eval.icp_mode": ("point_to_point", {"cell"}),
    "eval.icp_max_corr_rel": (0.2, {"cell"}),
    "eval.icp_iterations": (5, {"cell"}),
    "eval.icp_coarse_rel": (0.3, {"cell"}),
    "eval.icp_robust_rel": (0.05, {"cell"}),
    "eval.icp_model_points": (20000, {"cell"}),
    "eval.fg_gate": (0.5, {"cell"}),
    "eval.seg_min_points": (16, {"cell"}),
    "eval.checkpoint": ("last", {"cell"}),
    "record.enabled": (False, {"cell"}),
    "record.detail_first": (1, {"cell"}),
    "record.detail_worst": (2, {"cell"}),
    "record.detail_best": (3, {"cell"}),
    "record.accumulator_fraction": (0.9, {"cell"}),
}


class _OneFrame:
    """The least of a BopDataset that ObjectSamples needs to compute its cache key."""

    def __init__(self, root):
        from test_samples import sphere_model

        self.root, self._model = root, sphere_model(1)

    def model(self, obj_id):
        return self._model

    def frame_keys(self, split, objects, min_visib, targets_only=False):
        return [(0, 0)]


def _ids(cfg, tmp_path) -> dict[str, str]:
    from rcvbench import ablation, runs
    from rcvbench.data import synth
    from rcvbench.data.samples import ObjectSamples

    samples = ObjectSamples(_OneFrame(tmp_path), "train", 1, cfg.data, seed=cfg.seed)
    return {
        "dataset": synth.dataset_id(cfg.synth, cfg.seed),
        "samples": samples.cache_key,
        **{n: runs.network_id(cfg, n) for n in config.NETWORKS},
        "training": runs.training_id(cfg),
        "group": ablation.group_id(cfg, "synthetic"),
        "cell": ablation.cell_id(cfg, "synthetic"),
    }


def test_changing_each_field_moves_exactly_its_ids(tmp_path):
    base = config.preset("ci")
    flat = config.flatten(config.to_dict(base))
    assert set(MOVES) == set(flat), "every config field needs a row in MOVES"
    before = _ids(base, tmp_path)
    for key, (value, expected) in MOVES.items():
        assert flat[key] != config.to_dict(value), key
        section, _, name = key.rpartition(".")
        value = config.to_dict(value)  # as TOML gives it: lists, not tuples
        changed = config.from_dict({section: {name: value}} if section else {key: value}, base=base)
        after = _ids(changed, tmp_path)
        moved = {k for k in before if after[k] != before[k]}
        assert moved == expected, f"{key}: moved {sorted(moved)}, expected {sorted(expected)}"


def test_an_option_added_later_keeps_every_id_while_at_its_default(tmp_path):
    base = config.preset("ci")
    omitted = [
        f"{section}.{f.name}"
        for section, cls in (
            ("synth", config.SynthConfig),
            ("model", config.ModelConfig),
            ("eval", config.EvalConfig),
        )
        for f in dataclasses.fields(cls)
        if f.metadata["omit_default"]
    ]
    assert {"model.seg_prior", "eval.checkpoint", "synth.train_like_test"} <= set(omitted)
    ids = config.scoped(base, *config.SCOPES)
    assert not any(key in ids for key in omitted)
    at_default = {
        "synth": {"train_like_test": 0.0},
        "model": {"seg_prior": 0.0},
        "eval": {"checkpoint": "best"},
    }
    explicit = config.from_dict(at_default, base=base)
    assert _ids(explicit, tmp_path) == _ids(base, tmp_path)


def test_a_config_written_before_an_option_existed_keeps_the_options_default(tmp_path):
    # A run's config.toml from before train.bn_batches, bn_source, seg_bn_batches,
    # model.seg_prior and eval.checkpoint (a whole config without them) is read with their
    # defaults, not with what the preset now asks for: otherwise its checkpoints' ids no
    # longer match its own config.
    easy = config.preset("easy")
    t = easy.train
    assert t.bn_batches and t.seg_bn_batches and t.bn_source != "seeded"  # the preset's
    assert easy.model.seg_prior
    old = config.to_dict(easy)
    del old["train"]["bn_batches"], old["train"]["bn_source"], old["train"]["seg_bn_batches"]
    del old["model"]["seg_prior"], old["eval"]["checkpoint"]
    path = tmp_path / "config.toml"
    path.write_text(
        config.dumps(easy)
        .replace(f"\nbn_batches = {t.bn_batches}\n", "\n")
        .replace(f"seg_bn_batches = {t.seg_bn_batches}\n", "")
        .replace(f'bn_source = "{t.bn_source}"\n', "")
        .replace(f"seg_prior = {easy.model.seg_prior}\n", "")
        .replace('checkpoint = "best"\n', "")
    )
    for cfg in (config.from_dict(old), config.load(path)):
        assert cfg.train.bn_batches == 0 and cfg.train.seg_bn_batches == 0
        assert cfg.train.bn_source == "seeded"
        assert cfg.model.seg_prior == 0.0
        assert cfg.eval.checkpoint == "best" and cfg.train.lr == easy.train.lr
    # a config naming a preset and a few fields still takes the rest from the preset
    partial = config.from_dict({"preset": "easy", "train": {"lr": 1e-3}})
    assert partial.train == dataclasses.replace(t, lr=1e-3) and partial.model.seg_prior == 0.03


def test_a_segmentation_loss_change_moves_ed_s_too(tmp_path):
    base = config.preset("ci")
    other = config.from_dict({"loss": {"name": "Ls"}}, base=base)
    assert _ids(other, tmp_path)["ed_s"] != _ids(base, tmp_path)["ed_s"]


def test_nest_inverts_flatten_and_scopes_of_names_a_settings_scopes():
    cfg = config.preset("ci")
    flat = config.flatten(config.to_dict(cfg))
    assert config.flatten(config.nest(flat)) == flat
    assert config.scopes_of("eval.icp_coarse_rel") == (config.EVAL,)
    assert config.scopes_of("eval") == () and config.scopes_of("eval.nope") == ()
