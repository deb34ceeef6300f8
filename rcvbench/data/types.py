"""The records that flow out of ``data.bop``: object models, instances and frames.

Units are metres and radians; BOP's millimetres are converted once, in ``data.bop``.
Poses are model-to-camera: ``x_cam = R @ x_model + t``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rcvbench.data.surface import sample_surface
from rcvbench.errors import InputError


@dataclass(frozen=True)
class Symmetry:
    """An object's symmetries as BOP's ``models_info.json`` states them.

    discrete: (S, 4, 4) model-frame transforms (translation in metres) that map the
        object onto itself; may be empty.
    continuous: list of (axis (3,), offset (3,) metres) rotation axes; may be empty.
    """

    discrete: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4), np.float32))
    continuous: tuple[tuple[np.ndarray, np.ndarray], ...] = ()

    @property
    def is_symmetric(self) -> bool:
        return len(self.discrete) > 0 or len(self.continuous) > 0


@dataclass(frozen=True)
class ObjectModel:
    """One object of a dataset.

    obj_id: BOP object id.
    points: (P, 3) float32 model vertices in metres (model frame).
    faces: (F, 3) int32 triangle indices, or None if the PLY has no faces.
    normals: (P, 3) float32 vertex normals, or None.
    diameter: metres (models_info ``diameter``).
    extent: (3,) metres (``size_x``, ``size_y``, ``size_z``).
    min_corner: (3,) metres (``min_x``, ``min_y``, ``min_z``).
    symmetry: the object's symmetries.
    """

    obj_id: int
    points: np.ndarray
    faces: np.ndarray | None
    normals: np.ndarray | None
    diameter: float
    extent: np.ndarray
    min_corner: np.ndarray
    symmetry: Symmetry

    @property
    def is_symmetric(self) -> bool:
        return self.symmetry.is_symmetric

    def surface(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) points spread uniformly by area over the mesh, model frame, and their
        (n, 3) unit normals, float64 (:func:`rcvbench.data.surface.sample_surface`, seeded
        with obj_id, computed once per n). A model without faces, or n = 0, gives its
        vertices and normals (None when it has none) as they are."""
        if n == 0 or self.faces is None:
            return self.points, self.normals
        cache = self.__dict__.setdefault("_surface", {})  # frozen: no attribute assignment
        if n not in cache:
            try:
                cache[n] = sample_surface(self.points, self.faces, self.normals, n, self.obj_id)
            except InputError as e:
                raise InputError(f"object {self.obj_id}'s model: {e}") from e
        return cache[n]


@dataclass(frozen=True)
class Instance:
    """One annotated object in one frame.

    gt_index: position in the frame's ``scene_gt.json`` list (names ``mask_visib``).
    R: (3, 3) float32 rotation, model to camera.  t: (3,) float32 translation, metres.
    visib_fract, px_count_visib: from ``scene_gt_info.json``.
    bbox_visib: (x, y, w, h) pixels.
    mask_path: path of ``mask_visib/<im>_<gt>.png`` (loaded on demand).
    """

    obj_id: int
    gt_index: int
    R: np.ndarray
    t: np.ndarray
    visib_fract: float
    px_count_visib: int
    bbox_visib: tuple[int, int, int, int]
    mask_path: str


@dataclass(frozen=True)
class Frame:
    """One image of one scene of a split.

    depth: (H, W) float32 metres, 0 where the sensor gave no value.
    K: (3, 3) float32 camera intrinsics.
    instances: the annotated objects, in ``scene_gt.json`` order.
    """

    split: str
    scene_id: int
    im_id: int
    depth: np.ndarray
    K: np.ndarray
    instances: tuple[Instance, ...]

    @property
    def key(self) -> tuple[int, int]:
        return (self.scene_id, self.im_id)
