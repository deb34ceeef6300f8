"""The CLI frame: --help everywhere, user errors as one line and exit status 2."""

from __future__ import annotations

import subprocess
import sys

import pytest

from rcvbench import cli
from rcvbench.config import PRESETS


def test_every_subcommand_has_help(capsys):
    names = [name for name, *_ in cli.COMMANDS]
    assert {"synth", "info"} <= set(names)
    for name in names:
        with pytest.raises(SystemExit) as done:
            cli.main([name, "--help"])
        assert done.value.code == 0
        assert "usage: rcvbench" in capsys.readouterr().out


def test_user_error_prints_one_line_and_exits_2(tmp_path, capsys):
    code = cli.main(["info", str(tmp_path / "nowhere")])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "nowhere" in err[0] and err[0].startswith("rcvbench info: error:")


def test_console_entry_point_runs():
    out = subprocess.run(
        [sys.executable, "-m", "rcvbench.cli", "--help"], capture_output=True, text=True, check=True
    )
    assert "synth" in out.stdout


def _one_error_line(capsys) -> str:
    (line,) = capsys.readouterr().err.strip().splitlines()
    return line


@pytest.fixture(scope="module")
def ci_dataset(tmp_path_factory):
    from rcvbench.config import preset
    from rcvbench.data import synth

    root = tmp_path_factory.mktemp("ds") / "dataset"
    synth.generate(root, preset("ci").synth, seed=0, progress=False)
    return root


def test_eval_names_a_missing_run_directory_as_such(tmp_path, capsys):
    assert cli.main(["eval", str(tmp_path / "nonexistent")]) == 2
    line = _one_error_line(capsys)
    assert f"{tmp_path / 'nonexistent'}: no such run directory" in line
    assert "config" not in line
    assert cli.main(["eval", str(tmp_path)]) == 2  # a folder, but no run in it
    assert f"{tmp_path}: not a run directory (no config.toml" in _one_error_line(capsys)


def test_an_unknown_preset_is_blamed_on_the_option_not_the_file(tmp_path, capsys):
    config = tmp_path / "run.toml"
    config.write_text('preset = "ci"\n')
    for argv in (["--preset", "bogus"], ["--config", str(config), "--preset", "bogus"]):
        assert cli.main(["train", *argv, "--out", str(tmp_path / "run")]) == 2
        assert _one_error_line(capsys) == (
            f"rcvbench train: error: train: --preset 'bogus' is not one of {', '.join(PRESETS)}"
        )
    assert not (tmp_path / "run").exists()


def test_a_negative_demo_thread_count_is_refused_before_any_work(tmp_path, capsys):
    out = tmp_path / "demo"
    assert cli.main(["demo", "--preset", "ci", "--threads", "-1", "--out", str(out)]) == 2
    assert _one_error_line(capsys) == (
        "rcvbench demo: error: --threads: train.threads = -1 must be >= 0"
    )
    assert not out.exists()


def test_an_unknown_demo_precision_is_refused_before_any_work(tmp_path, capsys):
    out = tmp_path / "demo"
    argv = ["demo", "--preset", "ci", "--seg-precision", "half", "--out", str(out)]
    assert cli.main(argv) == 2
    assert _one_error_line(capsys) == (
        "rcvbench demo: error: --seg-precision: model.seg_precision = 'half' is not one of "
        "float32, bfloat16"
    )
    assert not out.exists()


def test_synth_split_sizes_come_from_the_options(tmp_path, capsys):
    out = tmp_path / "ds"
    argv = ["synth", "--preset", "ci", "--out", str(out), "--quiet", "--train-scenes", "0"]
    assert cli.main([*argv, "--test-scenes", "3", "--test-frames", "1"]) == 0
    assert sorted(p.name for p in (out / "test").iterdir()) == ["000000", "000001", "000002"]
    assert not (out / "train").exists() or not any((out / "train").iterdir())
    capsys.readouterr()
    assert cli.main([*argv, "--test-scenes", "0"]) == 2
    assert _one_error_line(capsys) == (
        "rcvbench synth: error: --test-scenes: expected a count >= 1, got 0"
    )


def test_a_refused_training_leaves_no_config_behind(tmp_path, capsys):
    config = tmp_path / "run.toml"
    config.write_text(f'preset = "ci"\n[data]\nroot = "{tmp_path / "no_dataset"}"\n')
    out = tmp_path / "runs" / "x"
    assert cli.main(["train", "--config", str(config), "--out", str(out), "--quiet"]) == 2
    assert "no such dataset folder" in _one_error_line(capsys)
    assert not out.exists()  # neither config.toml nor the folder it was written into
    out.mkdir(parents=True)
    (out / "notes.txt").write_text("mine")  # a folder the user made: only ours is removed
    assert cli.main(["train", "--config", str(config), "--out", str(out), "--quiet"]) == 2
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


def test_info_finds_a_truncated_png_as_training_would(ci_dataset, tmp_path, capsys):
    import shutil

    assert cli.main(["info", str(ci_dataset)]) == 0
    assert "depth and mask PNGs, each complete" in capsys.readouterr().out
    root = tmp_path / "dataset"
    shutil.copytree(ci_dataset, root)
    mask = sorted(root.glob("train/*/mask_visib/*.png"))[3]
    mask.write_bytes(mask.read_bytes()[:-40])  # a copy cut short
    assert cli.main(["info", str(root)]) == 2
    line = _one_error_line(capsys)
    assert line.startswith(f"rcvbench info: error: {mask}: truncated PNG")
    assert "1 of the" in line


def test_an_axis_error_names_the_key_once(tmp_path, capsys):
    matrix = tmp_path / "m.toml"
    matrix.write_text('preset = "ci"\n[axes]\n"model.backend" = ["pointnet2", "bogus"]\n')
    assert cli.main(["ablate", str(matrix), "--list"]) == 2
    line = _one_error_line(capsys)
    assert line == (
        f"rcvbench ablate: error: {matrix}: axes.model.backend = 'bogus' is not one of "
        "pointnet2, point_transformer, dgcnn, subdivnet, lppf, lfpfh"
    )
    matrix.write_text('preset = "ci"\nmetrics = ["score_adds_auc"]\n[axes]\n"seed" = [0]\n')
    assert cli.main(["ablate", str(matrix), "--list"]) == 2
    assert "'score_adds_auc' is now called 'score_auc_adds'" in _one_error_line(capsys)


def test_sigterm_ends_a_command_like_an_interrupt(tmp_path):
    """A terminated command unwinds (files being written are finished or removed) and exits
    143; a hung viewer or training killed by `timeout` leaves no temporary behind."""
    code = (
        "import os, signal, sys\n"
        "from rcvbench import cli\n"
        "def run(args):\n"
        "    try:\n"
        "        os.kill(os.getpid(), signal.SIGTERM)\n"
        "    finally:\n"
        "        print('unwound', flush=True)\n"
        "cli.COMMANDS[0] = (cli.COMMANDS[0][0], '', cli.COMMANDS[0][2], run)\n"
        "sys.exit(cli.main([cli.COMMANDS[0][0], '--out', 'x']))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 143, proc.stderr
    assert proc.stdout.strip() == "unwound"
    assert proc.stderr.strip().endswith(": terminated")
