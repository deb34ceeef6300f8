"""A cached sample file reads back exactly, and a bad one reads as None (never raises)."""

from __future__ import annotations

import numpy as np

from rcvbench.data import samplefile


def arrays() -> dict[str, np.ndarray]:
    g = np.random.default_rng(0)
    return {
        "points": g.random((64, 3), dtype=np.float32),
        "valid": g.random(64) > 0.5,
        "index": np.arange(7, dtype=np.int64),
        "scale": np.float32(0.25),  # 0-d
        "empty": np.zeros((0, 3), np.float32),
        "strided": np.arange(24, dtype=np.int32).reshape(4, 6)[:, ::2],  # not contiguous
    }


def test_arrays_read_back_exactly_and_writable(tmp_path):
    path = tmp_path / f"a{samplefile.SUFFIX}"
    want = arrays()
    samplefile.write(path, "key-1", want)
    got = samplefile.read(path, "key-1")
    assert list(got) == list(want)
    for name, a in want.items():
        a = np.asarray(a)
        assert got[name].dtype == a.dtype and got[name].shape == a.shape, name
        assert np.array_equal(got[name], a), name
        assert got[name].flags.writeable
    assert not list(tmp_path.glob("*.tmp"))


def test_missing_truncated_corrupt_or_foreign_files_read_as_none(tmp_path):
    path = tmp_path / f"a{samplefile.SUFFIX}"
    assert samplefile.read(path, "k") is None  # missing
    blob = samplefile.encode("k", arrays())
    assert samplefile.decode(blob, "other") is None  # another key
    for cut in (0, 5, len(samplefile.MAGIC) + 3, 40, len(blob) - 1):
        assert samplefile.decode(blob[:cut], "k") is None, cut
    for at in (0, 9, 20, len(blob) // 2, len(blob) - 1):  # one flipped byte anywhere
        bad = bytearray(blob)
        bad[at] ^= 0x01
        assert samplefile.decode(bytes(bad), "k") is None, at
    assert samplefile.decode(blob + b"\0", "k") is None  # trailing bytes
    np.save(tmp_path / "x.npy", np.zeros(3))  # another format altogether
    assert samplefile.read(tmp_path / "x.npy", "k") is None
    assert samplefile.decode(blob, "k") is not None
