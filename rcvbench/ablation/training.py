"""A group's training: train into its folder unless ``trained.json`` says it is done, and
the facts that file keeps (parameters, peak memory, seconds, adoption, best epochs)."""

from __future__ import annotations

import json
import math
import resource
import sys
import time
from pathlib import Path
from typing import Any

from rcvbench import columns as C
from rcvbench.ablation.adoption import adopted_notes, covers, donor_memory
from rcvbench.atomic import atomic_write_text
from rcvbench.config import Config
from rcvbench.store import TRAINED


def ensure_trained(
    cfg: Config,
    train_dir: Path,
    dataset: Any,
    progress: bool,
    adopted: dict[str, str],
    cache_dir: Path | None = None,
) -> dict[str, Any]:
    """Train into ``train_dir`` unless ``trained.json`` says it is done; returns its facts.

    adopted: {obj_id: group} whose ED_S was copied in (memory and time then leave it out).
    ``adopted.json`` (every network copied in, and from where) becomes ``adopted``; a group
    that trained nothing itself reports its donors' memory (their trained.json) instead.
    """
    import torch

    from rcvbench import runs, train
    from rcvbench.backends import count_parameters
    from rcvbench.models import build_model

    marker = train_dir / TRAINED
    if marker.exists():
        return json.loads(marker.read_text())
    cuda = torch.cuda.is_available() and runs.resolve_device(cfg.train.device).type == "cuda"
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    t0 = time.perf_counter()
    train.train(
        cfg, train_dir, dataset=dataset, resume=True, progress=progress, cache_dir=cache_dir
    )
    seconds = time.perf_counter() - t0
    if cuda:
        memory, memory_kind = torch.cuda.max_memory_allocated() / 2**20, "cuda_max_allocated"
    else:
        memory, memory_kind = _peak_rss_mb(), "cpu_peak_rss"
    networks = build_model(cfg).networks()
    notes = adopted_notes(train_dir)
    if covers(notes, cfg.data.objects, networks):
        donors = {s for nets in notes.values() for s in nets.values()}
        memory, memory_kind = donor_memory(train_dir.parents[2], donors) or (memory, memory_kind)
    facts = {
        C.PARAMS: sum(count_parameters(n) for n in networks.values()),
        **{C.params_of(name): count_parameters(n) for name, n in networks.items()},
        C.MEMORY_MB: memory,
        "memory_kind": memory_kind,
        "train_wall_seconds": seconds,
        "adopted_ed_s": adopted,
        "adopted": notes,
        "history": _history_facts(train_dir),
    }
    atomic_write_text(marker, json.dumps(facts, indent=1))
    return facts


def _peak_rss_mb() -> float:
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux, bytes on macOS
    return rss / (2**20 if sys.platform == "darwin" else 2**10)


# Validation numbers of each network's best epoch kept per object (as % where a ratio):
# mIoU, VCS, ED_M's median radius error in mm and its two no-shape baselines, each as
# <gathered column>_<network> (rcvbench.ablation.gathering picks the network).
_BEST_EPOCH_FACTS = {
    "val_miou": (C.TRAIN_MIOU, 100.0),
    "val_vcs": (C.TRAIN_VCS, 100.0),
    "val_radius_err_mm": (C.TRAIN_RADIUS_ERR_MM, 1.0),
    "val_vcs_const": (C.TRAIN_VCS_CONST, 100.0),
    "val_vcs_frame_mean": (C.TRAIN_VCS_FRAME_MEAN, 100.0),
}


def _history_facts(train_dir: Path) -> dict[str, dict[str, float]]:
    """Per object: best-epoch validation mIoU/VCS (%), training and convergence seconds.

    Convergence time (Tab. geoLoss, convergenceTrainableParam): the seconds of every epoch
    up to and including each network's best epoch, summed over the object's networks.
    """
    from rcvbench.validation import best_row

    path = train_dir / "history.json"
    history = json.loads(path.read_text()) if path.exists() else {}
    out = {}
    for obj_key, nets in history.items():
        facts = {C.TRAIN_SECONDS: 0.0, C.CONVERGE_SECONDS: 0.0}
        for network, rows in nets.items():
            rows = [{k: (math.nan if v is None else v) for k, v in r.items()} for r in rows]
            best = best_row(rows)
            facts[C.TRAIN_SECONDS] += sum(r["seconds"] for r in rows)
            if best is None:
                continue
            facts[C.CONVERGE_SECONDS] += sum(
                r["seconds"] for r in rows if r["epoch"] <= best["epoch"]
            )
            for metric, (column, scale) in _BEST_EPOCH_FACTS.items():
                if metric in best:
                    facts[f"{column}_{network}"] = scale * best[metric]
        out[str(int(obj_key.split("_")[-1]))] = facts
    return out
