"""BOP challenge CSV: exact text format and round trip."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from rcvbench import export
from rcvbench.errors import InputError


def test_exact_text_format(tmp_path):
    path = tmp_path / "res_lmo-test.csv"
    rows = [
        {
            "scene_id": 2,
            "im_id": 15,
            "obj_id": 5,
            "score": 0.75,
            "R": np.eye(3),
            "t": np.array([0.125, -0.25, 0.5]),
            "time": 0.5,
        },
        {
            "scene_id": 2,
            "im_id": 16,
            "obj_id": 5,
            "score": 1.0,
            "R": np.eye(3).ravel(),
            "t": [0.0, 0.0, 1.0],
        },  # no time: -1, as bop_toolkit writes it
    ]
    export.write_bop_csv(rows, path)
    assert path.read_text() == (
        "scene_id,im_id,obj_id,score,R,t,time\n"
        "2,15,5,0.75,1.0 0.0 0.0 0.0 1.0 0.0 0.0 0.0 1.0,125.0 -250.0 500.0,0.5\n"
        "2,16,5,1.0,1.0 0.0 0.0 0.0 1.0 0.0 0.0 0.0 1.0,0.0 0.0 1000.0,-1.0\n"
    )


def test_rotation_is_row_major(tmp_path):
    R = np.arange(9.0).reshape(3, 3)
    export.write_bop_csv(
        [dict(scene_id=0, im_id=0, obj_id=1, score=1.0, R=R, t=np.zeros(3), time=0.0)],
        tmp_path / "r.csv",
    )
    line = (tmp_path / "r.csv").read_text().splitlines()[1]
    assert line.split(",")[4] == "0.0 1.0 2.0 3.0 4.0 5.0 6.0 7.0 8.0"


@dataclass
class _Estimate:
    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: torch.Tensor
    t: torch.Tensor
    time: float


def test_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    rows = []
    for n in range(5):
        R = Rotation.random(random_state=rng).as_matrix().astype(np.float32)
        t = rng.normal(0, 0.2, 3).astype(np.float32) + np.float32([0, 0, 0.8])
        rows.append(
            _Estimate(
                n // 2, n, 1 + n % 3, float(rng.random()), torch.tensor(R), torch.tensor(t), 0.031
            )
        )
    path = tmp_path / "out" / "res.csv"  # parent directories are created
    export.write_bop_csv(rows, path)
    back = export.read_bop_csv(path)
    assert len(back) == len(rows)
    for row, got in zip(rows, back):
        assert (got["scene_id"], got["im_id"], got["obj_id"]) == (
            row.scene_id,
            row.im_id,
            row.obj_id,
        )
        assert got["score"] == row.score and got["time"] == row.time
        np.testing.assert_array_equal(got["R"], row.R.double().numpy())  # repr round-trips
        np.testing.assert_allclose(got["t"], row.t.double().numpy(), rtol=1e-14, atol=0)
    assert not list(path.parent.glob(".*.tmp"))  # atomic write leaves no temporary


def test_bad_rows_and_files_raise(tmp_path):
    good = dict(scene_id=0, im_id=0, obj_id=1, score=1.0, R=np.eye(3), t=np.zeros(3))
    with pytest.raises(InputError, match="obj_id"):
        export.write_bop_csv([{k: v for k, v in good.items() if k != "obj_id"}], tmp_path / "a")
    with pytest.raises(InputError, match=r"rows\[0\].R"):
        export.write_bop_csv([{**good, "R": np.eye(2)}], tmp_path / "a")
    with pytest.raises(InputError, match="NaN"):
        export.write_bop_csv([{**good, "t": [0.0, float("nan"), 0.0]}], tmp_path / "a")
    with pytest.raises(InputError, match="int >= 0"):
        export.write_bop_csv([{**good, "im_id": 1.5}], tmp_path / "a")
    assert not (tmp_path / "a").exists()
    bad = tmp_path / "bad.csv"
    bad.write_text("scene_id,im_id,obj_id,score,R,t,time\n1,2,3,0.5,1 0 0,0 0 0\n")
    with pytest.raises(InputError, match="bad.csv:2"):
        export.read_bop_csv(bad)
    bad.write_text("scene,im\n")
    with pytest.raises(InputError, match="header"):
        export.read_bop_csv(bad)
    with pytest.raises(InputError, match="no such"):
        export.read_bop_csv(tmp_path / "missing.csv")


def test_rows_of_one_image_must_share_its_time(tmp_path):
    est = dict(scene_id=1, im_id=4, score=1.0, R=np.eye(3), t=np.zeros(3))
    same = [{**est, "obj_id": 1, "time": 0.3}, {**est, "obj_id": 2, "time": 0.3}]
    export.write_bop_csv([*same, {**est, "im_id": 5, "obj_id": 1, "time": 0.1}], tmp_path / "a")
    assert [r["time"] for r in export.read_bop_csv(tmp_path / "a")] == [0.3, 0.3, 0.1]
    differ = [{**est, "obj_id": 1, "time": 0.3}, {**est, "obj_id": 2, "time": 0.2}]
    with pytest.raises(InputError, match=r"rows\[1\].*scene 1 image 4.*one time per image"):
        export.write_bop_csv(differ, tmp_path / "b")
    assert not (tmp_path / "b").exists()


def test_written_files_honour_the_umask(tmp_path):
    import os

    old = os.umask(0o022)
    try:
        export.write_bop_csv([], tmp_path / "shared.csv")
        os.umask(0o077)
        export.write_bop_csv([], tmp_path / "private.csv")
    finally:
        os.umask(old)
    assert (tmp_path / "shared.csv").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "private.csv").stat().st_mode & 0o777 == 0o600


def test_writing_onto_a_directory_names_it(tmp_path):
    with pytest.raises(InputError, match=f"{tmp_path}: is a directory"):
        export.write_bop_csv([], tmp_path)
    assert not list(tmp_path.iterdir())
