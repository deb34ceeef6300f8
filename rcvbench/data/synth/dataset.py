"""The whole dataset: :func:`generate` writes it (into ``<out>.tmp``, renamed when complete),
:func:`ensure` only when it is not there yet, :func:`dataset_id` names it."""

from __future__ import annotations

import json
import os
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rcvbench.config import DATASET, SynthConfig, digest
from rcvbench.data.synth.bop_files import _write, json_text, models_info, ply_bytes
from rcvbench.data.synth.camera import CX, CY, DEPTH_SCALE, FX, FY, HEIGHT, WIDTH
from rcvbench.data.synth.levels import level, train_style
from rcvbench.data.synth.objects import SynthObject, make_object
from rcvbench.data.synth.scenes import _write_scene
from rcvbench.errors import ConfigError, DatasetError
from rcvbench.progress import progress_bar

TARGET_MIN_VISIB = 0.1  # BOP'19 targets: instances at least 10 % visible
_INCOMPLETE = ".rcvbench_synth_incomplete"
_MARKER = "synth_info.json"


@dataclass
class SynthReport:
    """What ``generate`` wrote and how fast. splits: name -> counts and visib_fract stats."""

    out: str
    seed: int
    noise: bool
    frames: int
    seconds: float
    objects: list[dict[str, Any]]
    splits: dict[str, dict[str, Any]]

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("inf")


def _prepare_out(out: Path) -> Path:
    """The temporary folder to write into; refuses to replace what synth did not write."""
    if out.exists() and not (out / _MARKER).exists() and (not out.is_dir() or any(out.iterdir())):
        raise DatasetError(
            f"{out}: exists and is not an rcvbench synthetic dataset "
            f"(no {_MARKER}); refusing to overwrite it"
        )
    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        if not (tmp / _INCOMPLETE).exists():
            raise DatasetError(
                f"{tmp}: exists and was not left by an interrupted synth; "
                "remove it or choose another --out"
            )
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    (tmp / _INCOMPLETE).write_text("written by rcvbench synth; incomplete until renamed\n")
    return tmp


