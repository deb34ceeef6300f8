"""Atomic writes: the target is replaced whole and no temporary file is left behind."""

from __future__ import annotations

from rcvbench.atomic import atomic_write_text


def test_atomic_write_leaves_no_temporary_files(tmp_path):
    target = tmp_path / "out.txt"
    atomic_write_text(target, "hello")
    atomic_write_text(target, "world")
    assert target.read_text() == "world"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]
