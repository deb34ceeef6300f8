"""`rcvbench backends`: one row per backend with our parameters beside the paper's."""

from __future__ import annotations

import re

import pytest

from rcvbench.backends import PAPER_PARAMS, REGISTRY, build_backend, count_parameters
from rcvbench.cli import main


def test_table_lists_all_six_backends_with_their_parameter_counts(capsys):
    assert main(["backends", "--size", "ci", "--n-points", "512", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    rows = {}
    for line in out.splitlines():
        m = re.match(r"^(\w+)\s+([\d,]+)\s+([\d.]+)M\s+([\d.]+)\s+([\d.]+)$", line)
        if m:
            rows[m.group(1)] = m.groups()[1:]
    assert sorted(rows) == sorted(REGISTRY)
    for name, (params, paper, _ratio, ms) in rows.items():
        expected = count_parameters(build_backend(name, 0, 4, "ci"))
        assert int(params.replace(",", "")) == expected, name
        assert float(paper) == pytest.approx(PAPER_PARAMS[name] / 1e6, abs=0.05)
        assert float(ms) > 0
    assert "N = 512" in out


def test_backend_filter_gives_one_row(capsys):
    args = ["backends", "--size", "ci", "--n-points", "64", "--repeats", "1"]
    assert main([*args, "--backend", "lppf"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("l")]
    assert [ln.split()[0] for ln in lines] == ["lppf"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--size", "huge"], "--size"),
        (["--n-points", "0"], "--n-points"),
        (["--repeats", "0"], "--repeats"),
        (["--threads", "0"], "--threads"),
        (["--backend", "pointnet3"], "--backend"),
        (["--size", "standard"], "standard"),
    ],
)
def test_bad_options_exit_2_naming_the_option(capsys, argv, message):
    assert main(["backends", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
