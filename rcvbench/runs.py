"""Run directories: checkpoints, loading a trained run, devices, seeds and RNG state.

What a run directory holds and how it is read back, for every stage that trains into one
or reads one (``train``, ``evaluate``, ``ablation``, ``devicecheck``)::

    run_dir/config.toml                          the resolved config (config.save)
    run_dir/history.json                         {obj: {network: [per-epoch rows]}}
    run_dir/checkpoints/obj_<id>/<network>_last.pt, <network>_best.pt

A checkpoint holds the network, optimiser, scheduler, epoch, RNG states (torch, CUDA,
numpy, python; stored as tensors/lists so ``torch.load(weights_only=True)`` reads it), the
history so far, the best score, the network's id (:func:`network_id`) and, for ED_M, its
unit of length (``voter_scale``, the object's radius: :class:`rcvbench.models.Cascade`).
Every file is written to a temporary name and renamed.

Determinism: each network starts from its own seed derived from the run seed
(:func:`derive_seed`), and :func:`get_rng_state` / :func:`set_rng_state` carry every RNG
across a resume, so an interrupted-then-resumed training ends with the same weights as an
uninterrupted one (bit for bit on CPU).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import random
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rcvbench.atomic import atomic_write_bytes, atomic_write_text
from rcvbench.config import Config, digest, networks_of
from rcvbench.errors import CheckpointError, ConfigError
from rcvbench.models import Cascade, Parallel, build_model

Batch = dict[str, Any]


# --- devices and threads -------------------------------------------------------------------


def resolve_device(name: str) -> torch.device:
    """``train.device``: ``auto`` -> CUDA when available, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError(
            "train.device = 'cuda' but no CUDA device is available (use 'auto' or 'cpu')"
        )
    return torch.device(name)


