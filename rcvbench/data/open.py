"""Opening a run's data: the dataset a config names and the samples training and evaluation
draw from it (``train`` and ``evaluate`` both start here).

A config's dataset is ``cfg.data.root`` (a BOP root) or, when that is empty, the synthetic
dataset generated into ``run_dir/dataset`` from ``cfg.synth`` and ``cfg.seed``. Samples come
from :class:`rcvbench.data.samples.ObjectSamples`, cached in ``run_dir/cache`` unless a
shared cache is named (an ablation store's groups share one).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from torch.utils.data import Dataset

from rcvbench.config import Config

# A source of samples: (split, obj_id) -> torch Dataset of sample dicts (data.samples).
SampleSource = Callable[[str, int], Dataset]


def sample_source(
    cfg: Config,
    run_dir: Path,
    dataset: Any = None,
    progress: bool = True,
    cache_dir: str | os.PathLike[str] | None = None,
) -> SampleSource:
    """(split, obj_id) -> samples, cached in ``cache_dir`` (default ``run_dir/cache``).

    dataset: a ``data.bop.BopDataset``, or a :data:`SampleSource` callable (tests, custom
    data; returned as it is), or None: :func:`open_dataset` of the config.
    """
    if callable(dataset) and not hasattr(dataset, "frame_keys"):
        return dataset
    if dataset is None:
        dataset = open_dataset(cfg, run_dir, progress)
    from rcvbench.data.samples import ObjectSamples

    cache = Path(run_dir) / "cache" if cache_dir is None else Path(cache_dir)

    def source(split: str, obj_id: int) -> Dataset:
        return ObjectSamples(dataset, split, obj_id, cfg.data, seed=cfg.seed, cache_dir=cache)

    return source


def open_dataset(cfg: Config, run_dir: Path, progress: bool = True):
    """``cfg.data.root`` as a BopDataset; empty root -> ``run_dir/dataset``, generated from
    ``cfg.synth`` and ``cfg.seed`` unless that dataset is already there (synth.ensure)."""
    from rcvbench.data.bop import BopDataset

    if cfg.data.root:
        return BopDataset(cfg.data.root)
    from rcvbench.data import synth

    root = run_dir / "dataset"
    synth.ensure(root, cfg.synth, seed=cfg.seed, progress=progress)
    return BopDataset(root)


__all__ = ["SampleSource", "sample_source", "open_dataset"]