def _finish(tmp: Path, out: Path) -> None:
    (tmp / _INCOMPLETE).unlink()
    if out.exists():
        old = out.with_name(out.name + ".old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old)
    else:
        os.replace(tmp, out)


def dataset_id(cfg: SynthConfig, seed: int) -> str:
    """12-hex id of the dataset ``(cfg, seed)`` generates (``config.digest`` of its scope)."""
    return digest(cfg, DATASET, seed=seed)


def is_current(out: str | Path, cfg: SynthConfig, seed: int) -> bool:
    """Whether ``out`` is a complete synthetic dataset written with this config and seed."""
    try:
        info = json.loads((Path(out) / _MARKER).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(info, dict) and info.get("dataset_id") == dataset_id(cfg, seed)


def ensure(
    out: str | Path, cfg: SynthConfig, seed: int, progress: bool = True
) -> SynthReport | None:
    """Generate the dataset into ``out`` unless it is already there; the report if it ran.

    The one way every stage (training, ablation stores, the demo) gets its synthetic data.
    """
    if is_current(out, cfg, seed):
        return None
    return generate(out, cfg, seed, progress=progress)


def generate(out: str | Path, cfg: SynthConfig, seed: int, progress: bool = True) -> SynthReport:
    """Write the synthetic BOP dataset to ``out`` and report what was written and how fast."""
    out = Path(out)
    if cfg.objects_per_scene > cfg.n_objects or cfg.n_objects < 1:
        raise ConfigError(
            f"synth: objects_per_scene = {cfg.objects_per_scene} must lie in "
            f"[1, n_objects = {cfg.n_objects}]"
        )
    start = time.perf_counter()
    tmp = _prepare_out(out)
    objects = [make_object(i) for i in range(1, cfg.n_objects + 1)]
    for o in objects:
        ply = ply_bytes(o.vertices, o.normals, o.faces, f"rcvbench synthetic object {o.name} (mm)")
        (tmp / "models").mkdir(exist_ok=True)
        _write(tmp / "models" / f"obj_{o.obj_id:06d}.ply", ply)
    (tmp / "models/models_info.json").write_text(json_text(models_info(objects)))
    camera = {
        "cx": CX,
        "cy": CY,
        "depth_scale": DEPTH_SCALE,
        "fx": FX,
        "fy": FY,
        "height": HEIGHT,
        "width": WIDTH,
    }
    (tmp / "camera.json").write_text(json.dumps(camera, indent=2, sort_keys=True) + "\n")

    lvl = level(cfg.level)
    train = [train_style(lvl, cfg.train_like_test, i) for i in range(cfg.train_scenes)]
    plan = [
        ("train", train, cfg.train_frames_per_scene),
        ("test", [lvl.test] * cfg.test_scenes, cfg.test_frames_per_scene),
    ]
    n_total = sum(len(styles) * f for _, styles, f in plan)
    stats: dict[str, dict[str, Any]] = {}
    targets: list[dict[str, int]] = []
    bar = progress_bar(n_total, "synth", enabled=progress, unit="frame")  # a log: 10 % lines
    with ThreadPoolExecutor(max_workers=2) as pool:
        for split_index, (split, styles, n_frames) in enumerate(plan):
            fracs: list[float] = []
            like_test: list[float] = []  # the training scenes in the test style
            for scene_id, style in enumerate(styles):
                found = _write_scene(
                    tmp / split / f"{scene_id:06d}",
                    objects,
                    cfg,
                    style,
                    n_frames,
                    (seed, split_index, scene_id),
                    pool,
                    bar,
                )
                for im_id, obj_id, vf in found:
                    fracs.append(vf)
                    if split == "train" and style is lvl.test:
                        like_test.append(vf)
                    if split == "test" and vf >= TARGET_MIN_VISIB:
                        targets.append(
                            {
                                "im_id": im_id,
                                "inst_count": 1,
                                "obj_id": obj_id,
                                "scene_id": scene_id,
                            }
                        )
            stats[split] = _split_stats(len(styles), len(styles) * n_frames, fracs)
            n_like = sum(style is lvl.test for style in styles)
            if split == "train" and n_like and lvl.test_differs:
                stats["train, test style"] = _split_stats(n_like, n_like * n_frames, like_test)
    bar.close()
    targets.sort(key=lambda t: (t["scene_id"], t["im_id"], t["obj_id"]))
    (tmp / "test_targets_bop19.json").write_text(
        "[\n" + ",\n".join("  " + json.dumps(t, sort_keys=True) for t in targets) + "\n]\n"
    )
    report_objects = [
        {
            "id": o.obj_id,
            "name": o.name,
            "diameter_mm": round(o.diameter, 1),
            "symmetry": _sym_kind(o),
        }
        for o in objects
    ]
    info = {
        "generator": "rcvbench.data.synth",
        "dataset_id": dataset_id(cfg, seed),
        "seed": seed,
        "synth": asdict(cfg),
        "objects": report_objects,
    }
    (tmp / _MARKER).write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    _finish(tmp, out)
    return SynthReport(
        str(out), seed, cfg.noise, n_total, time.perf_counter() - start, report_objects, stats
    )


def _sym_kind(o: SynthObject) -> str:
    kinds = [
        k
        for k, v in (("discrete", o.symmetries_discrete), ("continuous", o.symmetries_continuous))
        if v
    ]
    return "+".join(kinds) or "none"


def _split_stats(scenes: int, frames: int, fracs: list[float]) -> dict[str, Any]:
    v = np.asarray(fracs, np.float64)
    s: dict[str, Any] = {"scenes": scenes, "frames": frames, "instances": len(v)}
    if len(v):
        s.update(
            visib_min=float(v.min()),
            visib_mean=float(v.mean()),
            visib_median=float(np.median(v)),
            below_half=int((v < 0.5).sum()),
            invisible=int((v == 0).sum()),
        )
    return s


def format_report(report: SynthReport) -> str:
    """The summary ``rcvbench synth`` prints."""
    lines = [
        f"wrote {report.out}  (seed {report.seed}, noise {'on' if report.noise else 'off'})",
        f"{report.frames} frames in {report.seconds:.1f} s = {report.frames_per_s:.1f} frames/s",
        "",
        "objects",
    ]
    for o in report.objects:
        lines.append(
            f"  {o['id']:>3}  {o['name']:<12} {o['diameter_mm']:>6.1f} mm  {o['symmetry']}"
        )
    lines += ["", "splits"]
    width = max((len(name) for name in report.splits), default=0)
    for name, s in report.splits.items():
        line = (
            f"  {name:<{width}} {s['scenes']:>3} scenes {s['frames']:>5} frames "
            f"{s['instances']:>6} instances"
        )
        if s["instances"]:
            line += (
                f"   visib_fract min {s['visib_min']:.2f} median {s['visib_median']:.2f} "
                f"mean {s['visib_mean']:.2f}, {s['below_half']} below 0.5, "
                f"{s['invisible']} hidden"
            )
        lines.append(line)
    return "\n".join(lines)
