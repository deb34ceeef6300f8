"""data.bop: reading a hand-written BOP dataset, PLY variants, and every bad input.

The dataset here is written by hand (not by data.synth) so the reader is checked against
files whose every value the test chose; the synth -> reader round trip is in test_synth.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from PIL import Image

from rcvbench.cli import main
from rcvbench.data.bop import BopDataset, format_info
from rcvbench.data.ply import read_ply
from rcvbench.errors import DatasetError

H, W = 48, 64
K_ROW_MAJOR = [500.0, 0.0, 32.0, 0.0, 510.0, 24.0, 0.0, 0.0, 1.0]
# A rotation that is not symmetric, so a column-major mix-up would show.
R_ROW_MAJOR = [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
FLIP_Z = [-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 20.0, 0, 0, 0, 1]  # 180 deg about z, 20 mm shift


def _write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def _write_png(path: Path, arr: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(arr).save(path)


def write_tiny_bop(root: Path) -> None:
    """Two objects, one test scene of two images; image 1 holds an invisible instance.

    Image 0: obj 1 (visible, left block) and obj 2 (visible, right block).
    Image 1: obj 1 (visible) and obj 2 (px_count_visib 0).  depth_scale 0.1 (as YCB-V).
    """
    box = o3d.geometry.TriangleMesh.create_box(100.0, 60.0, 40.0)  # mm
    box.compute_vertex_normals()
    (root / "models").mkdir(parents=True)
    o3d.io.write_triangle_mesh(str(root / "models/obj_000001.ply"), box, write_ascii=False)
    can = o3d.geometry.TriangleMesh.create_cylinder(radius=30.0, height=80.0, resolution=16)
    can.compute_vertex_normals()
    o3d.io.write_triangle_mesh(str(root / "models/obj_000002.ply"), can, write_ascii=True)
    info = {
        "1": {
            "diameter": 123.3,
            "min_x": 0,
            "min_y": 0,
            "min_z": 0,
            "size_x": 100,
            "size_y": 60,
            "size_z": 40,
        },
        "2": {
            "diameter": 100.0,
            "min_x": -30,
            "min_y": -30,
            "min_z": -40,
            "size_x": 60,
            "size_y": 60,
            "size_z": 80,
            "symmetries_discrete": [FLIP_Z],
            "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}],
        },
    }
    _write_json(root / "models/models_info.json", info)
    scene = root / "test/000000"
    cam = {str(i): {"cam_K": K_ROW_MAJOR, "depth_scale": 0.1} for i in range(2)}
    _write_json(scene / "scene_camera.json", cam)
    gt = {
        str(i): [
            {"cam_R_m2c": R_ROW_MAJOR, "cam_t_m2c": [10.0, -20.0, 700.0], "obj_id": 1},
            {"cam_R_m2c": R_ROW_MAJOR, "cam_t_m2c": [50.0, 0.0, 800.0], "obj_id": 2},
        ]
        for i in range(2)
    }
    _write_json(scene / "scene_gt.json", gt)
    left = {
        "bbox_obj": [0, 0, 20, 48],
        "bbox_visib": [0, 0, 20, 48],
        "px_count_all": 960,
        "px_count_valid": 960,
        "px_count_visib": 960,
        "visib_fract": 1.0,
    }
    right = {
        "bbox_obj": [40, 0, 24, 48],
        "bbox_visib": [40, 0, 24, 48],
        "px_count_all": 1152,
        "px_count_valid": 1152,
        "px_count_visib": 1152,
        "visib_fract": 1.0,
    }
    hidden = {
        "bbox_obj": [40, 0, 24, 48],
        "bbox_visib": [-1, -1, -1, -1],
        "px_count_all": 1152,
        "px_count_valid": 0,
        "px_count_visib": 0,
        "visib_fract": 0.0,
    }
    _write_json(scene / "scene_gt_info.json", {"0": [left, right], "1": [left, hidden]})
    for im in range(2):
        depth = np.full((H, W), 9000, np.uint16)  # 900 mm background
        depth[:, :20] = 7000  # 700.0 mm
        if im == 0:
            depth[:, 40:] = 8000
        depth[0, 0] = 0  # a dropout
        _write_png(scene / f"depth/{im:06d}.png", depth)
        m = np.zeros((H, W), np.uint8)
        m[:, :20] = 255
        _write_png(scene / f"mask_visib/{im:06d}_000000.png", m)
        m = np.zeros((H, W), np.uint8)
        if im == 0:
            m[:, 40:] = 255
        _write_png(scene / f"mask_visib/{im:06d}_000001.png", m)
    _write_json(
        root / "test_targets_bop19.json",
        [{"im_id": 1, "inst_count": 1, "obj_id": 1, "scene_id": 0}],
    )


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("tiny") / "ds"
    write_tiny_bop(root)
    return root


@pytest.fixture
def broken(tiny_root, tmp_path) -> Path:
    """A private copy of the tiny dataset that a test may damage."""
    dst = tmp_path / "ds"
    shutil.copytree(tiny_root, dst)
    return dst


# --- reading ---------------------------------------------------------------------------------


def test_objects_models_and_symmetries_in_metres(tiny_root):
    ds = BopDataset(tiny_root)
    assert ds.object_ids() == [1, 2]
    m = ds.model(1)
    assert m.points.dtype == np.float32 and m.points.shape[1] == 3
    np.testing.assert_allclose(m.points.max(0), [0.1, 0.06, 0.04], atol=1e-6)
    assert m.faces is not None and m.faces.shape == (12, 3) and m.normals is not None
    assert m.diameter == pytest.approx(0.1233)
    np.testing.assert_allclose(m.extent, [0.1, 0.06, 0.04], atol=1e-7)
    assert not m.is_symmetric
    can = ds.model(2)
    assert can.is_symmetric and ds.model(2) is can  # cached
    np.testing.assert_allclose(can.min_corner, [-0.03, -0.03, -0.04], atol=1e-7)
    T = can.symmetry.discrete[0]
    np.testing.assert_allclose(T[:3, :3], np.diag([-1, -1, 1]))
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.0, 0.02], atol=1e-7)  # mm -> m
    axis, offset = can.symmetry.continuous[0]
    np.testing.assert_allclose(axis, [0, 0, 1])
    np.testing.assert_allclose(offset, [0, 0, 0])


def test_frame_decodes_depth_scale_intrinsics_and_row_major_pose(tiny_root):
    ds = BopDataset(tiny_root)
    assert ds.splits() == ["test"] and ds.scenes("test") == [0]
    f = ds.frame("test", 0, 0)
    assert f.key == (0, 0) and f.depth.dtype == np.float32 and f.depth.shape == (H, W)
    assert f.depth[5, 5] == pytest.approx(0.7) and f.depth[5, 30] == pytest.approx(0.9)
    assert f.depth[0, 0] == 0.0
    np.testing.assert_array_equal(f.K, np.array(K_ROW_MAJOR, np.float32).reshape(3, 3))
    inst = f.instances[0]
    np.testing.assert_array_equal(inst.R, np.array(R_ROW_MAJOR, np.float32).reshape(3, 3))
    np.testing.assert_allclose(inst.t, [0.01, -0.02, 0.7], atol=1e-7)
    assert inst.bbox_visib == (0, 0, 20, 48) and inst.px_count_visib == 960
    mask = ds.load_mask(inst)
    assert mask.dtype == bool and mask.sum() == 960 and mask[:, :20].all()


def test_frame_keys_filter_by_object_visibility_and_targets(tiny_root):
    ds = BopDataset(tiny_root)
    assert ds.frame_keys("test") == [(0, 0), (0, 1)]
    assert ds.frame_keys("test", obj_ids=[2]) == [(0, 0)]  # invisible in image 1
    assert ds.frame_keys("test", obj_ids=2) == [(0, 0)]
    assert ds.frame_keys("test", obj_ids=[1], min_visib_fract=1.0) == [(0, 0), (0, 1)]
    assert ds.frame_keys("test", targets_only=True) == [(0, 1)]
    assert ds.frame_keys("test", obj_ids=[2], targets_only=True) == []
    assert [f.key for f in ds.frames("test", obj_ids=[2])] == [(0, 0)]


def test_invisible_instance_is_skipped_and_counted(tiny_root):
    ds = BopDataset(tiny_root)
    pairs = [(f.key, i.obj_id) for f, i in ds.instances("test")]
    assert pairs == [((0, 0), 1), ((0, 0), 2), ((0, 1), 1)]
    assert ds.skipped == {"not_visible": 1}
    list(ds.instances("test", obj_ids=[1], min_visib_fract=1.0))
    assert ds.skipped["not_visible"] == 1  # obj 2 is not asked for: not counted
    assert list(ds.instances("test", obj_ids=[2], min_visib_fract=1.01)) == []
    assert ds.skipped["below_min_visib_fract"] == 1


def test_info_counts_and_visibility(tiny_root):
    info = BopDataset(tiny_root).info()
    assert [o["symmetric"] for o in info["objects"]] == [False, True]
    assert info["objects"][1]["symmetry"] == "discrete+continuous"
    s = info["splits"]["test"]
    assert (s["scenes"], s["frames"], s["instances"], s["invisible"]) == (1, 2, 4, 1)
    assert s["visib_fract"]["min"] == 0.0 and s["visib_fract"]["mean"] == pytest.approx(0.75)
    assert info["test_targets"] == 1
    text = format_info(info)
    assert "test" in text and "discrete+continuous" in text


def test_cli_info_prints_table_and_exits_2_on_bad_root(tiny_root, tmp_path, capsys):
    assert main(["info", str(tiny_root)]) == 0
    out = capsys.readouterr().out
    assert "objects" in out and "test" in out
    assert main(["info", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nowhere" in err[0]


# --- PLY variants ------------------------------------------------------------------------------


def _ply_header(fmt: str, n_v: int, n_f: int, vprops: list[str], fprops: list[str]) -> bytes:
    lines = ["ply", f"format {fmt} 1.0", "comment TextureFile obj.png", f"element vertex {n_v}"]
    lines += [f"property {p}" for p in vprops] + [f"element face {n_f}"]
    lines += [f"property {p}" for p in fprops] + ["end_header"]
    return ("\n".join(lines) + "\n").encode()


def test_ply_with_texture_coords_colours_and_quads_binary_and_ascii(tmp_path):
    # A unit square as one quad with per-face texcoords, vertices with uv and colours,
    # like YCB-V / LM models; the quad is fan-triangulated.
    xyz = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    vprops = [
        "float x",
        "float y",
        "float z",
        "float nx",
        "float ny",
        "float nz",
        "float texture_u",
        "float texture_v",
        "uchar red",
        "uchar green",
        "uchar blue",
    ]
    fprops = ["list uchar int vertex_indices", "list uchar float texcoord"]
    vdt = np.dtype([("xyz", "<f4", 3), ("n", "<f4", 3), ("uv", "<f4", 2), ("rgb", "u1", 3)])
    v = np.zeros(4, vdt)
    v["xyz"], v["n"] = xyz, [0, 0, 1]
    fdt = np.dtype([("n", "u1"), ("i", "<i4", 4), ("m", "u1"), ("uv", "<f4", 8)])
    f = np.zeros(1, fdt)
    f["n"], f["i"], f["m"] = 4, [0, 1, 2, 3], 8
    path = tmp_path / "bin.ply"
    path.write_bytes(
        _ply_header("binary_little_endian", 4, 1, vprops, fprops) + v.tobytes() + f.tobytes()
    )
    pts, normals, faces = read_ply(path)
    np.testing.assert_array_equal(pts, xyz)
    np.testing.assert_array_equal(normals, np.tile([0, 0, 1], (4, 1)))
    np.testing.assert_array_equal(faces, [[0, 1, 2], [0, 2, 3]])

    body = "".join(f"{x} {y} {z} 0 0 1 0.5 0.5 10 20 30\n" for x, y, z in xyz)
    body += "4 0 1 2 3 8 0 0 1 0 1 1 0 1\n"
    path = tmp_path / "ascii.ply"
    path.write_bytes(_ply_header("ascii", 4, 1, vprops, fprops) + body.encode())
    pts2, normals2, faces2 = read_ply(path)
    np.testing.assert_array_equal(pts2, xyz)
    np.testing.assert_array_equal(faces2, faces)


def test_ply_mixed_polygons_and_big_endian(tmp_path):
    xyz = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], ">f4")
    tri = np.uint8(3).tobytes() + np.array([1, 4, 2], ">i4").tobytes()
    quad = np.uint8(4).tobytes() + np.array([0, 1, 2, 3], ">i4").tobytes()
    head = _ply_header(
        "binary_big_endian",
        5,
        2,
        ["float x", "float y", "float z"],
        ["list uchar int vertex_indices"],
    )
    path = tmp_path / "mixed.ply"
    path.write_bytes(head + xyz.tobytes() + tri + quad)
    pts, normals, faces = read_ply(path)
    np.testing.assert_array_equal(pts, xyz.astype(np.float32))
    assert normals is None
    np.testing.assert_array_equal(faces, [[1, 4, 2], [0, 1, 2], [0, 2, 3]])


def test_ply_matches_open3d_on_a_real_style_mesh(tmp_path):
    mesh = o3d.geometry.TriangleMesh.create_torus(torus_radius=50.0, tube_radius=10.0)
    mesh.compute_vertex_normals()
    mesh.vertex_colors = o3d.utility.Vector3dVector(np.full((len(mesh.vertices), 3), 0.5))
    for ascii_ in (False, True):
        path = tmp_path / f"torus_{ascii_}.ply"
        o3d.io.write_triangle_mesh(str(path), mesh, write_ascii=ascii_)
        pts, normals, faces = read_ply(path)
        np.testing.assert_allclose(pts, np.asarray(mesh.vertices), atol=1e-4)
        np.testing.assert_allclose(normals, np.asarray(mesh.vertex_normals), atol=1e-5)
        np.testing.assert_array_equal(faces, np.asarray(mesh.triangles))


# --- bad input: each names the path ---------------------------------------------------------


def _raises(fn, *needles: str) -> str:
    with pytest.raises(DatasetError) as e:
        fn()
    msg = str(e.value)
    for n in needles:
        assert n in msg, (n, msg)
    return msg


def test_missing_root(tmp_path):
    _raises(lambda: BopDataset(tmp_path / "absent"), str(tmp_path / "absent"))


def test_missing_models_info(broken):
    (broken / "models/models_info.json").unlink()
    _raises(lambda: BopDataset(broken), "models_info.json", "missing")


def test_missing_split(tiny_root):
    ds = BopDataset(tiny_root)
    _raises(lambda: ds.scenes("train_pbr"), str(tiny_root / "train_pbr"), "test")


def test_malformed_json(broken):
    p = broken / "test/000000/scene_gt.json"
    p.write_text(p.read_text()[:-5])
    _raises(lambda: BopDataset(broken).frame_keys("test"), str(p), "malformed JSON")


def test_missing_key_names_file_key_and_type(broken):
    p = broken / "test/000000/scene_gt.json"
    gt = json.loads(p.read_text())
    del gt["1"][0]["cam_t_m2c"]
    p.write_text(json.dumps(gt))
    _raises(lambda: BopDataset(broken).frame_keys("test"), str(p), "cam_t_m2c", "3 numbers")


def test_wrong_type_in_models_info(broken):
    p = broken / "models/models_info.json"
    info = json.loads(p.read_text())
    info["1"]["diameter"] = "big"
    p.write_text(json.dumps(info))
    _raises(lambda: BopDataset(broken), str(p), "diameter", "number")


def test_truncated_png(broken):
    p = broken / "test/000000/depth/000000.png"
    p.write_bytes(p.read_bytes()[:60])
    _raises(lambda: BopDataset(broken).frame("test", 0, 0), str(p), "truncated")
    m = broken / "test/000000/mask_visib/000001_000000.png"
    m.write_bytes(m.read_bytes()[:40])
    ds = BopDataset(broken)
    inst = ds.frame("test", 0, 1).instances[0]
    _raises(lambda: ds.load_mask(inst), str(m))


def test_all_zero_depth(broken):
    p = broken / "test/000000/depth/000001.png"
    _write_png(p, np.zeros((H, W), np.uint16))
    _raises(lambda: BopDataset(broken).frame("test", 0, 1), str(p), "zero")


def test_unknown_object_id(tiny_root):
    ds = BopDataset(tiny_root)
    _raises(lambda: ds.model(7), "7", "known ids: 1, 2")
    _raises(lambda: ds.frame_keys("test", obj_ids=[1, 9]), "9", "known ids")


def test_missing_model_ply(broken):
    (broken / "models/obj_000002.ply").unlink()
    _raises(lambda: BopDataset(broken).model(2), "obj_000002.ply", "missing")


def test_gt_info_length_mismatch(broken):
    p = broken / "test/000000/scene_gt_info.json"
    info = json.loads(p.read_text())
    info["0"] = info["0"][:1]
    p.write_text(json.dumps(info))
    _raises(lambda: BopDataset(broken).frame_keys("test"), str(p), "2 entries")


def test_scenes_are_parsed_once_while_their_images_fit_the_bound(tiny_root, tmp_path, monkeypatch):
    from rcvbench.data import bop

    root = tmp_path / "bop"
    shutil.copytree(tiny_root, root)
    for s in (1, 2):  # three scenes of two images each
        shutil.copytree(root / "test" / "000000", root / "test" / f"{s:06d}")
    parsed = []
    real = bop._per_image
    monkeypatch.setattr(
        bop,
        "_per_image",
        lambda path, expected: parsed.append(path.parent.name) or real(path, expected),
    )
    ds = BopDataset(root)
    for _ in range(3):  # training order: every scene again and again
        for s in (0, 1, 2):
            ds.frame("test", s, 0)
    assert len(parsed) == 3 * 3  # three JSON files per scene, each scene once
    monkeypatch.setattr(bop, "_SCENE_CACHE_IMAGES", 2)  # room for one scene
    parsed.clear()
    ds = BopDataset(root)
    for _ in range(2):
        for s in (0, 1, 2):
            ds.frame("test", s, 0)
    assert len(parsed) == 3 * 6
