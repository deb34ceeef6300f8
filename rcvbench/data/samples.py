"""Training and evaluation samples per target object, their collation, and an on-disk cache.

One network per object, as in the paper: an :class:`ObjectSamples` holds the frames of one
split in which one object is visible, and turns each into fixed-shape tensors (Sec. 5.2):

- the scene: N points sampled from the back-projected depth map (``points`` normalised for
  the network, ``points_cam`` in camera metres), with per-point GT labels from
  ``mask_visib`` and a validity mask (padding when the frame has fewer than N depth pixels);
- the voters: M foreground points drawn from the N by the GT mask ("selected by applying
  the GT segmentation mask ... and randomly downsampling ... to total M points"), padded
  with a validity mask when fewer exist, never duplicated;
- the targets: radii ``|p_m - k_i|`` (metres) to the K keypoints placed by the GT pose.

Sampling is deterministic in ``(seed, split, scene_id, im_id, obj_id)``. Built samples are
cached as one file per frame (:mod:`rcvbench.data.samplefile`) in a folder keyed by a hash
of everything they depend on; files are written atomically and a file that fails to load or
check is rebuilt.

Where the paper is silent we decide:
- one sample per (frame, object). If a frame holds several visible instances of the object,
  ``labels`` mark all of them (the segmentation target is "this object"), and the voters,
  pose and radii come from the instance with the most visible pixels;
- ``data.max_frames`` keeps that many frames evenly spaced over the split (all scenes);
- a frame whose sampled N points contain no foreground point still yields a sample, with
  ``fg_valid`` all False (losses mask by ``fg_valid``); it is not dropped, so the dataset's
  length does not depend on whether a cache exists.
"""

from __future__ import annotations

import zlib
from collections import Counter
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from rcvbench.config import SAMPLES, DataConfig, digest
from rcvbench.data import samplefile
from rcvbench.data.cloud import (
    Normalisation,
    backproject_pixels,
    labels_from_mask,
    normalise,
    pixels_of,
    sample_indices,
    valid_flat,
)
from rcvbench.data.keypoints import select_keypoints
from rcvbench.data.types import Frame, Instance
from rcvbench.errors import DatasetError

# Array fields of a sample, their dtype, and (for the cache check) their shape in terms of
# N points, M voters and K keypoints.
SAMPLE_FIELDS: dict[str, tuple[np.dtype, tuple[str | int, ...]]] = {
    "points": (np.float32, ("N", 3)),
    "points_cam": (np.float32, ("N", 3)),
    "point_valid": (np.bool_, ("N",)),
    "pixels": (np.int32, ("N", 2)),
    "labels": (np.float32, ("N",)),
    "norm_center": (np.float32, (3,)),
    "norm_scale": (np.float32, ()),
    "fg_points": (np.float32, ("M", 3)),
    "fg_valid": (np.bool_, ("M",)),
    "fg_index": (np.int64, ("M",)),
    "radii": (np.float32, ("M", "K")),
    "keypoints_cam": (np.float32, ("K", 3)),
    "keypoints_model": (np.float32, ("K", 3)),
    "R": (np.float32, (3, 3)),
    "t": (np.float32, (3,)),
    "K": (np.float32, (3, 3)),
    "obj_id": (np.int64, ()),
    "scene_id": (np.int64, ()),
    "im_id": (np.int64, ()),
    "gt_index": (np.int64, ()),
    "visib_fract": (np.float32, ()),
}


def sample_generator(
    seed: int, split: str, scene_id: int, im_id: int, obj_id: int
) -> np.random.Generator:
    """The numpy Generator of one sample; the split enters as its CRC-32."""
    return np.random.default_rng([seed, zlib.crc32(split.encode()), scene_id, im_id, obj_id])


