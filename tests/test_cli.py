"""The CLI frame: --help everywhere, user errors as one line and exit status 2."""

from __future__ import annotations

import subprocess
import sys

import pytest

from rcvbench import cli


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