def threads_of(cfg: Config) -> int:
    """``train.threads``: torch intra-op threads; 0 -> ``os.cpu_count()``."""
    return cfg.train.threads or os.cpu_count() or 1


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """``torch.set_num_threads(n)`` inside the block; the caller's count is restored after,
    so a stage that trains or evaluates leaves the process as it found it."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def to_device(batch: Batch, device: torch.device) -> Batch:
    """The batch's tensors on ``device`` (other values as they are)."""
    return {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


# --- seeds and RNG state -------------------------------------------------------------------


def derive_seed(*parts: Any) -> int:
    """A 63-bit seed from the run seed and names (object, network, epoch)."""
    h = hashlib.sha256("/".join(map(str, parts)).encode()).digest()
    return int.from_bytes(h[:8], "little") >> 1


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def get_rng_state() -> dict[str, Any]:
    """torch, CUDA, numpy and python RNG states as tensors and lists (weights_only safe)."""
    kind, key, pos, has_gauss, gauss = np.random.get_state()
    version, py_state, py_gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": {
            "kind": kind,
            "key": torch.from_numpy(key.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "gauss": float(gauss),
        },
        "python": [version, list(py_state), py_gauss],
    }


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"].cpu())
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])
    n = state["numpy"]
    np.random.set_state(
        (n["kind"], n["key"].cpu().numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"])
    )
    version, py_state, py_gauss = state["python"]
    random.setstate((version, tuple(py_state), py_gauss))


# --- ids -----------------------------------------------------------------------------------


def network_id(cfg: Config, network: str) -> str:
    """12-hex id of what shapes ``network``'s weights: ``config.digest`` of its scope. Every
    checkpoint carries it; equal ids may share one trained network (:func:`adopt_network`)."""
    return digest(cfg, network)


def training_id(cfg: Config) -> str:
    """12-hex id of what shapes any of the networks ``cfg``'s architecture trains."""
    return digest(cfg, *networks_of(cfg))


# --- checkpoints ---------------------------------------------------------------------------


def checkpoint_path(run_dir: Path, obj_id: int, network: str, which: str) -> Path:
    """``run_dir/checkpoints/obj_<id>/<network>_<which>.pt`` (which: last | best)."""
    return Path(run_dir) / "checkpoints" / f"obj_{obj_id:06d}" / f"{network}_{which}.pt"


def save_checkpoint(state: dict[str, Any], path: Path) -> None:
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(
    path: Path, cfg: Config, network: str, device: torch.device | str = "cpu"
) -> dict[str, Any]:
    """A checkpoint of ``network`` written by ``train.fit`` for this config (weights_only).

    Raises CheckpointError if it is missing, unreadable, or from another config.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except Exception as e:  # torch raises many types for a truncated or foreign file
        raise CheckpointError(f"{path}: not a readable rcvbench checkpoint ({e})") from None
    if not isinstance(state, dict) or "network_id" not in state:
        raise CheckpointError(f"{path}: not an rcvbench checkpoint (no network id)")
    want = network_id(cfg, network)
    if state["network_id"] != want:
        raise CheckpointError(
            f"{path}: checkpoint belongs to another config or an older rcvbench (its "
            f"{network} id is {state['network_id']}, this config's is {want}); use "
            "a new run directory or --no-resume to start over"
        )
    return state


def voter_scale_of(model: Cascade | Parallel) -> float | None:
    """What a checkpoint keeps of the model beside a network's weights: the cascade's ED_M
    unit of length in metres (it comes from the object, not the config); None for ED_SM."""
    return float(model.voter_scale) if isinstance(model, Cascade) else None


def load_network(model: Cascade | Parallel, network: str, state: dict[str, Any]) -> None:
    """Load one network of ``model`` from its checkpoint ``state`` (:func:`load_checkpoint`):
    its weights and, for ED_M, the unit of length its radii are in."""
    model.networks()[network].load_state_dict(state["model"])
    if network == "ed_m" and state.get("voter_scale") is not None:
        model.voter_scale.fill_(float(state["voter_scale"]))


def load_trained(
    cfg: Config,
    run_dir: str | os.PathLike[str],
    obj_id: int,
    which: str = "best",
    device: torch.device | str | None = None,
) -> Cascade | Parallel:
    """The trained model of ``obj_id`` from ``run_dir``, every network from its
    ``<network>_<which>.pt``, in eval mode on ``device`` (default: ``train.device``)."""
    device = resolve_device(cfg.train.device) if device is None else torch.device(device)
    model = build_model(cfg)
    for network in model.networks():
        path = checkpoint_path(Path(run_dir), obj_id, network, which)
        load_network(model, network, load_checkpoint(path, cfg, network, device))
    return model.to(device).eval()


# --- one network's weights, shared between runs (rcvbench.ablation) --------------------------


def adopt_network(
    src_dir: str | os.PathLike[str],
    src_cfg: Config,
    dst_dir: str | os.PathLike[str],
    dst_cfg: Config,
    obj_id: int,
    network: str,
) -> bool:
    """Copy ``network``'s finished checkpoints of ``obj_id`` from ``src_dir`` to ``dst_dir``.

    Only when the two configs give the network the same :func:`network_id` and the source
    trained all ``train.epochs``; ``train.train`` into ``dst_dir`` then resumes past the
    network's last epoch (no training), history included. Returns whether it copied.
    """
    if network_id(src_cfg, network) != network_id(dst_cfg, network):
        return False
    src_last = checkpoint_path(Path(src_dir), obj_id, network, "last")
    if not src_last.exists() or checkpoint_path(Path(dst_dir), obj_id, network, "last").exists():
        return False
    if load_checkpoint(src_last, src_cfg, network)["epoch"] + 1 < src_cfg.train.epochs:
        return False
    for which in ("best", "last"):
        state = load_checkpoint(
            checkpoint_path(Path(src_dir), obj_id, network, which), src_cfg, network
        )
        save_checkpoint(state, checkpoint_path(Path(dst_dir), obj_id, network, which))
    return True


# --- history.json --------------------------------------------------------------------------


def write_history(run_dir: Path, history: dict[int, dict[str, list]]) -> None:
    """``run_dir/history.json`` from {obj_id: {network: [per-epoch rows]}} (strict JSON)."""

    def plain(v):  # strict JSON: NaN (e.g. no validation voter) becomes null
        return None if isinstance(v, float) and not math.isfinite(v) else v

    out = {
        f"obj_{obj_id:06d}": {
            net: [{k: plain(v) for k, v in row.items()} for row in rows]
            for net, rows in nets.items()
        }
        for obj_id, nets in history.items()
    }
    atomic_write_text(run_dir / "history.json", json.dumps(out, indent=1, allow_nan=False))


def load_history(run_dir: str | Path) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """``run_dir/history.json`` ({obj_<id>: {network: [per-epoch rows]}}); {} without one."""
    path = Path(run_dir) / "history.json"
    return json.loads(path.read_text()) if path.exists() else {}


__all__ = [
    "resolve_device",
    "threads_of",
    "torch_threads",
    "to_device",
    "derive_seed",
    "seed_everything",
    "get_rng_state",
    "set_rng_state",
    "network_id",
    "training_id",
    "checkpoint_path",
    "save_checkpoint",
    "load_checkpoint",
    "voter_scale_of",
    "load_network",
    "load_trained",
    "adopt_network",
    "write_history",
    "load_history",
]
