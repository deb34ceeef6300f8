"""One cached sample on disk: named arrays in one flat file that reads back in one pass.

Training reads a cached sample for every draw (ED_M: 16 a step, thousands of steps), so
the format is what a read costs. ``np.savez`` made each array a zip member with its own
header, parsed by ``ast`` on every load: 2.5 ms a sample (N = 4096, 21 arrays), more than
half of an easy-preset ED_M step. Here a read is one ``read``, a CRC and slicing:

    SUFFIX file = MAGIC (8 bytes) | header length (u32 LE) | CRC-32 of the rest (u32 LE)
                  | header (JSON: key, [name, dtype, shape] per array) | the arrays' bytes

in header order, each in C order. :func:`read` returns None for a missing, truncated or
corrupt file, another key, or other fields (the caller rebuilds); it never raises for one.
"""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import numpy as np

from rcvbench.atomic import atomic_write_bytes

SUFFIX = ".sample"
MAGIC = b"RCVSMP1\n"
_PREFIX = struct.Struct("<II")  # header length, CRC-32 of header + arrays


def encode(key: str, arrays: dict[str, np.ndarray]) -> bytes:
    """The file's bytes for ``arrays`` under ``key``."""
    arrays = {name: np.asarray(a) for name, a in arrays.items()}  # tobytes: C order
    fields = [[name, a.dtype.str, list(a.shape)] for name, a in arrays.items()]
    header = json.dumps({"key": key, "fields": fields}).encode()
    body = header + b"".join(a.tobytes() for a in arrays.values())
    return MAGIC + _PREFIX.pack(len(header), zlib.crc32(body)) + body


def write(path: Path, key: str, arrays: dict[str, np.ndarray]) -> None:
    """Atomically write ``arrays`` under ``key`` to ``path`` (a temporary file, renamed)."""
    atomic_write_bytes(path, encode(key, arrays))


def decode(blob: bytes | bytearray, key: str) -> dict[str, np.ndarray] | None:
    """The arrays of a file's bytes (writable copies), or None if they are not a good file
    written under ``key``."""
    start = len(MAGIC) + _PREFIX.size
    if len(blob) < start or blob[: len(MAGIC)] != MAGIC:
        return None
    n_header, crc = _PREFIX.unpack_from(blob, len(MAGIC))
    body = memoryview(blob)[start:]
    if n_header > len(body) or zlib.crc32(body) != crc:
        return None
    try:
        header = json.loads(bytes(body[:n_header]))
        if header["key"] != key:
            return None
        out, offset = {}, n_header
        for name, dtype, shape in header["fields"]:
            dt = np.dtype(dtype)
            count = int(np.prod(shape, dtype=np.int64))
            a = np.frombuffer(body, dtype=dt, count=count, offset=offset)
            out[name] = a.reshape(shape).copy()
            offset += count * dt.itemsize
    except (ValueError, KeyError, TypeError):  # a header that checks out but is not ours
        return None
    return out if offset == len(body) else None


def read(path: Path, key: str) -> dict[str, np.ndarray] | None:
    """The arrays in ``path`` if it is a good file written under ``key``, else None."""
    try:
        blob = path.read_bytes()
    except OSError:
        return None
    return decode(blob, key)