def build_sample(
    frame: Frame,
    instance: Instance,
    mask: np.ndarray,
    labels_mask: np.ndarray,
    keypoints_model: np.ndarray,
    n_points: int,
    n_foreground: int,
    gen: np.random.Generator,
) -> dict[str, np.ndarray]:
    """One sample as numpy arrays (the fields of :data:`SAMPLE_FIELDS`).

    frame: depth (H, W) metres and K (3, 3).  instance: the target (pose R, t).
    mask: (H, W) bool visible mask of ``instance`` (voters are drawn from it).
    labels_mask: (H, W) bool visible mask of every instance of the object (the seg target).
    keypoints_model: (K, 3) model-frame metres.  n_points: N.  n_foreground: M.
    Returns points/points_cam (N, 3), point_valid (N,), pixels (N, 2) (-1 padding),
    labels (N,) 0/1, norm_center (3,), norm_scale (), fg_points (M, 3) camera metres,
    fg_valid (M,), fg_index (M,) into the N points (-1 padding), radii (M, K) metres
    (0 padding), keypoints_cam/keypoints_model (K, 3), R (3, 3), t (3,), K (3, 3), ids.
    """
    where = f"{frame.split} scene {frame.scene_id} image {frame.im_id}"
    all_pixels = valid_flat(frame.depth)  # flat indices; only the N sampled become (u, v)
    if len(all_pixels) == 0:
        raise DatasetError(f"{where}: no valid depth pixel (expected depth > 0 somewhere)")
    if mask.shape != frame.depth.shape:
        raise DatasetError(
            f"{instance.mask_path}: mask shape {mask.shape} differs from the "
            f"depth map's {frame.depth.shape}"
        )

    # Scene points: N of the valid pixels, without replacement, padded with zeros.
    idx = sample_indices(len(all_pixels), n_points, gen)
    n = len(idx)
    points_cam = np.zeros((n_points, 3), np.float32)
    pixels = np.full((n_points, 2), -1, np.int32)
    valid = np.zeros(n_points, bool)
    labels = np.zeros(n_points, np.float32)
    pixels[:n], valid[:n] = pixels_of(all_pixels[idx], frame.depth.shape[1]), True
    points_cam[:n] = backproject_pixels(frame.depth, frame.K, pixels[:n])
    labels[:n] = labels_from_mask(pixels[:n], labels_mask)
    points_n, norm = normalise(points_cam, valid)

    # Voters: up to M of the sampled points on the target instance, padded with -1.
    on_target = np.flatnonzero(labels_from_mask(pixels[:n], mask))
    chosen = on_target[sample_indices(len(on_target), n_foreground, gen)]
    m = len(chosen)
    fg_index = np.full(n_foreground, -1, np.int64)
    fg_index[:m] = chosen
    fg_valid = fg_index >= 0
    fg_points = np.zeros((n_foreground, 3), np.float32)
    fg_points[:m] = points_cam[chosen]

    # Targets: keypoints placed by the GT pose, radii |p - k| in metres.
    R = np.asarray(instance.R, np.float32)
    t = np.asarray(instance.t, np.float32)
    keypoints_model = np.asarray(keypoints_model, np.float32)
    keypoints_cam = (keypoints_model.astype(np.float64) @ R.T + t).astype(np.float32)
    radii = np.zeros((n_foreground, len(keypoints_model)), np.float32)
    radii[:m] = radii_to_keypoints(fg_points[:m], keypoints_cam)

    return {
        "points": points_n,
        "points_cam": points_cam,
        "point_valid": valid,
        "pixels": pixels,
        "labels": labels,
        "norm_center": norm.center.astype(np.float32),
        "norm_scale": np.float32(norm.scale),
        "fg_points": fg_points,
        "fg_valid": fg_valid,
        "fg_index": fg_index,
        "radii": radii,
        "keypoints_cam": keypoints_cam,
        "keypoints_model": keypoints_model,
        "R": R,
        "t": t,
        "K": np.asarray(frame.K, np.float32),
        "obj_id": np.int64(instance.obj_id),
        "scene_id": np.int64(frame.scene_id),
        "im_id": np.int64(frame.im_id),
        "gt_index": np.int64(instance.gt_index),
        "visib_fract": np.float32(instance.visib_fract),
    }


