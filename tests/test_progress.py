"""rcvbench.progress: a live bar on a terminal, a line per milestone in a log."""

from __future__ import annotations

import io

from rcvbench.progress import LineProgress, progress_bar


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_off_a_terminal_a_bar_prints_a_line_per_epoch_not_per_step():
    out = io.StringIO()
    bar = progress_bar(5 * 40, "obj_000001/ed_s", every=40, stream=out)  # 5 epochs of 40 steps
    assert isinstance(bar, LineProgress)
    for epoch in range(5):
        for _ in range(40):
            bar.update(1)
            bar.set_postfix(epoch=epoch, loss="0.5")
        bar.set_postfix(epoch=epoch, loss="0.5", val=f"0.{epoch}")  # after validation
    bar.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 5 and "\r" not in out.getvalue()
    assert lines[0].startswith("obj_000001/ed_s: 40/200 it (20%)")
    assert lines[0].endswith("epoch=0, loss=0.5, val=0.0")  # the epoch's validation is in
    assert lines[-1].startswith("obj_000001/ed_s: 200/200 it (100%)")


def test_without_every_a_line_per_ten_percent():
    out = io.StringIO()
    bar = progress_bar(1000, "synth", unit="frame", stream=out)
    for _ in range(1000):
        bar.update(1)
    bar.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 10 and lines[-1].startswith("synth: 1000/1000 frame (100%)")
    out = io.StringIO()
    with progress_bar(7, "eval", stream=out) as few:  # fewer units than lines: one per unit
        for _ in range(7):
            few.update(1)
    assert len(out.getvalue().splitlines()) == 7


def test_a_bar_stopped_early_still_says_where_it_stopped():
    out = io.StringIO()
    bar = progress_bar(100, "train", stream=out)
    for _ in range(3):
        bar.update(1)
    bar.close()
    bar.close()
    (line,) = out.getvalue().splitlines()  # one line, at close, even twice closed
    assert line.startswith("train: 3/100 it (3%)")


def test_disabled_bars_print_nothing_anywhere():
    for stream in (io.StringIO(), _Terminal()):
        bar = progress_bar(10, "quiet", enabled=False, stream=stream)
        for _ in range(10):
            bar.update(1)
        bar.close()
        assert stream.getvalue() == ""


def test_on_a_terminal_the_bar_is_tqdm():
    from tqdm import tqdm

    stream = _Terminal()
    bar = progress_bar(10, "live", stream=stream)
    assert isinstance(bar, tqdm)
    bar.update(10)
    bar.close()
    assert "live" in stream.getvalue()
