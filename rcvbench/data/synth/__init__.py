"""Generate a synthetic BOP dataset that exercises what LM-O exercises, with no download.

``generate(out, cfg, seed)`` writes, in BOP's scenewise layout (see ``data.bop``)::

    camera.json  models/models_info.json  models/obj_XXXXXX.ply  test_targets_bop19.json
    train/<scene>/... test/<scene>/...   scene_camera.json scene_gt.json scene_gt_info.json
                                         depth/<im>.png mask/<im>_<gt>.png mask_visib/...
    synth_info.json                      seed and config that made it (rcvbench's own)

What is in it:

- Objects: textureless compound meshes built from open3d primitives (boxes, cylinders,
  spheres, ellipsoids, cones, tori), shaped and sized like LINEMOD objects (diameters
  100-260 mm). obj 1 ("driller") is asymmetric; obj 2 ("can") is a body of revolution
  (continuous symmetry about z); obj 3 ("glue") has one discrete symmetry (180 deg about
  z). Objects beyond the eight recipes are random compounds (seeded by their obj_id).
  The objects do not depend on the seed; the scenes do.
- Scenes: ``objects_per_scene`` target objects (obj 1 always among them, as every LM-O
  object is in every LM-O image) and ``distractors_per_scene`` random primitives resting
  on a 3 m table plane, footprints not overlapping. Each frame is a new viewpoint of the
  same static scene, looking down at the objects, every target's centre in the image and
  0.4-1.5 m away. ``train`` spreads the objects out and looks from 10-80 deg elevation
  (light occlusion, every viewpoint the test split uses, as LM's training sequences
  circle each object); ``test`` packs them together, looks from 10-35 deg and puts the
  camera behind a target's tall neighbour, so objects hide each other as in LM-O
  (visible fractions down to ~0.3 and below).
- Rendering: the LINEMOD camera (640x480, fx 572.4114, fy 573.57043, cx 325.2611,
  cy 242.04899). Depth is the z of the first hit of a ray per pixel through its centre
  (open3d ``RaycastingScene``); the hit's geometry id gives ``mask_visib``. Rays outside
  every object's projected bounding box can only meet the table and are intersected with
  its plane analytically (the tests compare with casting every pixel). ``mask`` and
  ``px_count_all`` come from the object alone, over its projected bounding box on a
  canvas three times the image (as bop_toolkit's calc_gt_info, so truncation by the
  image border lowers ``visib_fract = px_count_visib / px_count_all``); only the pixels
  the full render cannot decide are cast against a scene holding that object alone.
  ``mask_visib`` is exact (first-hit id), where bop_toolkit estimates it by comparing
  depths with a 15 mm tolerance; ``px_count_valid`` counts ``mask`` pixels with depth.
- Sensor model (``cfg.noise``): Kinect-like axial noise sigma(z) = 1.2 mm + 1.9 mm/m^2 *
  (z - 0.4 m)^2 (Nguyen et al. 2012), 1 mm quantisation, and dropouts (depth 0) at depth
  discontinuities (each pixel within one pixel of a jump > 15 mm is dropped with
  probability 0.5) and at grazing incidence (|cos| < 0.15). Without noise the exact depth
  is stored. Depth PNGs use depth_scale 0.1 (0.1 mm per unit, as YCB-V; 6.5 m range), so
  exact depth keeps 0.1 mm resolution and noisy depth sits on the 1 mm grid.

Deterministic in the seed: every random choice draws from a numpy Generator seeded by
(seed, split, scene[, image]); JSON keys are sorted; PNGs are written by
:func:`png_bytes` (pixels only, no timestamps). The dataset is written to ``<out>.tmp``
and renamed to ``<out>`` when complete, so an interrupted run never leaves a dataset that
looks complete; an existing ``<out>`` is replaced only if it is an earlier rcvbench
synthetic dataset (it holds ``synth_info.json``). :func:`is_current` tells whether
``<out>`` already holds the dataset a (config, seed) would write.

Modules, in the order a dataset is made: :mod:`~rcvbench.data.synth.camera`,
:mod:`~rcvbench.data.synth.levels`, :mod:`~rcvbench.data.synth.objects`,
:mod:`~rcvbench.data.synth.layout` (scenes and viewpoints), :mod:`~rcvbench.data.synth.render`,
:mod:`~rcvbench.data.synth.sensor`, and the BOP writer: :mod:`~rcvbench.data.synth.bop_files`
(file formats), :mod:`~rcvbench.data.synth.scenes` (one scene's files) and
:mod:`~rcvbench.data.synth.dataset` (the whole dataset, its id and report).
"""

from rcvbench.data.synth.bop_files import json_text, models_info, ply_bytes, png_bytes
from rcvbench.data.synth.camera import CX, CY, DEPTH_SCALE, FX, FY, HEIGHT, K_LINEMOD, WIDTH
from rcvbench.data.synth.dataset import (
    TARGET_MIN_VISIB,
    SynthReport,
    dataset_id,
    ensure,
    format_report,
    generate,
    is_current,
)
from rcvbench.data.synth.layout import (
    OBJ_DISTANCE,
    Placed,
    footprint_cells,
    layout_scene,
    look_at,
    sample_camera,
)
from rcvbench.data.synth.levels import (
    LEVELS,
    TEST,
    TRAIN,
    VIEW_TRIES,
    Level,
    SplitStyle,
    level,
    train_style,
)
from rcvbench.data.synth.objects import RECIPES, SynthObject, diameter_of, make_object, part
from rcvbench.data.synth.render import Render, SceneRenderer, mask_bbox, pixel_rays, pixel_xy
from rcvbench.data.synth.sensor import depth_edges, kinect_sigma, sensor_depth

__all__ = [
    "generate",
    "is_current",
    "ensure",
    "dataset_id",
    "format_report",
    "SynthReport",
    "TARGET_MIN_VISIB",
    "LEVELS",
    "Level",
    "SplitStyle",
    "TRAIN",
    "TEST",
    "VIEW_TRIES",
    "level",
    "train_style",
    "SynthObject",
    "make_object",
    "part",
    "RECIPES",
    "diameter_of",
    "K_LINEMOD",
    "WIDTH",
    "HEIGHT",
    "FX",
    "FY",
    "CX",
    "CY",
    "DEPTH_SCALE",
    "OBJ_DISTANCE",
    "Placed",
    "footprint_cells",
    "layout_scene",
    "look_at",
    "sample_camera",
    "Render",
    "SceneRenderer",
    "mask_bbox",
    "pixel_xy",
    "pixel_rays",
    "kinect_sigma",
    "depth_edges",
    "sensor_depth",
    "png_bytes",
    "json_text",
    "ply_bytes",
    "models_info",
]
