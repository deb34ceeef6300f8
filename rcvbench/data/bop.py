"""Read BOP datasets in the "scenewise" layout, as LM / LM-O / YCB-V ship them.

A dataset root holds::

    models/models_info.json          diameter, extents, symmetries (millimetres)
    models/obj_000001.ply ...        meshes (millimetres)
    camera.json                      optional dataset-level camera (depth_scale fallback)
    test_targets_bop19.json          optional list of {scene_id, im_id, obj_id, inst_count}
    <split>/<scene:06d>/scene_camera.json   {im_id: {cam_K (9, row-major), depth_scale}}
    <split>/<scene:06d>/scene_gt.json       {im_id: [{cam_R_m2c (9), cam_t_m2c (3, mm), obj_id}]}
    <split>/<scene:06d>/scene_gt_info.json  {im_id: [{visib_fract, px_count_visib, bbox_visib}]}
    <split>/<scene:06d>/depth/<im:06d>.png  uint16, millimetres = value * depth_scale
    <split>/<scene:06d>/mask_visib/<im:06d>_<gt:06d>.png

Millimetres become metres here, once. Reading is lazy: the constructor reads
``models_info.json`` only; meshes are read on first :meth:`BopDataset.model` call, scene
annotations per scene when first needed (a few scenes are kept), images per frame.

Every problem with the files on disk raises :class:`~rcvbench.errors.DatasetError` naming
the path and what was expected. An annotated object that is not visible in a frame is
not an error: :meth:`BopDataset.instances` skips it and counts it in ``skipped``.
"""

from __future__ import annotations

import json
import math
from collections import Counter, OrderedDict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from rcvbench.data.ply import read_ply
from rcvbench.data.types import Frame, Instance, ObjectModel, Symmetry
from rcvbench.errors import DatasetError

MM = 1e-3  # BOP millimetres -> metres
# Parsed scenes kept in memory, bounded by their images (a train_pbr scene holds ~1000, a
# synthetic one 12): training draws frames from every scene at random, so a bound of a few
# scenes re-read and re-checked three JSON files for nearly every frame (~8 ms of a 22 ms
# sample build on the easy level's 200 scenes).
_SCENE_CACHE_IMAGES = 10_000
_TARGETS_FILE = "test_targets_bop19.json"


# --- small readers that name the path on failure ------------------------------------------


