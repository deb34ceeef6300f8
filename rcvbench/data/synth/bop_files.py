"""BOP's file formats as synth writes them: greyscale PNGs, BOP-style JSON, binary PLY models
and models_info.json (bytes that depend only on the content: no timestamps)."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from rcvbench.data.synth.objects import SynthObject


def png_bytes(image: np.ndarray) -> bytes:
    """A greyscale PNG of ``image`` (H, W) uint8 or uint16: "Sub" filter, zlib level 1.

    Written here rather than by Pillow because it is about twice as fast, which matters at
    11 PNGs a frame; the bytes depend only on the pixels (no timestamps), and any PNG
    reader (Pillow, imageio, OpenCV) reads them back exactly.
    """
    h, w = image.shape
    bits = 16 if image.dtype == np.uint16 else 8
    raw = image.astype(">u2" if bits == 16 else np.uint8).view(np.uint8).reshape(h, -1)
    bpp = bits // 8
    rows = np.empty((h, raw.shape[1] + 1), np.uint8)
    rows[:, 0] = 1  # filter type Sub: each byte minus the byte one pixel to its left
    rows[:, 1 : 1 + bpp] = raw[:, :bpp]
    np.subtract(raw[:, bpp:], raw[:, :-bpp], out=rows[:, 1 + bpp :])

    def chunk(kind: bytes, body: bytes) -> bytes:
        return (
            struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
        )

    header = struct.pack(">IIBBBBB", w, h, bits, 0, 0, 0, 0)  # greyscale, no interlace
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(rows.tobytes(), 1))
        + chunk(b"IEND", b"")
    )


def _write(path: Path, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)


def json_text(d: dict[str, Any]) -> str:
    """BOP-style JSON: one top-level key per line, keys sorted (numerically if ints)."""
    keys = sorted(d, key=lambda k: (0, int(k)) if str(k).isdigit() else (1, str(k)))
    body = ",\n".join(f"  {json.dumps(str(k))}: {json.dumps(d[k], sort_keys=True)}" for k in keys)
    return "{\n" + body + "\n}\n"


def _floats(a: np.ndarray, digits: int) -> list[float]:
    return [round(float(x), digits) for x in np.asarray(a).reshape(-1)]


def ply_bytes(vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray, comment: str) -> bytes:
    """A binary little-endian PLY: float x y z nx ny nz, uchar-int vertex_indices lists."""
    head = (
        "ply\nformat binary_little_endian 1.0\n"
        f"comment {comment}\n"
        f"element vertex {len(vertices)}\n"
        + "".join(f"property float {p}\n" for p in ("x", "y", "z", "nx", "ny", "nz"))
        + f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    v = np.concatenate([vertices, normals], 1).astype("<f4")
    f = np.zeros(len(faces), np.dtype([("n", "u1"), ("i", "<i4", 3)]))
    f["n"], f["i"] = 3, faces
    return head.encode() + v.tobytes() + f.tobytes()


def models_info(objects: list[SynthObject]) -> dict[str, dict[str, Any]]:
    """models_info.json content: diameter, min_*, size_* (mm), symmetries as BOP writes them."""
    out = {}
    for o in objects:
        lo, hi = o.vertices.min(0).astype(float), o.vertices.max(0).astype(float)
        d: dict[str, Any] = {"diameter": round(o.diameter, 6)}
        for i, a in enumerate("xyz"):
            d[f"min_{a}"] = round(lo[i], 6)
            d[f"size_{a}"] = round(hi[i] - lo[i], 6)
        if o.symmetries_discrete:
            d["symmetries_discrete"] = o.symmetries_discrete
        if o.symmetries_continuous:
            d["symmetries_continuous"] = o.symmetries_continuous
        out[str(o.obj_id)] = d
    return out
