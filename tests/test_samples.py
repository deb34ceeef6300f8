"""ObjectSamples: shapes, geometry of the targets, padding, determinism, cache, skipping.

Frames are rendered analytically (spheres in front of a plane) into a small in-memory
dataset with BopDataset's methods, so these tests do not depend on data.synth.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation
from torch.utils.data import DataLoader

from rcvbench.config import DataConfig, preset
from rcvbench.data import samplefile
from rcvbench.data.cloud import normalise
from rcvbench.data.samples import (
    SAMPLE_FIELDS,
    ObjectSamples,
    build_sample,
    collate,
    normalisation_of,
)
from rcvbench.data.types import Frame, Instance, ObjectModel, Symmetry
from rcvbench.errors import DatasetError

W, H = 80, 60
K_SMALL = np.array([[90.0, 0, 39.5], [0, 90.0, 29.5], [0, 0, 1]], np.float32)
RADIUS = {1: 0.1, 2: 0.07}


def sphere_model(obj_id: int) -> ObjectModel:
    r = RADIUS[obj_id]
    gen = np.random.default_rng(obj_id)
    v = gen.normal(size=(500, 3))
    v = (r * v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)
    return ObjectModel(
        obj_id=obj_id,
        points=v,
        faces=None,
        normals=None,
        diameter=2 * r,
        extent=np.full(3, 2 * r, np.float32),
        min_corner=np.full(3, -r, np.float32),
        symmetry=Symmetry(),
    )


def render(spheres, plane_z=1.0, dropout=None, size=(H, W)):
    """Depth (H, W) of spheres [(obj_id, centre)] before a plane; visible masks per sphere."""
    h, w = size
    v, u = np.mgrid[0:h, 0:w]
    rays = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3) @ np.linalg.inv(K_SMALL).T
    depth = np.full(len(rays), plane_z)
    owner = np.full(len(rays), -1)
    for j, (obj_id, c) in enumerate(spheres):
        c = np.asarray(c, np.float64)
        a = (rays**2).sum(1)
        b = rays @ c
        disc = b**2 - a * (c @ c - RADIUS[obj_id] ** 2)
        hit = disc > 0
        s = np.where(hit, (b - np.sqrt(np.where(hit, disc, 0))) / a, np.inf)
        closer = s < depth  # rays have z = 1, so s is the depth
        depth[closer], owner[closer] = s[closer], j
    depth = depth.reshape(h, w).astype(np.float32)
    masks = [(owner == j).reshape(h, w) for j in range(len(spheres))]
    if dropout is not None:
        depth[dropout] = 0.0
        masks = [m & ~dropout for m in masks]
    return depth, masks


class FakeDataset:
    """BopDataset's methods over frames rendered in memory."""

    def __init__(self, root: Path, scenes):
        """scenes: {(scene_id, im_id): list of (obj_id, centre)} for split 'train'."""
        self.root = Path(root)
        self.skipped: Counter = Counter()
        self._frames, self._masks = {}, {}
        for (scene_id, im_id), spheres in scenes.items():
            drop = np.zeros((H, W), bool)
            drop[::7, ::5] = True  # sensor dropouts: some pixels have no depth
            depth, masks = render(spheres, dropout=drop)
            insts = []
            for k, ((obj_id, c), m) in enumerate(zip(spheres, masks)):
                rot = Rotation.from_rotvec([0.3 * k + 0.1 * im_id, 0.2, -0.4]).as_matrix()
                path = f"{scene_id}/{im_id}/{k}"
                self._masks[path] = m
                alone = render([(obj_id, c)], dropout=drop)[1][0]  # unoccluded silhouette
                insts.append(
                    Instance(
                        obj_id=obj_id,
                        gt_index=k,
                        R=rot.astype(np.float32),
                        t=np.asarray(c, np.float32),
                        visib_fract=float(m.sum()) / max(1, alone.sum()),
                        px_count_visib=int(m.sum()),
                        bbox_visib=(0, 0, W, H),
                        mask_path=path,
                    )
                )
            self._frames[(scene_id, im_id)] = Frame(
                "train", scene_id, im_id, depth, K_SMALL, tuple(insts)
            )

    def object_ids(self):
        return [1, 2]

    def model(self, obj_id):
        if obj_id not in RADIUS:
            raise DatasetError(f"{self.root}/models/models_info.json: unknown object id {obj_id}")
        return sphere_model(obj_id)

    def frame_keys(self, split, obj_ids=None, min_visib_fract=0.0, targets_only=False):
        if split != "train":
            raise DatasetError(f"{self.root / split}: no such split folder")
        return [
            key
            for key, f in sorted(self._frames.items())
            if any(
                (obj_ids is None or i.obj_id in obj_ids)
                and i.px_count_visib > 0
                and i.visib_fract >= min_visib_fract
                for i in f.instances
            )
        ]

    def frame(self, split, scene_id, im_id):
        return self._frames[(scene_id, im_id)]

    def load_mask(self, instance):
        return self._masks[instance.mask_path]


