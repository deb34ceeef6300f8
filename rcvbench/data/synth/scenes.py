"""One scene of a split: lay it out, render every frame from a viewpoint that shows every
target, write its depth and mask PNGs and its three BOP JSON files."""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from rcvbench.config import SynthConfig
from rcvbench.data.synth.bop_files import _floats, _write, json_text, png_bytes
from rcvbench.data.synth.camera import DEPTH_SCALE, K_LINEMOD
from rcvbench.data.synth.layout import layout_scene, sample_camera
from rcvbench.data.synth.levels import VIEW_TRIES, SplitStyle
from rcvbench.data.synth.objects import SynthObject
from rcvbench.data.synth.render import Render, SceneRenderer, mask_bbox
from rcvbench.data.synth.sensor import sensor_depth
from rcvbench.errors import ConfigError


def _write_scene(
    d: Path,
    objects: list[SynthObject],
    cfg: SynthConfig,
    style: SplitStyle,
    n_frames: int,
    key: tuple[int, int, int],
    pool: ThreadPoolExecutor,
    bar,
) -> list[tuple[int, int, float]]:
    """One scene: lay it out, render every frame, write images and the three JSONs.

    PNGs are encoded and written by ``pool`` while the next frame renders.
    Returns (im_id, obj_id, visib_fract) of every target instance.
    """
    rng = np.random.default_rng(list(key))
    placed = layout_scene(objects, cfg, style, rng)
    renderer = SceneRenderer(placed)
    targets = [k for k, p in enumerate(placed) if p.obj_id > 0]
    for sub in ("depth", "mask", "mask_visib"):
        (d / sub).mkdir(parents=True, exist_ok=True)
    scene_camera, scene_gt, scene_gt_info = {}, {}, {}
    found: list[tuple[int, int, float]] = []
    pending: list[Future] = []
    for im_id in range(n_frames):
        frame_rng = np.random.default_rng([*key, im_id])
        R_w2c, t_w2c, r, silhouettes = _view(renderer, targets, style, cfg.noise, frame_rng, d)
        depth = sensor_depth(r, cfg.noise, frame_rng)
        pending.append(pool.submit(_write_png, d / f"depth/{im_id:06d}.png", depth))
        scene_camera[im_id] = {
            "cam_K": _floats(K_LINEMOD, 8),
            "depth_scale": DEPTH_SCALE,
            "cam_R_w2c": _floats(R_w2c, 10),
            "cam_t_w2c": _floats(t_w2c * 1000, 6),
        }
        scene_gt[im_id], scene_gt_info[im_id] = [], []
        for gt_id, k in enumerate(targets):
            gt, info, mask, visib = _annotate(renderer, k, R_w2c, t_w2c, r, depth, silhouettes[k])
            scene_gt[im_id].append(gt)
            scene_gt_info[im_id].append(info)
            found.append((im_id, gt["obj_id"], info["visib_fract"]))
            name = f"{im_id:06d}_{gt_id:06d}.png"
            pending.append(pool.submit(_write_png, d / "mask" / name, mask))
            pending.append(pool.submit(_write_png, d / "mask_visib" / name, visib))
        pending = _drain(pending, limit=64)
        bar.update(1)
    _drain(pending, limit=0)
    (d / "scene_camera.json").write_text(json_text(scene_camera))
    (d / "scene_gt.json").write_text(json_text(scene_gt))
    (d / "scene_gt_info.json").write_text(json_text(scene_gt_info))
    return found


def _view(
    renderer: SceneRenderer,
    targets: list[int],
    style: SplitStyle,
    incidence: bool,
    rng: np.random.Generator,
    where: Path,
):
    """A viewpoint of the scene that shows every target at least ``style.min_visib``.

    Returns R_w2c, t_w2c, the render and {target: silhouette} (see
    :meth:`SceneRenderer.silhouette`). Views are drawn from ``rng`` until one passes (one
    draw when ``min_visib`` is 0); ConfigError after VIEW_TRIES.
    """
    others = [p for p in renderer.placed if p.obj_id == 0]
    for _ in range(VIEW_TRIES):
        R_w2c, t_w2c = sample_camera([renderer.placed[k] for k in targets], others, style, rng)
        r = renderer.render(R_w2c, t_w2c, incidence=incidence)
        sil = {k: renderer.silhouette(k, R_w2c, t_w2c, r) for k in targets}
        if style.min_visib <= 0 or all(
            _visib_fract(r, k, sil[k][1]) >= style.min_visib for k in targets
        ):
            return R_w2c, t_w2c, r, sil
    raise ConfigError(
        f"synth: {where}: no view in {VIEW_TRIES} shows every target at least "
        f"{style.min_visib:.0%} visible; lower synth.objects_per_scene or "
        "synth.distractors_per_scene"
    )


def _visib_fract(r: Render, k: int, px_all: int) -> float:
    """BOP's visib_fract of item k: visible pixels over its whole silhouette's."""
    return int(np.count_nonzero(r.inst == k)) / px_all if px_all else 0.0


def _annotate(
    renderer: SceneRenderer, k: int, R_w2c, t_w2c, r: Render, depth: np.ndarray, silhouette
):
    """scene_gt and scene_gt_info entries of placed item k, and its mask and mask_visib.

    silhouette: (mask, px_count_all, bbox_obj) of k alone (SceneRenderer.silhouette).
    Masks are (H, W) uint8 0/255 as BOP stores them.
    """
    p = renderer.placed[k]
    R, t = R_w2c @ p.R, R_w2c @ p.t + t_w2c  # model to camera
    gt = {"cam_R_m2c": _floats(R, 10), "cam_t_m2c": _floats(t * 1000, 6), "obj_id": p.obj_id}
    mask, px_all, bbox_obj = silhouette
    visib = r.inst == k
    n_visib = int(np.count_nonzero(visib))
    info = {
        "bbox_obj": bbox_obj,
        "bbox_visib": mask_bbox(visib),
        "px_count_all": px_all,
        "px_count_valid": int(np.count_nonzero(depth[mask])),
        "px_count_visib": n_visib,
        "visib_fract": round(n_visib / px_all, 6) if px_all else 0.0,
    }
    return gt, info, mask.astype(np.uint8) * 255, visib.astype(np.uint8) * 255


def _write_png(path: Path, image: np.ndarray) -> None:
    _write(path, png_bytes(image))


def _drain(pending: list[Future], limit: int) -> list[Future]:
    """Wait for the oldest writes until at most ``limit`` are in flight (bounds memory)."""
    while len(pending) > limit:
        pending.pop(0).result()
    return pending
