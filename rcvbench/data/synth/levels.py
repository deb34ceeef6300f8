"""Difficulty levels of the built-in dataset: how each split's scenes are laid out and viewed
(``synth.level``: easy, medium, lmo)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from rcvbench.errors import ConfigError


@dataclass(frozen=True)
class SplitStyle:
    """How a split's scenes are laid out and viewed (distances in metres, angles degrees)."""

    spread: float  # objects are placed within this radius of the table centre (grows if full)
    gap: float  # minimum clearance between object footprints
    elevation: tuple[float, float]  # camera elevation above the table plane
    distance: tuple[float, float]  # camera distance to the look-at point
    upright: float  # probability an object stands in its natural pose (else on a side)
    occlude: float  # probability a view is aimed so that some target hides behind another
    roll: tuple[float, float] = (-15.0, 15.0)  # camera roll about its optical axis
    # Every target of a frame at least this visible (visib_fract, truncation included): a
    # view that misses it is drawn again (up to VIEW_TRIES times, then the scene is refused).
    min_visib: float = 0.0


@dataclass(frozen=True)
class Level:
    """A difficulty level of the built-in dataset: how its train and test splits look."""

    name: str
    train: SplitStyle
    test: SplitStyle
    purpose: str

    @property
    def test_differs(self) -> bool:
        """Whether the test split is laid out or viewed unlike the training split."""
        return self.test != self.train


# easy: does the pipeline learn at all (minutes on a CPU). Upright targets (yaw free), seen
# from 20-60 deg at 0.5-1.0 m, spread apart, no aimed occlusion, every target >= 70 %
# visible; the test split is drawn from the training distribution.
_EASY = SplitStyle(
    spread=0.12,
    gap=0.06,
    elevation=(20, 60),
    distance=(0.5, 1.0),
    upright=1.0,
    occlude=0.0,
    roll=(-5.0, 5.0),
    min_visib=0.7,
)
# medium: CPU ablations. Between the two: mostly upright, tighter layout, views wider in
# elevation and distance, half of them aimed so that a target hides behind a neighbour,
# every target >= 40 % visible; test drawn from the training distribution.
_MEDIUM = SplitStyle(
    spread=0.08,
    gap=0.02,
    elevation=(15, 70),
    distance=(0.55, 1.15),
    upright=0.8,
    occlude=0.5,
    min_visib=0.4,
)
# lmo: LM-O-like. Training views spread out, from 10-80 deg (every viewpoint the test split
# uses); test views packed together, low, behind a target's tall neighbour (visible
# fractions down to ~0.3 and below).
TRAIN = SplitStyle(
    spread=0.20,
    gap=0.04,
    elevation=(10, 80),
    distance=(0.6, 1.1),
    upright=0.6,
    occlude=0.0,
)
TEST = SplitStyle(
    spread=0.03,
    gap=0.0,
    elevation=(10, 35),
    distance=(0.65, 1.2),
    upright=0.7,
    occlude=1.0,
)
LEVELS = {
    "easy": Level("easy", _EASY, _EASY, "does the pipeline learn (CPU, minutes)"),
    "medium": Level("medium", _MEDIUM, _MEDIUM, "CPU ablations that separate by ADD(S)"),
    "lmo": Level("lmo", TRAIN, TEST, "LM-O-like occlusion and clutter (GPU budgets)"),
}
VIEW_TRIES = 40


def level(name: str) -> Level:
    """The named difficulty level (``synth.level``); ConfigError for an unknown one."""
    if name not in LEVELS:
        raise ConfigError(
            f"synth.level: unknown level {name!r} (expected one of {', '.join(LEVELS)})"
        )
    return LEVELS[name]


def train_style(lvl: Level, like_test: float, scene_id: int) -> SplitStyle:
    """How training scene ``scene_id`` is laid out and viewed: the level's test style for an
    evenly spread share ``like_test`` of the scene ids (``synth.train_like_test``), its
    training style for the rest."""
    if math.floor((scene_id + 1) * like_test) > math.floor(scene_id * like_test):
        return lvl.test
    return lvl.train