def load_json(path: Path, expected: str) -> Any:
    """Parsed JSON of ``path``; DatasetError naming the path and ``expected`` otherwise."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing (expected {expected})") from None
    except OSError as e:
        raise DatasetError(f"{path}: cannot read ({e.strerror}; expected {expected})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise DatasetError(
            f"{path}: malformed JSON ({e.msg} at line {e.lineno}, column {e.colno}; "
            f"expected {expected})"
        ) from None


def _field(d: Any, key: str, path: Path, where: str, kind: str) -> Any:
    """``d[key]`` checked to be ``kind``: 'int', 'number', 'list9', 'list3', 'list16', 'bbox'."""
    if not isinstance(d, dict) or key not in d:
        raise DatasetError(f"{path}: {where} has no key {key!r} (expected {_KIND_TEXT[kind]})")
    v = d[key]
    if not _KIND_CHECK[kind](v):
        raise DatasetError(
            f"{path}: {where}.{key} = {_short(v)} has the wrong type (expected {_KIND_TEXT[kind]})"
        )
    return v


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _is_nums(n: int):
    return lambda v: isinstance(v, list) and len(v) == n and all(_is_num(x) for x in v)


_KIND_CHECK = {
    "int": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": _is_num,
    "list3": _is_nums(3),
    "list9": _is_nums(9),
    "list16": _is_nums(16),
    "bbox": _is_nums(4),
}
_KIND_TEXT = {
    "int": "an integer",
    "number": "a finite number",
    "list3": "a list of 3 numbers",
    "list9": "a list of 9 numbers (row-major 3x3)",
    "list16": "a list of 16 numbers (row-major 4x4)",
    "bbox": "a list of 4 numbers [x, y, w, h]",
}


def _short(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def read_png(path: Path, expected: str) -> np.ndarray:
    """(H, W) array of a single-channel PNG (uint8 or uint16); DatasetError if unreadable."""
    try:
        with Image.open(path) as im:
            im.load()
            arr = np.asarray(im)
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing (expected {expected})") from None
    except (OSError, SyntaxError, ValueError) as e:
        raise DatasetError(
            f"{path}: unreadable or truncated image ({e}; expected {expected})"
        ) from None
    if arr.ndim == 3:  # some masks are stored as RGB; every channel is the same
        arr = arr[..., 0]
    if arr.ndim != 2:
        raise DatasetError(f"{path}: image has shape {arr.shape} (expected {expected})")
    return arr


# --- models_info ---------------------------------------------------------------------------


def _parse_models_info(path: Path) -> dict[int, dict[str, Any]]:
    """obj_id -> {diameter, min_corner, extent, symmetry} in metres."""
    raw = load_json(path, "an object of obj_id -> {diameter, min_x, ..., size_z}")
    if not isinstance(raw, dict) or not raw:
        raise DatasetError(f"{path}: expected a non-empty object of obj_id -> model info")
    out = {}
    for key, d in raw.items():
        try:
            obj_id = int(key)
        except ValueError:
            raise DatasetError(f"{path}: key {key!r} is not an integer obj_id") from None
        where = f"[{key!r}]"
        num = {k: float(_field(d, k, path, where, "number")) for k in _INFO_KEYS}
        discrete = []
        for i, m in enumerate(d.get("symmetries_discrete", [])):
            if not _KIND_CHECK["list16"](m):
                raise DatasetError(
                    f"{path}: {where}.symmetries_discrete[{i}] = {_short(m)} "
                    f"(expected {_KIND_TEXT['list16']})"
                )
            T = np.asarray(m, np.float64).reshape(4, 4)
            T[:3, 3] *= MM
            discrete.append(T)
        continuous = []
        for i, s in enumerate(d.get("symmetries_continuous", [])):
            w = f"{where}.symmetries_continuous[{i}]"
            axis = np.asarray(_field(s, "axis", path, w, "list3"), np.float32)
            offset = np.asarray(_field(s, "offset", path, w, "list3"), np.float32) * MM
            continuous.append((axis, offset.astype(np.float32)))
        out[obj_id] = {
            "diameter": num["diameter"] * MM,
            "min_corner": np.array([num["min_x"], num["min_y"], num["min_z"]], np.float32) * MM,
            "extent": np.array([num["size_x"], num["size_y"], num["size_z"]], np.float32) * MM,
            "symmetry": Symmetry(
                discrete=np.asarray(discrete, np.float32).reshape(-1, 4, 4),
                continuous=tuple(continuous),
            ),
        }
    return dict(sorted(out.items()))


_INFO_KEYS = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z")


# --- the dataset ---------------------------------------------------------------------------


class BopDataset:
    """A BOP dataset on disk (scenewise layout), read lazily.

    root: the dataset folder (holding ``models/``, split folders, optional
        ``test_targets_bop19.json``).
    skipped: Counter of instances :meth:`instances` skipped, keyed by reason
        (``"not_visible"``: px_count_visib == 0; ``"below_min_visib_fract"``).
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(
                f"{self.root}: no such dataset folder (expected a BOP dataset root holding "
                "models/models_info.json)"
            )
        self.models_dir = self.root / "models"
        self._info = _parse_models_info(self.models_dir / "models_info.json")
        self._models: dict[int, ObjectModel] = {}
        self._scenes: OrderedDict[tuple[str, int], dict[int, dict[str, Any]]] = OrderedDict()
        self._camera: dict[str, Any] | None = None
        self.skipped: Counter[str] = Counter()

    def __repr__(self) -> str:
        return f"BopDataset({str(self.root)!r})"

    # --- objects

    def object_ids(self) -> list[int]:
        """The obj_ids of ``models_info.json``, ascending."""
        return list(self._info)

    def _check_ids(self, obj_ids) -> set[int] | None:
        if obj_ids is None:
            return None
        ids = {int(obj_ids)} if isinstance(obj_ids, (int, np.integer)) else set(map(int, obj_ids))
        unknown = sorted(ids - set(self._info))
        if unknown:
            raise DatasetError(
                f"{self.models_dir / 'models_info.json'}: unknown object id "
                f"{', '.join(map(str, unknown))} (known ids: {', '.join(map(str, self._info))})"
            )
        return ids

    def model(self, obj_id: int) -> ObjectModel:
        """The object's mesh (metres) and models_info record; read once, then cached."""
        self._check_ids([obj_id])
        if obj_id not in self._models:
            path = self.models_dir / f"obj_{obj_id:06d}.ply"
            points, normals, faces = read_ply(path)
            info = self._info[obj_id]
            self._models[obj_id] = ObjectModel(
                obj_id=obj_id,
                points=points * np.float32(MM),
                faces=faces,
                normals=normals,
                diameter=info["diameter"],
                extent=info["extent"],
                min_corner=info["min_corner"],
                symmetry=info["symmetry"],
            )
        return self._models[obj_id]

    # --- splits and scenes

    def splits(self) -> list[str]:
        """Split folders present: folders (not ``models*``) holding a scene folder."""
        out = []
        for p in sorted(self.root.iterdir()):
            if p.is_dir() and not p.name.startswith("models") and _scene_dirs(p):
                out.append(p.name)
        return out

    def _split_dir(self, split: str) -> Path:
        d = self.root / split
        if not d.is_dir():
            have = ", ".join(self.splits()) or "none"
            raise DatasetError(f"{d}: no such split folder (splits present: {have})")
        return d

    def scenes(self, split: str) -> list[int]:
        """Scene ids of ``split`` (its 6-digit subfolders), ascending."""
        return [int(p.name) for p in _scene_dirs(self._split_dir(split))]

    def scene_dir(self, split: str, scene_id: int) -> Path:
        return self._split_dir(split) / f"{scene_id:06d}"

    def _scene(self, split: str, scene_id: int) -> dict[int, dict[str, Any]]:
        """im_id -> {"cam": scene_camera entry, "gt": [...], "info": [...]} (checked)."""
        key = (split, scene_id)
        if key in self._scenes:
            self._scenes.move_to_end(key)
            return self._scenes[key]
        d = self.scene_dir(split, scene_id)
        if not d.is_dir():
            raise DatasetError(f"{d}: no such scene folder (scenes: {self.scenes(split)})")
        cams = _per_image(d / "scene_camera.json", "im_id -> {cam_K, depth_scale}")
        gts = _per_image(d / "scene_gt.json", "im_id -> [{cam_R_m2c, cam_t_m2c, obj_id}]")
        infos = _per_image(
            d / "scene_gt_info.json", "im_id -> [{visib_fract, px_count_visib, ...}]"
        )
        scene = {}
        for im_id, gt in gts.items():
            scene[im_id] = self._check_image(d, im_id, cams.get(im_id), gt, infos.get(im_id))
        self._scenes[key] = dict(sorted(scene.items()))
        while len(self._scenes) > 1 and sum(map(len, self._scenes.values())) > _SCENE_CACHE_IMAGES:
            self._scenes.popitem(last=False)
        return self._scenes[key]

    def _check_image(self, d: Path, im_id: int, cam, gt, info) -> dict[str, Any]:
        p_cam, p_gt, p_info = (
            d / n for n in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json")
        )
        if cam is None:
            raise DatasetError(f"{p_cam}: no entry for im_id {im_id} (listed in {p_gt})")
        _field(cam, "cam_K", p_cam, f"[{im_id}]", "list9")
        if not isinstance(gt, list):
            raise DatasetError(f"{p_gt}: [{im_id}] is {_short(gt)} (expected a list of instances)")
        if not isinstance(info, list) or len(info) != len(gt):
            raise DatasetError(
                f"{p_info}: [{im_id}] should be a list of {len(gt)} entries, one per "
                f"instance of {p_gt}"
            )
        for k, (g, i) in enumerate(zip(gt, info)):
            w = f"[{im_id}][{k}]"
            _field(g, "cam_R_m2c", p_gt, w, "list9")
            _field(g, "cam_t_m2c", p_gt, w, "list3")
            _field(g, "obj_id", p_gt, w, "int")
            _field(i, "visib_fract", p_info, w, "number")
            _field(i, "px_count_visib", p_info, w, "int")
            _field(i, "bbox_visib", p_info, w, "bbox")
        return {"cam": cam, "gt": gt, "info": info}

    def _targets(self) -> dict[tuple[int, int], set[int]]:
        """(scene_id, im_id) -> obj_ids listed in test_targets_bop19.json."""
        path = self.root / _TARGETS_FILE
        raw = load_json(path, "a list of {scene_id, im_id, obj_id, inst_count}")
        if not isinstance(raw, list):
            raise DatasetError(
                f"{path}: expected a list of {{scene_id, im_id, obj_id, inst_count}}"
            )
        out: dict[tuple[int, int], set[int]] = {}
        for k, t in enumerate(raw):
            key = tuple(_field(t, n, path, f"[{k}]", "int") for n in ("scene_id", "im_id"))
            out.setdefault(key, set()).add(_field(t, "obj_id", path, f"[{k}]", "int"))
        return out

    # --- frames and instances

    def frame_keys(
        self,
        split: str,
        obj_ids=None,
        min_visib_fract: float = 0.0,
        targets_only: bool = False,
    ) -> list[tuple[int, int]]:
        """(scene_id, im_id) of the frames holding a visible instance of ``obj_ids``.

        An instance matches when its obj_id is in ``obj_ids`` (None: any), it is visible
        (px_count_visib > 0) and visib_fract >= ``min_visib_fract``. ``targets_only`` keeps
        the frames (and objects) of ``test_targets_bop19.json`` only.
        """
        ids = self._check_ids(obj_ids)
        targets = self._targets() if targets_only else None
        keys = []
        for scene_id in self.scenes(split):
            for im_id, ann in self._scene(split, scene_id).items():
                wanted = ids
                if targets is not None:
                    listed = targets.get((scene_id, im_id), set())
                    wanted = listed if ids is None else listed & ids
                if any(
                    _reason(g, i, wanted, min_visib_fract) is None
                    for g, i in zip(ann["gt"], ann["info"])
                ):
                    keys.append((scene_id, im_id))
        return keys

    def frame(self, split: str, scene_id: int, im_id: int) -> Frame:
        """One frame: depth (H, W) float32 metres (read now), K (3, 3), all its instances."""
        ann = self._scene(split, scene_id).get(im_id)
        d = self.scene_dir(split, scene_id)
        if ann is None:
            raise DatasetError(f"{d / 'scene_gt.json'}: no image {im_id} in scene {scene_id}")
        cam = ann["cam"]
        K = np.asarray(cam["cam_K"], np.float32).reshape(3, 3)
        scale = self._depth_scale(cam, d / "scene_camera.json", im_id)
        depth_path = d / "depth" / f"{im_id:06d}.png"
        raw = read_png(depth_path, "a uint16 depth PNG")
        if raw.dtype.kind not in "ui":
            raise DatasetError(f"{depth_path}: depth of type {raw.dtype} (expected uint16)")
        if not raw.any():
            raise DatasetError(f"{depth_path}: depth is zero everywhere (expected valid depth)")
        depth = raw.astype(np.float32) * np.float32(scale * MM)
        instances = tuple(
            self._instance(d, im_id, k, g, i)
            for k, (g, i) in enumerate(zip(ann["gt"], ann["info"]))
        )
        return Frame(split, scene_id, im_id, depth, K, instances)

    def _depth_scale(self, cam: dict, path: Path, im_id: int) -> float:
        if "depth_scale" in cam:
            return float(_field(cam, "depth_scale", path, f"[{im_id}]", "number"))
        if self._camera is None:  # BOP's dataset-level camera.json also states it
            cam_path = self.root / "camera.json"
            self._camera = (
                load_json(cam_path, "{cx, cy, fx, fy, depth_scale, ...}")
                if (cam_path.exists())
                else {}
            )
        if "depth_scale" in self._camera:
            return float(
                _field(self._camera, "depth_scale", self.root / "camera.json", "", "number")
            )
        raise DatasetError(
            f"{path}: [{im_id}] has no key 'depth_scale' and {self.root}/camera.json "
            "gives none (expected millimetres per depth unit)"
        )

    @staticmethod
    def _instance(d: Path, im_id: int, k: int, g: dict, i: dict) -> Instance:
        return Instance(
            obj_id=int(g["obj_id"]),
            gt_index=k,
            R=np.asarray(g["cam_R_m2c"], np.float32).reshape(3, 3),
            t=np.asarray(g["cam_t_m2c"], np.float32) * np.float32(MM),
            visib_fract=float(i["visib_fract"]),
            px_count_visib=int(i["px_count_visib"]),
            bbox_visib=tuple(int(v) for v in i["bbox_visib"]),
            mask_path=str(d / "mask_visib" / f"{im_id:06d}_{k:06d}.png"),
        )

    def frames(self, split: str, obj_ids=None, min_visib_fract: float = 0.0) -> Iterator[Frame]:
        """Frames of :meth:`frame_keys` (same filters), in scene then image order."""
        for scene_id, im_id in self.frame_keys(split, obj_ids, min_visib_fract):
            yield self.frame(split, scene_id, im_id)

    def instances(
        self, split: str, obj_ids=None, min_visib_fract: float = 0.0
    ) -> Iterator[tuple[Frame, Instance]]:
        """(frame, instance) for every visible instance of ``obj_ids`` (None: any).

        Instances with px_count_visib == 0 or visib_fract < ``min_visib_fract`` are skipped
        and counted in ``self.skipped``; a frame is read only if it yields something.
        """
        ids = self._check_ids(obj_ids)
        for scene_id in self.scenes(split):
            for im_id, ann in self._scene(split, scene_id).items():
                keep = []
                for k, (g, i) in enumerate(zip(ann["gt"], ann["info"])):
                    reason = _reason(g, i, ids, min_visib_fract)
                    if reason is None:
                        keep.append(k)
                    elif reason != "other_object":
                        self.skipped[reason] += 1
                if keep:
                    frame = self.frame(split, scene_id, im_id)
                    for k in keep:
                        yield frame, frame.instances[k]

    def load_mask(self, instance: Instance) -> np.ndarray:
        """(H, W) bool visible mask of ``instance`` (its ``mask_visib`` PNG)."""
        return read_png(Path(instance.mask_path), "a single-channel mask PNG") > 0

    # --- summary

    def info(self) -> dict[str, Any]:
        """Objects and per-split counts and visibility statistics (annotations only)."""
        objects = []
        for obj_id, d in self._info.items():
            s = d["symmetry"]
            kind = "+".join(
                k
                for k, v in (("discrete", len(s.discrete)), ("continuous", len(s.continuous)))
                if v
            )
            objects.append(
                {
                    "id": obj_id,
                    "diameter": d["diameter"],
                    "symmetric": s.is_symmetric,
                    "symmetry": kind or "none",
                }
            )
        splits = {}
        for split in self.splits():
            scenes = self.scenes(split)
            n_frames, fracs = 0, []
            for scene_id in scenes:
                ann = self._scene(split, scene_id)
                n_frames += len(ann)
                fracs += [float(i["visib_fract"]) for a in ann.values() for i in a["info"]]
            v = np.asarray(fracs, np.float64)
            stats = {}
            if len(v):
                q = np.quantile(v, [0.1, 0.25, 0.5, 0.75, 0.9])
                stats = {
                    "min": float(v.min()),
                    "mean": float(v.mean()),
                    "q10": float(q[0]),
                    "q25": float(q[1]),
                    "q50": float(q[2]),
                    "q75": float(q[3]),
                    "q90": float(q[4]),
                    "max": float(v.max()),
                }
            splits[split] = {
                "scenes": len(scenes),
                "frames": n_frames,
                "instances": len(v),
                "invisible": int((v <= 0).sum()),
                "visib_fract": stats,
            }
        targets = self.root / _TARGETS_FILE
        n_targets = len(load_json(targets, "a list")) if targets.exists() else None
        return {
            "root": str(self.root),
            "objects": objects,
            "splits": splits,
            "test_targets": n_targets,
        }