SCENES = {
    (1, 0): [(1, (0.0, 0.0, 0.7)), (2, (0.12, 0.05, 0.8))],
    (1, 1): [(1, (-0.05, 0.02, 0.6)), (2, (0.08, 0.0, 0.75))],  # 2 half hidden behind 1
    (1, 2): [(1, (0.05, -0.04, 0.65))],  # object 2 absent
    (2, 0): [(1, (0.02, 0.03, 0.9)), (2, (-0.15, -0.1, 0.7))],
    (2, 3): [(2, (0.0, 0.0, 0.8))],  # object 1 absent
}
CFG = DataConfig(n_points=1024, n_foreground=32, n_keypoints=3)


@pytest.fixture
def ds(tmp_path):
    return FakeDataset(tmp_path / "bop", SCENES)


def test_sample_fields_have_fixed_shapes_and_collate(ds):
    samples = ObjectSamples(ds, "train", 1, CFG, seed=0)
    assert len(samples) == 4 and samples.keys == [(1, 0), (1, 1), (1, 2), (2, 0)]
    assert samples.skipped == Counter({"object_not_visible": 1})
    s = samples[0]
    assert set(s) == set(SAMPLE_FIELDS)
    N, M, K = CFG.n_points, CFG.n_foreground, CFG.n_keypoints
    for key, (dtype, shape) in SAMPLE_FIELDS.items():
        want = tuple({"N": N, "M": M, "K": K}.get(d, d) for d in shape)
        assert tuple(s[key].shape) == want, key
        assert s[key].dtype == torch.from_numpy(np.zeros(0, dtype)).dtype, key
    batch = next(iter(DataLoader(samples, batch_size=3, collate_fn=collate)))
    assert batch["points"].shape == (3, N, 3) and batch["radii"].shape == (3, M, K)
    assert batch["scene_id"].tolist() == [1, 1, 1] and batch["im_id"].tolist() == [0, 1, 2]
    assert batch["norm_scale"].shape == (3,)
    # Default collation gives the same stack.
    default = next(iter(DataLoader(samples, batch_size=3)))
    for key in batch:
        torch.testing.assert_close(batch[key], default[key])


def test_scene_points_are_backprojected_labelled_and_normalised(ds):
    samples = ObjectSamples(ds, "train", 1, CFG, seed=0)
    s = samples.sample(1)
    f = ds.frame("train", 1, 1)
    valid = s["point_valid"]
    assert valid.all()  # 80x60 minus dropouts > N
    u, v = s["pixels"][:, 0], s["pixels"][:, 1]
    z = f.depth[v, u]
    assert (z > 0).all()
    expect = np.stack(
        [(u - K_SMALL[0, 2]) * z / K_SMALL[0, 0], (v - K_SMALL[1, 2]) * z / K_SMALL[1, 1], z], 1
    )
    np.testing.assert_allclose(s["points_cam"], expect, atol=1e-6)
    assert len(np.unique(v * W + u)) == CFG.n_points  # distinct pixels
    np.testing.assert_array_equal(s["labels"], ds.load_mask(f.instances[0])[v, u])
    assert 0 < s["labels"].sum() < CFG.n_points
    norm = normalisation_of(s)
    np.testing.assert_allclose(s["points"], norm.apply(s["points_cam"]), atol=1e-6)
    assert np.abs(s["points"]).max() == pytest.approx(1.0, abs=1e-6)


