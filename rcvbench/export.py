"""Estimated poses in the BOP challenge CSV format, so bop_toolkit can score our results.

One header line ``scene_id,im_id,obj_id,score,R,t,time``, then one line per estimate:
R as 9 space-separated values in row-major order, t as 3 space-separated values in
millimetres (BOP's unit; rcvbench works in metres), time in seconds (-1 if unknown). BOP's
time is per image: every estimate of one (scene_id, im_id) must carry the same time (the
image's total), and :func:`write_bop_csv` refuses rows that do not.
Numbers are written as Python's shortest round-trip ``repr`` of float64, as bop_toolkit's
``save_bop_results`` does.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from rcvbench.atomic import atomic_write_text
from rcvbench.errors import InputError

HEADER = "scene_id,im_id,obj_id,score,R,t,time"
_FIELDS = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")


def _get(row: Any, key: str, n: int):
    if isinstance(row, dict):
        if key not in row:
            if key == "time":
                return -1.0
            raise InputError(f"rows[{n}]: missing field {key!r} (expected {', '.join(_FIELDS)})")
        return row[key]
    if not hasattr(row, key):
        if key == "time":
            return -1.0
        raise InputError(f"rows[{n}]: missing attribute {key!r} (expected {', '.join(_FIELDS)})")
    return getattr(row, key)


def _array(x, shape: tuple[int, ...], what: str) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    a = np.asarray(x, dtype=np.float64)
    if a.size != math.prod(shape):
        raise InputError(f"{what}: expected {math.prod(shape)} values {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(f"{what}: contains NaN or infinite values")
    return a.reshape(shape)


def _line(row: Any, n: int) -> str:
    ids = []
    for key in ("scene_id", "im_id", "obj_id"):
        v = _get(row, key, n)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise InputError(f"rows[{n}].{key}: {v!r} must be an int >= 0")
        ids.append(str(int(v)))
    score, time = float(_get(row, "score", n)), float(_get(row, "time", n))
    if not (math.isfinite(score) and math.isfinite(time)):
        raise InputError(f"rows[{n}]: score {score!r} and time {time!r} must be finite")
    R = _array(_get(row, "R", n), (3, 3), f"rows[{n}].R")
    t_mm = _array(_get(row, "t", n), (3,), f"rows[{n}].t") * 1000.0
    r_text = " ".join(repr(float(v)) for v in R.reshape(-1))
    t_text = " ".join(repr(float(v)) for v in t_mm)
    return ",".join([*ids, repr(score), r_text, t_text, repr(time)])


def write_bop_csv(rows: Iterable[Any], path: str | os.PathLike[str]) -> None:
    """Write pose estimates as a BOP challenge CSV, atomically.

    rows: dicts or objects with scene_id, im_id, obj_id (int), score (float),
        R (3, 3) model-to-camera, t (3,) metres, time (seconds; optional, -1 if absent).
        time is the image's: the same on every row of one (scene_id, im_id).
    Raises InputError for a malformed row or an image whose rows differ in time.
    """
    rows = list(rows)
    lines = [HEADER] + [_line(row, n) for n, row in enumerate(rows)]
    check_image_times(rows)
    atomic_write_text(path, "\n".join(lines) + "\n")


def check_image_times(rows: Iterable[Any]) -> None:
    """InputError unless every image's rows carry one time (BOP: the image's total)."""
    seen: dict[tuple[int, int], tuple[int, float]] = {}
    for n, row in enumerate(rows):
        key = (int(_get(row, "scene_id", n)), int(_get(row, "im_id", n)))
        time = float(_get(row, "time", n))
        first = seen.setdefault(key, (n, time))
        if first[1] != time:
            raise InputError(
                f"rows[{n}]: time {time!r} differs from rows[{first[0]}]'s {first[1]!r} for "
                f"scene {key[0]} image {key[1]} (BOP expects one time per image: its total)"
            )


def read_bop_csv(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Read a BOP challenge CSV: list of dicts with scene_id, im_id, obj_id (int), score,
    R (3, 3) float64, t (3,) float64 metres, time (float)."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(f"{path}: no such BOP results file") from None
    lines = text.splitlines()
    if not lines or lines[0].strip() != HEADER:
        raise InputError(f"{path}: line 1 must be the header {HEADER!r}")
    out = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != 7:
            raise InputError(f"{path}:{n}: expected 7 comma-separated fields, got {len(cells)}")
        try:
            R = np.array([float(v) for v in cells[4].split()], dtype=np.float64)
            t = np.array([float(v) for v in cells[5].split()], dtype=np.float64)
            row = {
                "scene_id": int(cells[0]),
                "im_id": int(cells[1]),
                "obj_id": int(cells[2]),
                "score": float(cells[3]),
                "R": R.reshape(3, 3),
                "t": t.reshape(3) / 1000.0,
                "time": float(cells[6]),
            }
        except ValueError as e:
            raise InputError(f"{path}:{n}: malformed field ({e})") from None
        out.append(row)
    return out


__all__ = ["write_bop_csv", "read_bop_csv", "check_image_times", "HEADER"]