def _scene_dirs(split_dir: Path) -> list[Path]:
    return sorted(p for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit())


def _per_image(path: Path, expected: str) -> dict[int, Any]:
    raw = load_json(path, expected)
    if not isinstance(raw, dict):
        raise DatasetError(f"{path}: top level is {type(raw).__name__} (expected {expected})")
    out = {}
    for k, v in raw.items():
        try:
            out[int(k)] = v
        except ValueError:
            raise DatasetError(f"{path}: key {k!r} is not an integer im_id") from None
    return out


def _reason(g: dict, i: dict, ids: set[int] | None, min_visib_fract: float) -> str | None:
    """None if the instance matches; else why not (other_object / not_visible / below_...)."""
    if ids is not None and int(g["obj_id"]) not in ids:
        return "other_object"
    if int(i["px_count_visib"]) <= 0:
        return "not_visible"
    if float(i["visib_fract"]) < min_visib_fract:
        return "below_min_visib_fract"
    return None


def format_info(info: dict[str, Any]) -> str:
    """The ``rcvbench info`` table: objects, then one row per split."""
    lines = [
        f"dataset {info['root']}",
        "",
        "objects",
        f"  {'id':>4}  {'diameter mm':>11}  symmetry",
    ]
    for o in info["objects"]:
        lines.append(f"  {o['id']:>4}  {o['diameter'] * 1000:>11.1f}  {o['symmetry']}")
    head = (
        f"  {'split':<12} {'scenes':>6} {'frames':>7} {'instances':>9} {'invisible':>9}"
        f"  visib_fract min / q10 / median / mean"
    )
    lines += ["", "splits", head]
    for name, s in info["splits"].items():
        v = s["visib_fract"]
        vis = f"{v['min']:.2f} / {v['q10']:.2f} / {v['q50']:.2f} / {v['mean']:.2f}" if v else "-"
        lines.append(
            f"  {name:<12} {s['scenes']:>6} {s['frames']:>7} {s['instances']:>9} "
            f"{s['invisible']:>9}  {vis}"
        )
    if not info["splits"]:
        lines.append("  (no split folders)")
    if info.get("test_targets") is not None:
        lines += ["", f"test targets (test_targets_bop19.json): {info['test_targets']}"]
    return "\n".join(lines)


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"  # an IEND chunk: length 0, type, CRC


def truncated_pngs(dataset: BopDataset) -> tuple[int, list[Path]]:
    """(PNGs looked at, those truncated) among every scene's depth/ and mask_visib/ images
    (BOP's scenewise layout). Reads 8 bytes at each end of a file, not the image, so it
    stays fast on a large dataset; training decodes them and stops at a bad one."""
    n, bad = 0, []
    for split in dataset.splits():
        for scene_id in dataset.scenes(split):
            d = dataset.scene_dir(split, scene_id)
            for png in sorted([*d.glob("depth/*.png"), *d.glob("mask_visib/*.png")]):
                n += 1
                with open(png, "rb") as f:
                    head = f.read(8)
                    size = f.seek(0, 2)
                    f.seek(max(size - len(_PNG_END), 0))
                    tail = f.read()
                if head != _PNG_SIGNATURE or tail != _PNG_END:
                    bad.append(png)
    return n, bad


__all__ = [
    "BopDataset",
    "format_info",
    "truncated_pngs",
    "read_png",
    "load_json",
    "MM",
]