def test_radii_targets_match_an_independent_computation(ds):
    samples = ObjectSamples(ds, "train", 1, CFG, seed=0)
    s = samples.sample(0)
    inst = ds.frame("train", 1, 0).instances[0]
    kp_cam = (inst.R.astype(np.float64) @ samples.keypoints_model.T.astype(np.float64)).T + inst.t
    np.testing.assert_allclose(s["keypoints_cam"], kp_cam, atol=1e-6)
    np.testing.assert_array_equal(s["keypoints_model"], samples.keypoints_model)
    assert s["fg_valid"].all()  # the near sphere covers more than M sampled points
    np.testing.assert_allclose(s["radii"], cdist(s["fg_points"], kp_cam), atol=1e-6)
    # A few by hand: |p - k| for the first voter and each keypoint.
    p = s["fg_points"][0]
    for i in range(3):
        d = np.sqrt(((p - kp_cam[i]) ** 2).sum())
        assert s["radii"][0, i] == pytest.approx(d, abs=1e-6)
    # Voters are sampled scene points on the object's surface.
    np.testing.assert_array_equal(s["fg_points"], s["points_cam"][s["fg_index"]])
    assert (s["labels"][s["fg_index"]] == 1).all()
    dist_to_centre = np.linalg.norm(s["fg_points"] - inst.t, axis=1)
    np.testing.assert_allclose(dist_to_centre, RADIUS[1], atol=1e-4)
    np.testing.assert_array_equal(s["R"], inst.R)
    np.testing.assert_array_equal(s["t"], inst.t)


def test_padding_when_fewer_points_than_n_and_m(ds):
    # 80x60 frames minus dropouts have fewer than N = 8192 depth pixels.
    cfg = replace(CFG, n_points=8192, n_foreground=1024)
    s = ObjectSamples(ds, "train", 2, cfg, seed=0).sample(1)  # object 2 half hidden
    f = ds.frame("train", 1, 1)
    n_valid_pixels = int((f.depth > 0).sum())
    assert s["point_valid"].sum() == n_valid_pixels
    assert (s["points_cam"][~s["point_valid"]] == 0).all()
    assert (s["points"][~s["point_valid"]] == 0).all()
    assert (s["pixels"][~s["point_valid"]] == -1).all()
    assert (s["labels"][~s["point_valid"]] == 0).all()
    n_fg = int(ds.load_mask(f.instances[1]).sum())
    assert 0 < n_fg < 1024
    fv = s["fg_valid"]
    assert fv.sum() == n_fg  # every foreground point once, no duplicates
    idx = s["fg_index"][fv]
    assert len(np.unique(idx)) == len(idx)
    assert (s["fg_index"][~fv] == -1).all()
    assert (s["fg_points"][~fv] == 0).all() and (s["radii"][~fv] == 0).all()
    assert np.array_equal(np.flatnonzero(fv), np.arange(n_fg))  # padding at the end


def test_same_seed_same_tensors_other_seed_other_sampling(tmp_path):
    a = ObjectSamples(FakeDataset(tmp_path, SCENES), "train", 1, CFG, seed=0)
    b = ObjectSamples(FakeDataset(tmp_path, SCENES), "train", 1, CFG, seed=0)
    c = ObjectSamples(FakeDataset(tmp_path, SCENES), "train", 1, CFG, seed=1)
    for i in range(len(a)):
        sa, sb, sc = a[i], b[i], c[i]
        for key in sa:
            assert torch.equal(sa[key], sb[key]), key
        assert not torch.equal(sa["pixels"], sc["pixels"])
        assert not torch.equal(sa["fg_index"], sc["fg_index"])
    # Frames differ from each other too (the generator depends on the frame).
    assert not torch.equal(a[0]["pixels"], a[1]["pixels"])


