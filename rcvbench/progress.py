"""Progress bars that suit where they are written: a live bar on a terminal, lines in a log.

tqdm redraws its bar with a carriage return on every update; written to a file (``nox -s
demo > log``, a CI job, a Ray worker) each redraw becomes bytes of noise, tens of kB per
minute of training. :func:`progress_bar` returns a tqdm bar when the stream is a terminal
and otherwise a :class:`LineProgress` with the same ``update`` / ``set_postfix`` / ``close``
methods that prints one plain line per milestone: every ``every`` units (train: an epoch of
steps), else every 10 % of ``total``, and never per step.

Calling it::

    bar = progress_bar(total=epochs * steps, desc="obj_000001/ed_s", every=steps)
    for ...:
        bar.update(1)
        bar.set_postfix(loss=f"{loss:.4f}")
    bar.close()
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO


def progress_bar(
    total: int,
    desc: str = "",
    *,
    enabled: bool = True,
    every: int | None = None,
    unit: str = "it",
    leave: bool = True,
    stream: TextIO | None = None,
) -> Any:
    """A tqdm bar on a terminal, a :class:`LineProgress` elsewhere (None of either: disabled).

    total: units of work; every: units per printed line off a terminal (default: 10 % of
    ``total``); enabled: False gives a bar that prints nothing (``--quiet``).
    stream: where to write (default ``sys.stderr``, as tqdm).
    """
    stream = sys.stderr if stream is None else stream
    if enabled and _is_terminal(stream):
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit=unit, leave=leave, dynamic_ncols=True, file=stream)
    return LineProgress(total, desc, every=every, unit=unit, stream=stream, enabled=enabled)


def _is_terminal(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # a closed or file-like stream without isatty
        return False


class LineProgress:
    """A bar for logs: one line per milestone (every ``every`` units, default 10 %).

    A milestone's line is printed at the next ``update`` or at ``close``, so it carries the
    postfix set after the milestone was reached (train: the epoch's validation score).
    """

    def __init__(
        self,
        total: int,
        desc: str = "",
        *,
        every: int | None = None,
        unit: str = "it",
        stream: TextIO | None = None,
        enabled: bool = True,
    ) -> None:
        self.total, self.desc, self.unit = max(int(total), 0), desc, unit
        self.every = max(1, int(every) if every else -(-self.total // 10) or 1)
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.n = 0
        self.lines = 0  # lines printed so far
        self._postfix = ""
        self._pending: int | None = None  # n of a milestone whose line is not printed yet
        self._start = time.monotonic()
        self._closed = False

    def update(self, n: int = 1) -> None:
        self._flush()
        before, self.n = self.n, self.n + int(n)
        if self.n // self.every > before // self.every or (self.n >= self.total > before):
            self._pending = self.n

    def set_postfix(self, ordered_dict: dict[str, Any] | None = None, **kwargs: Any) -> None:
        items = {**(ordered_dict or {}), **kwargs}
        self._postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def set_description(self, desc: str) -> None:
        self.desc = desc

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._pending is None and self.n and self.lines == 0:
            self._pending = self.n  # a bar that never reached a milestone still says where
        self._flush()

    def _flush(self) -> None:
        if self._pending is None:
            return
        n, self._pending = self._pending, None
        if not self.enabled:
            return
        elapsed = time.monotonic() - self._start
        pct = f" ({100 * n / self.total:.0f}%)" if self.total else ""
        head = f"{self.desc}: " if self.desc else ""
        tail = f" {self._postfix}" if self._postfix else ""
        total = f"/{self.total}" if self.total else ""
        print(
            f"{head}{n}{total} {self.unit}{pct} {_clock(elapsed)}{tail}",
            file=self.stream,
            flush=True,
        )
        self.lines += 1

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _clock(seconds: float) -> str:
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


__all__ = ["progress_bar", "LineProgress"]
