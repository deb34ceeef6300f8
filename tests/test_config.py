"""Config presets, TOML round trip, and validation that names the bad key."""

from __future__ import annotations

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
    assert config.load(path).hash() == cfg.hash()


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


def test_hash_changes_with_any_field_and_sections_select():
    a = config.preset("ci")
    b = config.from_dict({"train": {"epochs": 3}}, base=a)
    assert a.hash() != b.hash()
    assert a.hash("data") == b.hash("data")


def test_atomic_write_leaves_no_temporary_files(tmp_path):
    target = tmp_path / "out.txt"
    config.atomic_write_text(target, "hello")
    config.atomic_write_text(target, "world")
    assert target.read_text() == "world"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]