def test_cache_is_read_back_identically_and_truncated_files_are_rebuilt(ds, tmp_path):
    cache = tmp_path / "cache"
    first = ObjectSamples(ds, "train", 1, CFG, seed=0, cache_dir=cache)
    built = [first[i] for i in range(len(first))]
    assert first.cache_hits == 0
    files = sorted(first.cache_path.glob("*" + samplefile.SUFFIX))
    assert len(files) == len(first)
    assert not list(first.cache_path.glob("*.tmp"))  # atomic writes leave no temp files

    again = ObjectSamples(ds, "train", 1, CFG, seed=0, cache_dir=cache)
    assert again.cache_path == first.cache_path
    for i in range(len(again)):
        for key, value in again[i].items():
            assert torch.equal(value, built[i][key]), key
    assert again.cache_hits == len(again)

    # Truncate one file and flip a byte in another: both are rebuilt, not trusted.
    blob = files[0].read_bytes()
    files[0].write_bytes(blob[: len(blob) // 2])
    blob = bytearray(files[1].read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    files[1].write_bytes(bytes(blob))
    third = ObjectSamples(ds, "train", 1, CFG, seed=0, cache_dir=cache)
    for i in range(len(third)):
        for key, value in third[i].items():
            assert torch.equal(value, built[i][key]), key
    assert third.cache_hits == len(third) - 2
    fourth = ObjectSamples(ds, "train", 1, CFG, seed=0, cache_dir=cache)
    fourth.sample(0), fourth.sample(1)
    assert fourth.cache_hits == 2  # the rebuilt files are good again


def test_cache_key_follows_config_seed_and_object(ds, tmp_path):
    base = ObjectSamples(ds, "train", 1, CFG, seed=0, cache_dir=tmp_path)
    assert ObjectSamples(ds, "train", 1, CFG, seed=0).cache_key == base.cache_key
    assert ObjectSamples(ds, "train", 1, CFG, seed=1).cache_key != base.cache_key
    assert ObjectSamples(ds, "train", 2, CFG, seed=0).cache_key != base.cache_key
    other = replace(CFG, n_foreground=16)
    assert ObjectSamples(ds, "train", 1, other, seed=0).cache_key != base.cache_key
    # Training other objects alongside does not invalidate this object's samples.
    more = replace(CFG, objects=(1, 2))
    assert ObjectSamples(ds, "train", 1, more, seed=0).cache_key == base.cache_key


def test_absent_object_or_split_raises_dataset_error(tmp_path):
    ds = FakeDataset(tmp_path, {(1, 0): [(2, (0.0, 0.0, 0.7))]})
    with pytest.raises(DatasetError, match=r"object 1 .*split 'train'"):
        ObjectSamples(ds, "train", 1, CFG, seed=0)
    with pytest.raises(DatasetError, match="unknown object id 9"):
        ObjectSamples(ds, "train", 9, CFG, seed=0)
    with pytest.raises(DatasetError, match="test"):
        ObjectSamples(ds, "test", 2, CFG, seed=0)


def test_min_visibility_and_max_frames_skip_and_count(ds):
    thr = min(i.visib_fract for f in ds._frames.values() for i in f.instances if i.obj_id == 2)
    cfg = replace(CFG, min_visib_fract=thr + 1e-6)
    samples = ObjectSamples(ds, "train", 2, cfg, seed=0)
    assert samples.skipped["object_not_visible"] == 1
    assert samples.skipped["below_min_visib_fract"] >= 1
    assert len(samples) + sum(samples.skipped.values()) == len(SCENES)
    few = ObjectSamples(ds, "train", 1, replace(CFG, max_frames=2), seed=0)
    assert few.keys == [(1, 0), (2, 0)]  # evenly spaced: first and last
    assert few.skipped["beyond_max_frames"] == 2


def test_labels_mark_every_instance_of_the_object(tmp_path):
    ds = FakeDataset(tmp_path, {(1, 0): [(1, (-0.1, 0.0, 0.7)), (1, (0.1, 0.0, 0.6))]})
    s = ObjectSamples(ds, "train", 1, CFG, seed=0).sample(0)
    f = ds.frame("train", 1, 0)
    m0, m1 = (ds.load_mask(i) for i in f.instances)
    u, v = s["pixels"][:, 0], s["pixels"][:, 1]
    np.testing.assert_array_equal(s["labels"], (m0 | m1)[v, u])
    # Voters and pose come from the larger (nearer) instance only.
    assert s["gt_index"] == 1
    fg = s["fg_index"][s["fg_valid"]]
    assert len(fg) > 0 and m1[v[fg], u[fg]].all()


def test_build_sample_reports_mismatched_mask(ds):
    f = ds.frame("train", 1, 0)
    with pytest.raises(DatasetError, match="mask shape"):
        build_sample(
            f,
            f.instances[0],
            np.zeros((3, 3), bool),
            np.zeros((3, 3), bool),
            np.eye(3, dtype=np.float32),
            16,
            4,
            np.random.default_rng(0),
        )


def test_normalisation_matches_cloud_normalise(ds):
    s = ObjectSamples(ds, "train", 1, CFG, seed=0).sample(2)
    pts_n, norm = normalise(s["points_cam"], s["point_valid"])
    np.testing.assert_array_equal(pts_n, s["points"])
    assert norm.scale == pytest.approx(float(s["norm_scale"]))


def test_ci_preset_data_config_is_accepted(ds):
    cfg = preset("ci").data
    s = ObjectSamples(ds, "train", 1, cfg, seed=0)[0]
    assert s["points"].shape == (cfg.n_points, 3)
    assert s["radii"].shape == (cfg.n_foreground, cfg.n_keypoints)


# --- integration with data.bop on the synthetic dataset ------------------------------------


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory):
    from rcvbench.data import synth

    root = tmp_path_factory.mktemp("synth") / "ci"
    synth.generate(root, replace(preset("ci").synth, noise=False), seed=0, progress=False)
    return root


def test_samples_from_the_synthetic_bop_dataset(synth_root, tmp_path):
    import open3d as o3d

    from rcvbench.data.bop import BopDataset

    ds = BopDataset(synth_root)
    cfg = preset("ci").data
    obj_id = max(ds.object_ids(), key=lambda o: len(ds.frame_keys("train", [o])))
    samples = ObjectSamples(ds, "train", obj_id, cfg, seed=0, cache_dir=tmp_path)
    assert samples.keys == ds.frame_keys("train", [obj_id]) and len(samples) > 0
    model = ds.model(obj_id)
    for i in range(len(samples)):
        s = samples.sample(i)
        frame = ds.frame("train", int(s["scene_id"]), int(s["im_id"]))
        inst = frame.instances[int(s["gt_index"])]
        assert inst.obj_id == obj_id
        u, v = s["pixels"][:, 0], s["pixels"][:, 1]
        np.testing.assert_array_equal(s["labels"] > 0, ds.load_mask(inst)[v, u])
        fv = s["fg_valid"]
        assert fv.any()
        kp_cam = samples.keypoints_model.astype(np.float64) @ inst.R.T + inst.t
        np.testing.assert_allclose(s["radii"][fv], cdist(s["fg_points"][fv], kp_cam), atol=1e-5)
        # Without sensor noise the voters lie on the posed mesh (depth is quantised to 1 mm).
        mesh = o3d.t.geometry.TriangleMesh(
            o3d.core.Tensor(model.points @ inst.R.T + inst.t),
            o3d.core.Tensor(model.faces.astype(np.int64)),
        )
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(mesh)
        dist = scene.compute_distance(o3d.core.Tensor(s["fg_points"][fv])).numpy()
        assert dist.max() < 2e-3
    batch = next(iter(DataLoader(samples, batch_size=2, collate_fn=collate)))
    assert batch["points"].shape == (2, cfg.n_points, 3)
    again = ObjectSamples(ds, "train", obj_id, cfg, seed=0, cache_dir=tmp_path)
    torch.testing.assert_close(again[0], samples[0])
    assert again.cache_hits == 1


def test_object_absent_from_a_synthetic_split_is_reported(synth_root):
    from rcvbench.data.bop import BopDataset

    ds = BopDataset(synth_root)
    absent = [o for o in ds.object_ids() if not ds.frame_keys("test", [o])]
    assert absent  # the ci preset places 4 of its 8 objects in its one test scene
    with pytest.raises(DatasetError, match=rf"object {absent[0]} .*split 'test'"):
        ObjectSamples(ds, "test", absent[0], preset("ci").data, seed=0)
