"""Atomic file writes: a temporary file beside the target, renamed into place, so a reader
never sees half a result and a killed writer leaves the old file whole."""

from __future__ import annotations

import os
import secrets
from pathlib import Path

from rcvbench.errors import InputError


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to a temporary file beside ``path`` and rename it into place."""
    atomic_write_bytes(path, text.encode())


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path`` and rename it into place.

    The file gets the permissions a plain ``open(path, "wb")`` would (0666 minus the umask;
    ``tempfile.mkstemp`` would make every output 0600). A ``path`` that is a directory is
    refused with an InputError naming it.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a directory (expected a file path to write)")
    path.parent.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):  # a random name beside the target, created exclusively
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:
            fd = os.open(tmp, flags, 0o666)  # the umask applies, as for any new file
            break
        except FileExistsError:
            continue
    else:
        raise FileExistsError(f"{path.parent}: no free temporary name for {path.name}")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
