"""Read PLY meshes: ASCII and binary (either endianness), vertices, normals and faces.

Every problem with the file raises :class:`~rcvbench.errors.DatasetError` naming it and
what was expected."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rcvbench.errors import DatasetError

_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Vertices (P, 3), normals (P, 3) or None, triangles (F, 3) int32 or None of a PLY.

    Reads ASCII and binary (little or big endian) PLY with any extra vertex properties
    (colours, texture coordinates) and any face properties; polygons are fan-triangulated.
    Units are whatever the file holds (BOP: millimetres).
    """
    try:
        blob = path.read_bytes()
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing (expected a PLY mesh)") from None
    end = blob.find(b"end_header")
    if not blob.startswith(b"ply") or end < 0:
        raise DatasetError(f"{path}: not a PLY file (expected 'ply' ... 'end_header')")
    body_start = blob.index(b"\n", end) + 1
    fmt, elements = _ply_header(blob[:end].decode("ascii", "replace"), path)
    try:
        if fmt == "ascii":
            data = _ply_ascii(blob[body_start:], elements)
        else:
            data = _ply_binary(blob[body_start:], elements, "<" if "little" in fmt else ">")
    except (ValueError, IndexError) as e:
        raise DatasetError(f"{path}: PLY body does not match its header ({e})") from None
    if "vertex" not in data:
        raise DatasetError(f"{path}: PLY has no vertex element (expected x, y, z)")
    v = data["vertex"]
    if not {"x", "y", "z"} <= set(v):
        raise DatasetError(f"{path}: PLY vertices lack x/y/z (have {', '.join(v)})")
    points = np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float32)
    normals = None
    if {"nx", "ny", "nz"} <= set(v):
        normals = np.stack([v["nx"], v["ny"], v["nz"]], 1).astype(np.float32)
    faces = data.get("face")
    if faces is not None and len(faces) and faces.max() >= len(points):
        raise DatasetError(f"{path}: face index {faces.max()} >= vertex count {len(points)}")
    return points, normals, faces


def _ply_header(text: str, path: Path) -> tuple[str, list[tuple[str, int, list[tuple]]]]:
    """Format and elements: [(name, count, [(prop, dtype) | (prop, count_dtype, item_dtype)])]."""
    fmt = ""
    elements: list[tuple[str, int, list[tuple]]] = []
    for line in text.splitlines():
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info", "ply"):
            continue
        try:
            if tok[0] == "format":
                fmt = tok[1]
            elif tok[0] == "element":
                elements.append((tok[1], int(tok[2]), []))
            elif tok[0] == "property" and tok[1] == "list":
                elements[-1][2].append((tok[4], _PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]]))
            elif tok[0] == "property":
                elements[-1][2].append((tok[2], _PLY_TYPES[tok[1]]))
        except (IndexError, KeyError, ValueError):
            raise DatasetError(f"{path}: bad PLY header line {line!r}") from None
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise DatasetError(f"{path}: PLY format {fmt!r} (expected ascii or binary_*_endian)")
    return fmt, elements


def _face_indices(name_props: list[tuple]) -> int:
    """Position of the vertex-index list among a face element's properties."""
    for i, p in enumerate(name_props):
        if len(p) == 3 and p[0] in ("vertex_indices", "vertex_index"):
            return i
    raise ValueError("face element has no vertex_indices list")


def _triangulate(polys: list[list[int]]) -> np.ndarray:
    tris = [(p[0], p[i], p[i + 1]) for p in polys for i in range(1, len(p) - 1)]
    return np.asarray(tris, np.int32).reshape(-1, 3)


def _ply_binary(body: bytes, elements: list, order: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    pos = 0
    for name, count, props in elements:
        if all(len(p) == 2 for p in props):  # scalar properties only: one structured read
            dt = np.dtype([(p[0], order + p[1]) for p in props])
            arr = np.frombuffer(body, dt, count, pos)
            pos += dt.itemsize * count
            out[name] = {p[0]: arr[p[0]] for p in props}
            continue
        arr, pos = _ply_binary_lists(body, pos, count, props, order)
        if name == "face":
            out[name] = arr
    return out


def _ply_binary_lists(body: bytes, pos: int, count: int, props: list, order: str):
    """An element with list properties. Fast path: every row has the first row's lengths."""
    idx = _face_indices(props)
    # Guess the row layout from the first row, read all rows at once, then verify.
    fields, p = [], pos
    for j, prop in enumerate(props):
        if len(prop) == 2:
            fields.append((f"s{j}", order + prop[1]))
            p += np.dtype(prop[1]).itemsize
        else:
            n = int(np.frombuffer(body, order + prop[1], 1, p)[0]) if count else 0
            fields += [(f"n{j}", order + prop[1]), (f"v{j}", order + prop[2], (n,))]
            p += np.dtype(prop[1]).itemsize + n * np.dtype(prop[2]).itemsize
    dt = np.dtype(fields)
    if pos + dt.itemsize * count <= len(body):
        arr = np.frombuffer(body, dt, count, pos)
        lengths = {f"n{j}": dt[f"v{j}"].shape[0] for j, pr in enumerate(props) if len(pr) == 3}
        if all((arr[k] == n).all() for k, n in lengths.items()):
            polys = arr[f"v{idx}"].astype(np.int64)
            if polys.shape[1] == 3:
                return polys.astype(np.int32), pos + dt.itemsize * count
            return _triangulate(polys.tolist()), pos + dt.itemsize * count
    # Slow path: mixed polygon sizes; walk row by row.
    rows = []
    for _ in range(count):
        for j, prop in enumerate(props):
            if len(prop) == 2:
                pos += np.dtype(prop[1]).itemsize
                continue
            n = int(np.frombuffer(body, order + prop[1], 1, pos)[0])
            pos += np.dtype(prop[1]).itemsize
            vals = np.frombuffer(body, order + prop[2], n, pos)
            pos += n * np.dtype(prop[2]).itemsize
            if j == idx:
                rows.append(vals.tolist())
    return _triangulate(rows), pos


def _ply_ascii(body: bytes, elements: list) -> dict[str, Any]:
    tokens = body.split()
    out: dict[str, Any] = {}
    pos = 0
    for name, count, props in elements:
        if all(len(p) == 2 for p in props):
            n = len(props)
            arr = np.asarray(tokens[pos : pos + n * count], np.float64).reshape(count, n)
            pos += n * count
            out[name] = {p[0]: arr[:, j] for j, p in enumerate(props)}
            continue
        idx = _face_indices(props)
        rows = []
        for _ in range(count):
            for j, prop in enumerate(props):
                if len(prop) == 2:
                    pos += 1
                    continue
                k = int(tokens[pos])
                if j == idx:
                    rows.append([int(t) for t in tokens[pos + 1 : pos + 1 + k]])
                pos += 1 + k
        if name == "face":
            out[name] = _triangulate(rows)
    return out
