"""data.synth: the generated dataset is valid BOP that data.bop reads back exactly.

Datasets are generated once per module (tiny configs, a few frames each). The round trip
checks the generator against an independent ray cast: each object's model, read back by
data.bop, at its ground-truth pose, with the camera rays built here from K.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from rcvbench.cli import main
from rcvbench.config import SynthConfig, preset
from rcvbench.data import synth
from rcvbench.data.bop import BopDataset
from rcvbench.errors import ConfigError, DatasetError

CFG = SynthConfig(
    n_objects=8,
    train_scenes=1,
    train_frames_per_scene=2,
    test_scenes=1,
    test_frames_per_scene=4,
    objects_per_scene=4,
    distractors_per_scene=2,
    noise=False,
)
NOISY = replace(CFG, noise=True)


@pytest.fixture(scope="module")
def exact(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "exact"
    synth.generate(out, CFG, seed=0, progress=False)
    return out


@pytest.fixture(scope="module")
def noisy(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "noisy"
    synth.generate(out, NOISY, seed=0, progress=False)
    return out


def _hashes(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _cast_model(model, R, t, K, shape) -> np.ndarray:
    """(H, W) depth (m, inf where missed) of the model alone at pose (R, t): rays from K."""
    scene = o3d.t.geometry.RaycastingScene()
    verts = (model.points.astype(np.float64) @ R.T.astype(np.float64) + t).astype(np.float32)
    scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(model.faces.astype(np.uint32)))
    v, u = np.mgrid[: shape[0], : shape[1]].astype(np.float64)
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    rays = np.concatenate([np.zeros_like(d), d], -1).astype(np.float32)
    return scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()


# --- the files -------------------------------------------------------------------------------


def test_every_bop_file_with_bop_keys(exact):
    for name in (
        "camera.json",
        "models/models_info.json",
        "test_targets_bop19.json",
        "synth_info.json",
    ):
        assert (exact / name).is_file(), name
    for i in range(1, CFG.n_objects + 1):
        assert (exact / f"models/obj_{i:06d}.ply").is_file()
    assert not (exact.parent / "exact.tmp").exists()
    cam = json.loads((exact / "camera.json").read_text())
    assert (cam["width"], cam["height"], cam["fx"], cam["cy"]) == (640, 480, 572.4114, 242.04899)
    for split, n_frames in (("train", 2), ("test", 4)):
        d = exact / split / "000000"
        sc = json.loads((d / "scene_camera.json").read_text())
        gt = json.loads((d / "scene_gt.json").read_text())
        info = json.loads((d / "scene_gt_info.json").read_text())
        assert sorted(sc) == sorted(gt) == sorted(info) == [str(i) for i in range(n_frames)]
        assert sc["0"]["depth_scale"] == 0.1 and len(sc["0"]["cam_K"]) == 9
        assert set(gt["0"][0]) == {"cam_R_m2c", "cam_t_m2c", "obj_id"}
        assert set(info["0"][0]) == {
            "bbox_obj",
            "bbox_visib",
            "px_count_all",
            "px_count_valid",
            "px_count_visib",
            "visib_fract",
        }
        assert len(gt["0"]) == CFG.objects_per_scene and gt["0"][0]["obj_id"] == 1
        for im in range(n_frames):
            assert (d / f"depth/{im:06d}.png").is_file()
            for k in range(CFG.objects_per_scene):
                assert (d / f"mask/{im:06d}_{k:06d}.png").is_file()
                assert (d / f"mask_visib/{im:06d}_{k:06d}.png").is_file()
    targets = json.loads((exact / "test_targets_bop19.json").read_text())
    assert targets and set(targets[0]) == {"im_id", "inst_count", "obj_id", "scene_id"}


def test_objects_linemod_sized_with_symmetries_recorded_as_bop(exact):
    ds = BopDataset(exact)
    info = json.loads((exact / "models/models_info.json").read_text())
    assert len(info) >= 8
    assert "symmetries_discrete" not in info["1"] and "symmetries_continuous" not in info["1"]
    assert not ds.model(1).is_symmetric  # the default training target
    assert any("symmetries_discrete" in d for d in info.values())
    assert any("symmetries_continuous" in d for d in info.values())
    for obj_id in ds.object_ids():
        m = ds.model(obj_id)
        assert 0.100 <= m.diameter <= 0.260
        assert m.normals is not None and m.faces is not None and len(m.faces) > 100
        span = m.points.max(0) - m.points.min(0)
        np.testing.assert_allclose(span, m.extent, atol=1e-5)
        d = np.linalg.norm(
            m.points[:, None] - m.points[None, :: max(1, len(m.points) // 300)], axis=-1
        )
        assert d.max() <= m.diameter + 1e-5


def _surface_distance(model, pts: np.ndarray) -> np.ndarray:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(model.points), o3d.core.Tensor(model.faces.astype(np.uint32))
    )
    return scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()


def test_symmetries_map_each_model_onto_itself(exact):
    ds = BopDataset(exact)
    for obj_id in ds.object_ids():
        m = ds.model(obj_id)
        for T in m.symmetry.discrete:
            moved = m.points @ T[:3, :3].T + T[:3, 3]
            assert _surface_distance(m, moved).max() < 1e-4
        for axis, offset in m.symmetry.continuous:
            for angle in (0.3, 1.7, 2.9):
                R = Rotation.from_rotvec(axis * angle).as_matrix()
                moved = (m.points - offset) @ R.T + offset
                assert _surface_distance(m, moved).max() < 0.5e-3  # tessellation of a circle


# --- round trip --------------------------------------------------------------------------------


def test_gt_pose_and_model_reproduce_depth_and_masks(exact):
    ds = BopDataset(exact)
    n = 0
    for split in ("train", "test"):
        for frame in ds.frames(split):
            for inst in frame.instances:
                model = ds.model(inst.obj_id)
                z = _cast_model(model, inst.R, inst.t, frame.K, frame.depth.shape)
                alone = np.isfinite(z)
                visib = ds.load_mask(inst)
                full = np.asarray(Image.open(inst.mask_path.replace("mask_visib", "mask"))) > 0
                assert visib.sum() == inst.px_count_visib
                assert not (visib & ~full).any()
                # The object alone, cast here, covers its mask and its visible mask.
                assert (alone ^ full).sum() <= 0.002 * max(full.sum(), 1) + 2
                on = visib & alone
                assert on.sum() >= 0.998 * visib.sum() - 2
                err = np.abs(frame.depth[on] - z[on])
                assert err.max() < 2e-3, (split, frame.key, inst.obj_id, err.max())
                # Where the object is hidden, something nearer is in front of it.
                hidden = ((alone & ~full) | (full & ~visib)) & (frame.depth > 0)
                if hidden.any():
                    assert (frame.depth[hidden] <= z[hidden] + 1e-4).mean() > 0.99
                n += 1
    assert n == CFG.objects_per_scene * 6


def test_visibility_counts_consistent_and_test_split_occluded(exact):
    ds = BopDataset(exact)
    fracs = {}
    for split in ("train", "test"):
        scene = json.loads((exact / split / "000000/scene_gt_info.json").read_text())
        fracs[split] = [i["visib_fract"] for im in scene.values() for i in im]
        for im in scene.values():
            for i in im:
                assert i["px_count_visib"] <= i["px_count_all"]
                assert i["px_count_valid"] <= i["px_count_all"]
                assert i["visib_fract"] == pytest.approx(i["px_count_visib"] / i["px_count_all"])
    assert min(fracs["test"]) < 0.5
    assert np.mean(fracs["train"]) > np.mean(fracs["test"])
    info = ds.info()["splits"]
    assert info["test"]["instances"] == 4 * CFG.objects_per_scene


def test_objects_between_04_and_15_m_from_the_camera(exact):
    ds = BopDataset(exact)
    for split in ("train", "test"):
        for scene_id, im in ds.frame_keys(split):
            for inst in ds.frame(split, scene_id, im).instances:
                assert 0.4 <= np.linalg.norm(inst.t) <= 1.5


def test_targets_are_the_test_instances_at_least_10_percent_visible(exact):
    ds = BopDataset(exact)
    targets = json.loads((exact / "test_targets_bop19.json").read_text())
    expected = {
        (f.scene_id, f.im_id, i.obj_id) for f, i in ds.instances("test", min_visib_fract=0.1)
    }
    assert {(t["scene_id"], t["im_id"], t["obj_id"]) for t in targets} == expected


# --- renderer and writer units ------------------------------------------------------------------


def _scene(style, seed=0):
    objects = [synth.make_object(i) for i in range(1, 9)]
    rng = np.random.default_rng(seed)
    placed = synth.layout_scene(objects, CFG, style, rng)
    targets = [p for p in placed if p.obj_id > 0]
    R, t = synth.sample_camera(targets, [p for p in placed if p.obj_id == 0], style, rng)
    return synth.SceneRenderer(placed), R, t


@pytest.mark.parametrize("style", [synth.TRAIN, synth.TEST], ids=["train", "test"])
def test_culled_render_matches_casting_every_pixel(style):
    renderer, R, t = _scene(style)
    fast, ref = renderer.render(R, t, cull=True), renderer.render(R, t, cull=False)
    assert (fast.inst == ref.inst).mean() > 0.9999
    np.testing.assert_allclose(fast.z, ref.z, atol=1e-5)
    np.testing.assert_allclose(fast.cos, ref.cos, atol=1e-4)
    assert (fast.inst == renderer.table).mean() > 0.3  # the table is seen analytically


def test_silhouette_matches_casting_the_object_alone_everywhere():
    renderer, R, t = _scene(synth.TEST, seed=3)
    r = renderer.render(R, t)
    v, u = np.mgrid[-synth.HEIGHT : 2 * synth.HEIGHT, -synth.WIDTH : 2 * synth.WIDTH]
    x, y = synth.pixel_xy(u.astype(np.float64), v.astype(np.float64))
    for k, alone in list(renderer.alone.items())[:2]:  # two objects: 2.8 M rays each
        hit = alone.cast_rays(o3d.core.Tensor(synth.pixel_rays(x, y, R, t)))["t_hit"].numpy()
        sil = np.isfinite(hit)  # the 3x canvas, image at its centre
        mask, count, bbox = renderer.silhouette(k, R, t, r)
        inner = sil[synth.HEIGHT : 2 * synth.HEIGHT, synth.WIDTH : 2 * synth.WIDTH]
        assert abs(count - sil.sum()) <= 2 and (mask ^ inner).sum() <= 2
        rows, cols = np.nonzero(sil)
        assert bbox == [
            cols.min() - synth.WIDTH,
            rows.min() - synth.HEIGHT,
            cols.max() - cols.min(),
            rows.max() - rows.min(),
        ]
        assert not ((r.inst == k) & ~mask).any()  # visible part inside the silhouette


def test_png_writer_round_trips_through_pillow(rng):
    for image in (
        rng.integers(0, 65536, (7, 13)).astype(np.uint16),
        (rng.random((480, 640)) < 0.1).astype(np.uint8) * 255,
    ):
        path_bytes = synth.png_bytes(image)
        back = np.asarray(Image.open(io.BytesIO(path_bytes)))
        assert back.dtype == image.dtype
        np.testing.assert_array_equal(back, image)


def test_look_at_gives_a_right_handed_opencv_camera():
    eye, target = np.array([0.5, -0.3, 0.6]), np.array([0.02, 0.01, 0.05])
    R, t = synth.look_at(eye, target, roll_deg=10.0)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    p = R @ target + t
    assert p[0] == pytest.approx(0) and p[1] == pytest.approx(0) and p[2] > 0
    up = R @ np.array([0.0, 0.0, 1.0])
    assert up[1] < 0  # world up points to image top (camera y is down)


# --- sensor model ------------------------------------------------------------------------------


def test_noise_is_distance_dependent_quantised_and_drops_edges(exact, noisy):
    clean, dirty = BopDataset(exact), BopDataset(noisy)
    for split, key in (("train", (0, 0)), ("test", (0, 2))):
        a, b = clean.frame(split, *key), dirty.frame(split, *key)
        for ia, ib in zip(a.instances, b.instances):  # same scenes and viewpoints
            np.testing.assert_array_equal(ia.R, ib.R)
        raw = np.asarray(Image.open(noisy / split / "000000/depth" / f"{key[1]:06d}.png"))
        assert (raw % 10 == 0).all()  # 1 mm steps at depth_scale 0.1
        both = (a.depth > 0) & (b.depth > 0)
        diff = b.depth[both] - a.depth[both]
        sigma = synth.kinect_sigma(a.depth[both])
        assert np.abs(diff).max() < 6 * sigma.max() + 1e-3
        assert 0.5 < np.std(diff / sigma) < 1.5
        near, far = (
            a.depth[both] < np.median(a.depth[both]),
            a.depth[both] >= np.median(a.depth[both]),
        )
        assert np.std(diff[far]) > np.std(diff[near])
        dropped = (a.depth > 0) & (b.depth == 0)
        edges = synth.depth_edges(a.depth)
        assert dropped.sum() > 100
        assert dropped[edges].mean() > 0.3 and dropped[~edges].mean() < 0.05


# --- determinism and atomic output -----------------------------------------------------------


def test_same_seed_identical_files_different_seed_different(noisy, tmp_path):
    synth.generate(tmp_path / "again", NOISY, seed=0, progress=False)
    assert _hashes(tmp_path / "again") == _hashes(noisy)
    synth.generate(tmp_path / "other", NOISY, seed=1, progress=False)
    a, b = _hashes(noisy), _hashes(tmp_path / "other")
    assert a.keys() == b.keys()
    assert a["models/models_info.json"] == b["models/models_info.json"]  # objects are fixed
    assert a["test/000000/scene_gt.json"] != b["test/000000/scene_gt.json"]
    assert a["test/000000/depth/000000.png"] != b["test/000000/depth/000000.png"]


def test_interrupted_synth_leaves_no_complete_dataset(tmp_path, monkeypatch):
    small = replace(CFG, train_frames_per_scene=1, test_frames_per_scene=1)
    calls = []

    def stop(*args, **kwargs):
        calls.append(1)
        raise KeyboardInterrupt

    out = tmp_path / "ds"
    with monkeypatch.context() as m:
        m.setattr(synth.dataset, "_write_scene", stop)  # where generate looks it up
        with pytest.raises(KeyboardInterrupt):
            synth.generate(out, small, seed=0, progress=False)
    assert calls and not out.exists()
    assert (tmp_path / "ds.tmp" / ".rcvbench_synth_incomplete").exists()
    synth.generate(out, small, seed=0, progress=False)  # cleans up and completes
    assert not (tmp_path / "ds.tmp").exists() and (out / "synth_info.json").exists()
    synth.generate(out, small, seed=1, progress=False)  # replaces an earlier synth dataset
    assert json.loads((out / "synth_info.json").read_text())["seed"] == 1
    assert synth.is_current(out, small, seed=1)
    assert not synth.is_current(out, small, seed=0)
    assert not synth.is_current(out, replace(small, noise=True), seed=1)
    assert not synth.is_current(tmp_path / "nowhere", small, seed=1)
    assert synth.ensure(out, small, seed=1, progress=False) is None  # current: left alone


def test_refuses_to_overwrite_a_folder_it_did_not_write(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "precious.txt").write_text("keep")
    with pytest.raises(DatasetError, match="refusing to overwrite"):
        synth.generate(out, CFG, seed=0, progress=False)
    assert (out / "precious.txt").read_text() == "keep"


def test_impossible_config_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="objects_per_scene"):
        synth.generate(tmp_path / "x", replace(CFG, n_objects=3), seed=0, progress=False)
    assert not (tmp_path / "x").exists()


# --- CLI ---------------------------------------------------------------------------------------


def test_cli_synth_ci_preset_then_info(tmp_path, capsys):
    out = tmp_path / "ci"
    assert main(["synth", "--out", str(out), "--preset", "ci", "--seed", "0", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "frames/s" in text and "driller" in text
    ds = BopDataset(out)
    s = preset("ci").synth
    assert len(ds.frame_keys("train")) == s.train_scenes * s.train_frames_per_scene
    assert main(["info", str(out)]) == 0
    table = capsys.readouterr().out
    assert "train" in table and "test" in table and "continuous" in table


# --- difficulty levels --------------------------------------------------------------------


def test_the_config_knows_every_level():
    from rcvbench import config

    assert tuple(synth.LEVELS) == config.LEVELS
    with pytest.raises(ConfigError, match="synth.level"):
        synth.level("hard")


@pytest.fixture(scope="module", params=list(synth.LEVELS))
def levelled(request, tmp_path_factory) -> tuple[synth.Level, Path]:
    cfg = replace(
        CFG,
        level=request.param,
        train_scenes=2,
        train_frames_per_scene=3,
        test_scenes=1,
        test_frames_per_scene=3,
        objects_per_scene=3,
        distractors_per_scene=1,
        noise=True,
    )
    out = tmp_path_factory.mktemp("levels") / request.param
    synth.generate(out, cfg, seed=0, progress=False)
    return synth.level(request.param), out


def _views(root: Path, split: str):
    """(camera R_w2c, [(model-to-world R, visib_fract)]) of every frame of a split."""
    for scene in sorted((root / split).iterdir()):
        cams = json.loads((scene / "scene_camera.json").read_text())
        gts = json.loads((scene / "scene_gt.json").read_text())
        infos = json.loads((scene / "scene_gt_info.json").read_text())
        for im, cam in cams.items():
            R_w2c = np.array(cam["cam_R_w2c"]).reshape(3, 3)
            insts = [
                (R_w2c.T @ np.array(g["cam_R_m2c"]).reshape(3, 3), i["visib_fract"])
                for g, i in zip(gts[im], infos[im])
            ]
            yield R_w2c, insts


def test_each_level_reads_back_and_keeps_what_it_promises(levelled):
    lvl, root = levelled
    ds = BopDataset(root)
    for split, style in (("train", lvl.train), ("test", lvl.test)):
        assert ds.frame_keys(split), split
        frame = ds.frame(split, *ds.frame_keys(split)[0])
        assert frame.depth.shape == (synth.HEIGHT, synth.WIDTH) and frame.instances
        for R_w2c, insts in _views(root, split):
            assert min(v for _, v in insts) >= style.min_visib
            if style.occlude == 0.0:  # the camera looks at the aim point from its elevation
                elevation = np.degrees(np.arcsin(-R_w2c[2, 2]))
                assert style.elevation[0] - 1e-6 <= elevation <= style.elevation[1] + 1e-6
            if style.upright == 1.0:  # the model's z axis is the world's
                assert all(np.allclose(R[:, 2], [0, 0, 1], atol=1e-6) for R, _ in insts)


def test_train_like_test_spreads_the_test_style_evenly_over_the_training_scenes():
    assert [synth.level(n).test_differs for n in synth.LEVELS] == [False, False, True]
    lvl = synth.level("lmo")
    for share, expected in ((0.0, ""), (0.25, "...T...T"), (0.5, ".T.T.T.T"), (1.0, "TTTTTTTT")):
        styles = [synth.train_style(lvl, share, i) for i in range(8)]
        assert "".join("T" if s is lvl.test else "." for s in styles) == (expected or "." * 8)


def _world_translations(scene: Path) -> list[np.ndarray]:
    """Each target's model origin in the world frame, from the scene's first frame (mm)."""
    cam = json.loads((scene / "scene_camera.json").read_text())["0"]
    R_w2c = np.array(cam["cam_R_w2c"]).reshape(3, 3)
    t_w2c = np.array(cam["cam_t_w2c"])
    gts = json.loads((scene / "scene_gt.json").read_text())["0"]
    return [R_w2c.T @ (np.array(g["cam_t_m2c"]) - t_w2c) for g in gts]


def test_training_scenes_like_test_are_laid_out_in_the_test_style(tmp_path):
    base = replace(NOISY, level="lmo", train_scenes=2, train_frames_per_scene=1)
    mixed = replace(base, train_like_test=0.5)
    assert synth.dataset_id(mixed, 0) != synth.dataset_id(base, 0)
    synth.generate(tmp_path / "base", base, seed=0, progress=False)
    report = synth.generate(tmp_path / "mixed", mixed, seed=0, progress=False)
    assert report.splits["train, test style"]["scenes"] == 1  # of the 2 training scenes
    assert "train, test style" in synth.format_report(report)
    a, b = _hashes(tmp_path / "base"), _hashes(tmp_path / "mixed")
    # scene 0 keeps the training style (the same files), scene 1 takes the test style
    assert {k: v for k, v in a.items() if "train/000000/" in k} == {
        k: v for k, v in b.items() if "train/000000/" in k
    }
    assert a["train/000001/scene_gt.json"] != b["train/000001/scene_gt.json"]
    assert {k: v for k, v in a.items() if k.startswith("test/")} == {
        k: v for k, v in b.items() if k.startswith("test/")
    }
    objects = [synth.make_object(i) for i in range(1, base.n_objects + 1)]
    for name, style in (("base", synth.TRAIN), ("mixed", synth.TEST)):
        rng = np.random.default_rng([0, 0, 1])  # scene 1 of the training split
        placed = [p for p in synth.layout_scene(objects, mixed, style, rng) if p.obj_id > 0]
        got = _world_translations(tmp_path / name / "train/000001")
        np.testing.assert_allclose(got, [p.t * 1000 for p in placed], atol=1e-2)


def test_train_like_test_outside_0_1_is_an_error(tmp_path):
    from rcvbench.config import validate

    with pytest.raises(ConfigError, match="synth.train_like_test"):
        validate(replace(preset("ci"), synth=replace(CFG, train_like_test=1.5)), "cfg")
    args = ["synth", "--out", str(tmp_path / "x"), "--preset", "ci", "--train-like-test", "-1"]
    assert main(args) == 2
    assert not (tmp_path / "x").exists()