def radii_to_keypoints(points: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
    """Radii targets: points (M, 3), keypoints (K, 3) -> (M, K) float32 ``|p_m - k_i|``."""
    diff = np.asarray(points, np.float64)[:, None, :] - np.asarray(keypoints, np.float64)[None]
    return np.linalg.norm(diff, axis=2).astype(np.float32)


def normalisation_of(sample: dict) -> Normalisation:
    """The :class:`Normalisation` of one (uncollated) sample, numpy or torch."""
    center = np.asarray(sample["norm_center"], np.float32)
    return Normalisation(center=center, scale=float(sample["norm_scale"]))


def collate(batch: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Stack samples: every field gains a leading batch dim B (ids become (B,) int64)."""
    if not batch:
        raise ValueError("collate: empty batch")
    keys = batch[0].keys()
    for s in batch[1:]:
        if s.keys() != keys:
            raise ValueError(f"collate: samples have different fields ({set(s) ^ set(keys)})")
    return {k: torch.stack([s[k] for s in batch]) for k in keys}


def to_tensors(sample: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """numpy sample -> dict of torch tensors (same dtypes and shapes)."""
    return {k: torch.from_numpy(np.array(v, dtype=SAMPLE_FIELDS[k][0])) for k, v in sample.items()}


class ObjectSamples(Dataset):
    """The samples of one object in one split of a BOP dataset.

    dataset: a :class:`~rcvbench.data.bop.BopDataset`.  split: e.g. ``"train"``.
    obj_id: the target object.  data_cfg: N (``n_points``), M (``n_foreground``), K and the
    keypoint strategy, ``min_visib_fract``, ``max_frames``.  seed: the run seed.
    cache_dir: folder for the on-disk cache (None: build every sample on access).
    targets_only: keep only frames listed in ``test_targets_bop19.json`` (BOP19 test).

    Attributes: ``model`` (ObjectModel), ``keypoints_model`` (K, 3) float32 model-frame
    metres, ``keys`` [(scene_id, im_id)] in order, ``skipped`` Counter of frames left out by
    reason (``object_not_visible``, ``below_min_visib_fract``, ``beyond_max_frames``),
    ``cache_key`` (hex digest) and ``cache_path`` (folder, or None).
    ``dataset[i]`` is a dict of tensors (see :func:`build_sample`); use :func:`collate`.
    """

    def __init__(
        self,
        dataset,
        split: str,
        obj_id: int,
        data_cfg: DataConfig,
        seed: int,
        cache_dir: str | Path | None = None,
        targets_only: bool = False,
    ):
        self.dataset, self.split, self.obj_id = dataset, split, int(obj_id)
        self.cfg, self.seed = data_cfg, int(seed)
        self.model = dataset.model(self.obj_id)  # DatasetError for an unknown object
        self.keypoints_model = select_keypoints(
            self.model,
            k=data_cfg.n_keypoints,
            strategy=data_cfg.keypoint_strategy,
            scale=data_cfg.keypoint_scale,
        )
        self.keys, self.skipped = self._index(targets_only)
        self.cache_key = self._cache_key()
        self.cache_path = None
        if cache_dir is not None:
            self.cache_path = Path(cache_dir) / f"{split}-obj{self.obj_id:06d}-{self.cache_key}"
        self.cache_hits = 0  # samples read from the cache by this process (for tests/logs)

    def _index(self, targets_only: bool) -> tuple[list[tuple[int, int]], Counter]:
        """Frames with a visible instance of the object, and why the others were left out."""
        ds, split, obj, cfg = self.dataset, self.split, [self.obj_id], self.cfg
        any_visible = ds.frame_keys(split, None, 0.0, targets_only)
        visible = ds.frame_keys(split, obj, 0.0, targets_only)
        keys = ds.frame_keys(split, obj, cfg.min_visib_fract, targets_only)
        skipped = Counter(
            {
                "object_not_visible": len(any_visible) - len(visible),
                "below_min_visib_fract": len(visible) - len(keys),
            }
        )
        if not keys:
            need = f" with visib_fract >= {cfg.min_visib_fract}" if cfg.min_visib_fract else ""
            raise DatasetError(
                f"{Path(ds.root) / split}: object {self.obj_id} has no visible "
                f"instance{need} in split {split!r}"
            )
        if 0 < cfg.max_frames < len(keys):
            pick = np.unique(np.linspace(0, len(keys) - 1, cfg.max_frames).round().astype(int))
            skipped["beyond_max_frames"] = len(keys) - len(pick)
            keys = [keys[i] for i in pick]
        return keys, +skipped

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return to_tensors(self.sample(i))

    def sample(self, i: int) -> dict[str, np.ndarray]:
        """Sample ``i`` as numpy arrays: from the cache if a good file exists, else built."""
        scene_id, im_id = self.keys[i]
        path = None
        if self.cache_path is not None:
            path = self.cache_path / f"{scene_id:06d}_{im_id:06d}{samplefile.SUFFIX}"
            cached = self._read_cache(path)
            if cached is not None:
                self.cache_hits += 1
                return cached
        sample = self._build(scene_id, im_id)
        if path is not None:
            samplefile.write(path, self.cache_key, sample)
        return sample

    def _build(self, scene_id: int, im_id: int) -> dict[str, np.ndarray]:
        frame = self.dataset.frame(self.split, scene_id, im_id)
        mine = [
            inst
            for inst in frame.instances
            if inst.obj_id == self.obj_id
            and inst.px_count_visib > 0
            and inst.visib_fract >= self.cfg.min_visib_fract
        ]
        if not mine:  # the index said otherwise: the files changed underneath us
            raise DatasetError(
                f"{Path(self.dataset.root) / self.split} scene {scene_id} image "
                f"{im_id}: object {self.obj_id} is no longer visible"
            )
        target = max(mine, key=lambda inst: (inst.px_count_visib, -inst.gt_index))
        mask = self.dataset.load_mask(target)
        labels_mask = mask.copy()
        for inst in mine:
            if inst is not target:
                labels_mask |= self.dataset.load_mask(inst)
        gen = sample_generator(self.seed, self.split, scene_id, im_id, self.obj_id)
        return build_sample(
            frame,
            target,
            mask,
            labels_mask,
            self.keypoints_model,
            self.cfg.n_points,
            self.cfg.n_foreground,
            gen,
        )

    # --- cache

    def _cache_key(self) -> str:
        """``config.digest`` of the samples scope, with the dataset files' identity, split,
        object and seed (a built sample depends on nothing else)."""
        return digest(
            self.cfg,
            SAMPLES,
            root=str(Path(self.dataset.root).resolve()),
            split=self.split,
            obj_id=self.obj_id,
            seed=self.seed,
            files=self._fingerprint(),
        )

    def _fingerprint(self) -> list[tuple[str, int, int]]:
        """(name, size, mtime_ns) of the annotation files, so a regenerated dataset in the
        same folder does not reuse stale samples (images are not stat'ed: too many)."""
        root = Path(self.dataset.root)
        files = [
            root / "models" / "models_info.json",
            root / "models" / f"obj_{self.obj_id:06d}.ply",
        ]
        files += sorted((root / self.split).glob("*/scene_*.json"))
        out = []
        for f in files:
            if f.exists():
                st = f.stat()
                out.append((str(f.relative_to(root)), st.st_size, st.st_mtime_ns))
        return out

    def _read_cache(self, path: Path) -> dict[str, np.ndarray] | None:
        """The cached sample, or None if missing, truncated, corrupt or not ours."""
        arrays = samplefile.read(path, self.cache_key)  # the CRC catches flipped bytes
        if arrays is None or set(arrays) != set(SAMPLE_FIELDS):
            return None
        sample = {k: arrays[k] for k in SAMPLE_FIELDS}
        dims = {"N": self.cfg.n_points, "M": self.cfg.n_foreground, "K": self.cfg.n_keypoints}
        for k, (dtype, shape) in SAMPLE_FIELDS.items():
            want = tuple(dims.get(d, d) for d in shape)
            if sample[k].dtype != dtype or sample[k].shape != want:
                return None
        return sample


__all__ = [
    "ObjectSamples",
    "build_sample",
    "collate",
    "to_tensors",
    "radii_to_keypoints",
    "normalisation_of",
    "sample_generator",
    "SAMPLE_FIELDS",
]
