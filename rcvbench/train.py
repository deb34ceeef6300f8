"""Training: one pair of networks per target object (cascade) or one ED_SM (parallel).

Read top to bottom: :func:`train` opens the data, then for every object in
``cfg.data.objects`` builds a model and fits each of its networks in turn with :func:`fit`,
whose epoch loop is the whole story::

    cascade   ED_S  on the N scene points, loss L_bce or L_s, batch train.batch_seg
              ED_M  on the GT foreground (up to M voters), L_r or L_eps, batch train.batch_reg
    parallel  ED_SM on the N scene points, seg loss + reg loss summed, batch train.batch_seg

All networks: Adam (train.lr), learning rate x train.lr_decay every train.lr_step_epochs
epochs, alpha/beta of L_r switched at loss.alpha_beta_switch_epoch (losses.alpha_beta).

Decisions where the paper is silent:

- Validation: a held-out share (``train.val_fraction``, at least one sample, drawn with the
  run seed) of the *training* split's frames; the test split stays untouched until
  ``rcvbench eval``. Every epoch gives the validation loss and mIoU (ED_S, thresholded at
  ``eval.seg_threshold``) or VCS (ED_M, on the GT foreground, rho = ``voting.rho``, metres);
  ED_SM gets both and is ranked by their mean. ``<network>_best.pt`` is the epoch with the
  best score (ties: the lower validation loss, then the earlier epoch). With a single
  training sample the validation set is that sample.
- Radii units: ED_M regresses radii in units of the object's radius (its voters are
  centred and divided by half the model diameter, which the ED_M checkpoint keeps), ED_SM
  in the scene normalisation's units; VCS is computed after converting back to metres
  (see ``models``).
- ED_SM's regression loss runs on the same GT voters (``fg_index``, up to M) that ED_M
  trains on, so the two architectures see the same regression targets.

Files (every one written to a temporary name and renamed)::

    run_dir/config.toml                          the resolved config (config.save)
    run_dir/history.json                         {obj: {network: [per-epoch rows]}}
    run_dir/checkpoints/obj_<id>/<network>_last.pt, <network>_best.pt
    run_dir/cache/                               built samples (data.samples cache)
    run_dir/dataset/                             the synthetic dataset when data.root = ""

A checkpoint holds the network, optimiser, scheduler, epoch, RNG states (torch, CUDA,
numpy, python; stored as tensors/lists so ``torch.load(weights_only=True)`` reads it), the
history so far, the best score and the training-config hash (:func:`training_hash`).
Resuming restores all of it; each network also starts from its own derived seed and each
epoch's shuffling from a per-epoch generator, so an interrupted-then-resumed training ends
with the same weights as an uninterrupted one (bit for bit on CPU).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import random
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, RandomSampler, Subset

from rcvbench import losses
from rcvbench.config import Config, atomic_write_bytes, atomic_write_text, save, to_dict
from rcvbench.data.samples import collate
from rcvbench.errors import CheckpointError, ConfigError, DatasetError
from rcvbench.models import Cascade, Parallel, build_model, gather_points
from rcvbench.progress import progress_bar

# A source of samples: (split, obj_id) -> torch Dataset of sample dicts (data.samples).
SampleSource = Callable[[str, int], Dataset]
Batch = dict[str, Any]


@dataclass
class TrainResult:
    """What :func:`train` leaves behind.

    checkpoints: {obj_id: {network: path of <network>_best.pt}}.
    history: {obj_id: {network: [per-epoch rows]}} (the rows of history.json).
    """

    run_dir: Path
    checkpoints: dict[int, dict[str, Path]] = field(default_factory=dict)
    history: dict[int, dict[str, list[dict[str, float]]]] = field(default_factory=dict)
    seconds: float = 0.0


# --- the entry point ----------------------------------------------------------------------


def train(
    cfg: Config,
    run_dir: str | os.PathLike[str],
    dataset: Any = None,
    resume: bool = True,
    progress: bool = True,
    recorder: Any = None,
) -> TrainResult:
    """Train every network of every target object of ``cfg`` into ``run_dir``.

    dataset: a ``data.bop.BopDataset``, or a :data:`SampleSource` callable
        ``(split, obj_id) -> Dataset`` (tests, custom data), or None: ``cfg.data.root`` if
        set, else the synthetic dataset generated into ``run_dir/dataset``.
    resume: continue from ``*_last.pt`` checkpoints (refused with CheckpointError if they
        belong to another config); False deletes this run's checkpoints and starts over.
    recorder: optional object with ``log_step(step, network, **scalars)`` and
        ``log_epoch(epoch, network, **scalars)``; ``network`` is ``"obj_<id>/<ed_s|...>"``.
    Raises DatasetError for an object absent from the training split.
    """
    t_start = time.perf_counter()
    run_dir = Path(run_dir)
    device = resolve_device(cfg.train.device)
    torch.set_num_threads(cfg.train.threads or os.cpu_count() or 1)

    # Refuse a foreign run before writing anything into it.
    if resume:
        for path in sorted((run_dir / "checkpoints").glob("*/*_last.pt")):
            load_checkpoint(path, cfg, device)
        # A process killed while writing a checkpoint leaves its temporary file (a checkpoint's
        # size each); the renamed ones are whole, so the leftovers are only litter.
        for tmp in (run_dir / "checkpoints").glob("*/.*.pt.*.tmp"):
            tmp.unlink(missing_ok=True)
    else:
        shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)
        (run_dir / "history.json").unlink(missing_ok=True)
    run_dir.mkdir(parents=True, exist_ok=True)
    save(cfg, run_dir / "config.toml")

    source = sample_source(cfg, run_dir, dataset, progress)
    result = TrainResult(run_dir=run_dir)
    for obj_id in cfg.data.objects:
        samples = source(cfg.data.train_split, obj_id)
        train_set, val_set = split_train_val(samples, cfg, obj_id)
        seed_everything(derive_seed(cfg.seed, obj_id, "init"))
        diameter = getattr(getattr(samples, "model", None), "diameter", None)
        model = build_model(cfg, object_diameter=diameter).to(device)
        result.history[obj_id], result.checkpoints[obj_id] = {}, {}
        for network in model.networks():

            def on_epoch(rows, obj_id=obj_id, network=network):
                result.history[obj_id][network] = rows
                _write_history(run_dir, result.history)

            fit(
                model,
                network,
                obj_id,
                train_set,
                val_set,
                cfg,
                run_dir,
                device,
                resume=resume,
                progress=progress,
                recorder=recorder,
                on_epoch=on_epoch,
            )
            result.checkpoints[obj_id][network] = checkpoint_path(run_dir, obj_id, network, "best")
        _write_history(run_dir, result.history)
    result.seconds = time.perf_counter() - t_start
    return result


# --- one network ---------------------------------------------------------------------------


def fit(
    model: Cascade | Parallel,
    network: str,
    obj_id: int,
    train_set: Dataset,
    val_set: Dataset,
    cfg: Config,
    run_dir: Path,
    device: torch.device,
    resume: bool = True,
    progress: bool = True,
    recorder: Any = None,
    on_epoch: Callable[[list[dict[str, float]]], None] | None = None,
) -> list[dict[str, float]]:
    """Train ``model.networks()[network]`` for ``cfg.train.epochs``; returns its history rows.

    ``on_epoch(rows)`` is called with the rows so far after each epoch's checkpoint (and
    once at the start with the resumed rows); train() uses it to keep history.json current.
    """
    module = model.networks()[network]
    variant = losses.loss_variant(cfg.loss.name)
    step_loss = STEP_LOSSES[network]
    batch_size = cfg.train.batch_reg if network == "ed_m" else cfg.train.batch_seg
    label = f"obj_{obj_id:06d}/{network}"

    optimizer = torch.optim.Adam(module.parameters(), lr=cfg.train.lr)
    scheduler = torch.optim.lr_scheduler.StepLR(
        optimizer, step_size=cfg.train.lr_step_epochs, gamma=cfg.train.lr_decay
    )
    seed_everything(derive_seed(cfg.seed, obj_id, network))
    rows: list[dict[str, float]] = []
    best: list[float] | None = None  # [score, -val_loss] of the best epoch so far
    start = 0
    last_path = checkpoint_path(run_dir, obj_id, network, "last")
    if resume and last_path.exists():
        state = load_checkpoint(last_path, cfg, device)
        module.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        set_rng_state(state["rng"])
        rows, best, start = list(state["history"]), state["best"], state["epoch"] + 1
    if on_epoch is not None:
        on_epoch(rows)

    n_batches = math.ceil(_epoch_size(train_set, cfg) / batch_size)
    bar = progress_bar(  # off a terminal: a line per epoch, not per step
        (cfg.train.epochs - start) * n_batches, label, enabled=progress, every=n_batches
    )
    step = start * n_batches
    for epoch in range(start, cfg.train.epochs):
        t0 = time.perf_counter()
        alpha, beta = losses.alpha_beta(epoch, cfg.loss)
        lr = optimizer.param_groups[0]["lr"]

        # one epoch of steps
        module.train()
        total, count = 0.0, 0
        for batch in _loader(train_set, batch_size, cfg, obj_id, network, epoch):
            batch = to_device(batch, device)
            loss, parts = step_loss(model, batch, variant, alpha, beta)
            optimizer.zero_grad(set_to_none=True)
            if loss.requires_grad:  # False only for a batch without a single GT voter
                loss.backward()
                optimizer.step()
            total, count, step = total + loss.item(), count + 1, step + 1
            bar.update(1)
            bar.set_postfix(epoch=epoch, loss=f"{loss.item():.4f}", lr=f"{lr:.1e}")
            if recorder is not None:
                recorder.log_step(
                    step, label, loss=loss.item(), lr=lr, **{k: float(v) for k, v in parts.items()}
                )
        scheduler.step()

        # validation, checkpoints, history
        val = validate(model, network, val_set, cfg, device, variant, alpha, beta, batch_size)
        row = {
            "epoch": epoch,
            "train_loss": total / max(count, 1),
            **val,
            "lr": lr,
            "alpha": alpha,
            "beta": beta,
            "seconds": time.perf_counter() - t0,
        }
        rows.append(row)
        key = rank_key(row)
        improved = best is None or key > best
        best = key if improved else best
        state = {
            "network": network,
            "obj_id": obj_id,
            "epoch": epoch,
            "model": module.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "rng": get_rng_state(),
            "history": rows,
            "best": best,
            "config_hash": training_hash(cfg),
            # ED_M's unit of length comes from the object, not the config: keep it with it.
            "voter_scale": getattr(model, "voter_scale", None),
        }
        # best before last: a kill between the two then only repeats this epoch on resume
        # (exact, so the same best is written again); the other order would resume past an
        # improved epoch whose _best.pt was never written.
        if improved:
            save_checkpoint(state, checkpoint_path(run_dir, obj_id, network, "best"))
        save_checkpoint(state, last_path)
        if on_epoch is not None:
            on_epoch(rows)
        bar.set_postfix(
            epoch=epoch, loss=f"{row['train_loss']:.4f}", val=f"{val['score']:.3f}", lr=f"{lr:.1e}"
        )
        if recorder is not None:
            recorder.log_epoch(epoch, label, **{k: v for k, v in row.items() if k != "epoch"})
    bar.close()
    return rows


def _loader(
    dataset: Dataset, batch_size: int, cfg: Config, obj_id: int, network: str, epoch: int
) -> DataLoader:
    """This epoch's batches: shuffled by a generator seeded from (seed, obj, network, epoch),
    so the order does not depend on whether the run was resumed."""
    gen = torch.Generator().manual_seed(derive_seed(cfg.seed, obj_id, network, epoch))
    sampler = RandomSampler(dataset, num_samples=_epoch_size(dataset, cfg), generator=gen)
    return DataLoader(
        dataset, batch_size=batch_size, sampler=sampler, collate_fn=collate, num_workers=0
    )


def _epoch_size(dataset: Dataset, cfg: Config) -> int:
    return cfg.train.samples_per_epoch or len(dataset)


# --- losses of one step, per network ------------------------------------------------------


def seg_step(
    model: Cascade, batch: Batch, variant: losses.LossVariant, alpha: float, beta: float
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """ED_S: L_bce (or L_s) of the logits of the N scene points against the GT labels."""
    logits = model.segment(batch["points"])
    loss = variant.seg(logits, batch["labels"], batch["point_valid"])
    return loss, {"seg": loss.detach()}


def reg_step(
    model: Cascade, batch: Batch, variant: losses.LossVariant, alpha: float, beta: float
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """ED_M on the GT foreground: L_r (or L_eps) in foreground-normalised units."""
    pred, scale = model.regress_voters(batch["fg_points"], batch["fg_valid"])
    target = batch["radii"] / scale[:, None, None]
    return _reg_loss(pred, target, batch["fg_valid"], variant, alpha, beta)


def parallel_step(
    model: Parallel, batch: Batch, variant: losses.LossVariant, alpha: float, beta: float
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """ED_SM: seg loss on all N points + reg loss on the GT voters, in scene units."""
    logits, radii_all = model(batch["points"])
    seg = variant.seg(logits, batch["labels"], batch["point_valid"])
    pred = gather_points(radii_all, batch["fg_index"])
    target = batch["radii"] / batch["norm_scale"].reshape(-1, 1, 1)
    reg, parts = _reg_loss(pred, target, batch["fg_valid"], variant, alpha, beta)
    return seg + reg, {"seg": seg.detach(), **parts}


def _reg_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    valid: torch.Tensor,
    variant: losses.LossVariant,
    alpha: float,
    beta: float,
):
    """w_eps L_eps + w_P L_P (the variant's weights); both terms are returned for logging."""
    l_eps = losses.residual_loss(pred, target, valid)
    l_p = losses.radial_pair_loss(pred, target, valid)
    w_eps, w_p = variant.reg_weights(alpha, beta)
    return w_eps * l_eps + w_p * l_p, {"l_eps": l_eps.detach(), "l_p": l_p.detach()}


STEP_LOSSES = {"ed_s": seg_step, "ed_m": reg_step, "ed_sm": parallel_step}


# --- validation ----------------------------------------------------------------------------


@torch.no_grad()
def validate(
    model: Cascade | Parallel,
    network: str,
    val_set: Dataset,
    cfg: Config,
    device: torch.device,
    variant: losses.LossVariant,
    alpha: float,
    beta: float,
    batch_size: int,
) -> dict[str, float]:
    """Validation loss and score of one network on ``val_set`` (in eval mode).

    Returns ``val_loss`` and ``score``, plus ``val_miou`` (ED_S, ED_SM; mean over samples)
    and/or ``val_vcs`` (ED_M, ED_SM; mean over samples with voters, rho in metres).
    """
    from rcvbench import metrics

    module = model.networks()[network]
    module.eval()
    step_loss = STEP_LOSSES[network]
    loader = DataLoader(
        val_set, batch_size=batch_size, shuffle=False, collate_fn=collate, num_workers=0
    )
    total, count, mious, vcss = 0.0, 0, [], []
    for batch in loader:
        batch = to_device(batch, device)
        loss, _ = step_loss(model, batch, variant, alpha, beta)
        total, count = total + loss.item() * len(batch["points"]), count + len(batch["points"])
        if network in ("ed_s", "ed_sm"):
            probs = torch.sigmoid(model.segment(batch["points"]))
            pred = (probs >= cfg.eval.seg_threshold).cpu().numpy()
            gt = (batch["labels"] > 0.5).cpu().numpy()
            valid = batch["point_valid"].bool().cpu().numpy()
            mious += [
                float(metrics.miou(pred[b][valid[b]], gt[b][valid[b]])) for b in range(len(pred))
            ]
        if network in ("ed_m", "ed_sm"):
            radii_m = _predicted_gt_voter_radii(model, network, batch)
            for b in range(len(radii_m)):
                mask = batch["fg_valid"][b].bool()
                if bool(mask.any()):
                    vcss.append(
                        float(
                            metrics.vcs(
                                batch["radii"][b].cpu(),
                                radii_m[b].cpu(),
                                cfg.voting.rho,
                                mask.cpu(),
                            )
                        )
                    )
    module.train()
    out = {"val_loss": total / max(count, 1)}
    scores = []
    if network in ("ed_s", "ed_sm"):
        out["val_miou"] = _nanmean(mious)
        scores.append(out["val_miou"])
    if network in ("ed_m", "ed_sm"):
        out["val_vcs"] = _nanmean(vcss)
        scores.append(out["val_vcs"])
    out["score"] = _nanmean(scores)
    return out


def _predicted_gt_voter_radii(model: Cascade | Parallel, network: str, batch: Batch):
    """Radii (B, M, K) in metres that the network predicts for the GT voters."""
    if network == "ed_m":
        pred, scale = model.regress_voters(batch["fg_points"], batch["fg_valid"])
        return pred * scale[:, None, None]
    _, radii_all = model(batch["points"])
    return gather_points(radii_all, batch["fg_index"]) * batch["norm_scale"].reshape(-1, 1, 1)


def rank_key(row: dict[str, float]) -> list[float]:
    """Order of epochs for ``_best.pt``: higher score, then lower validation loss (NaN last)."""
    return [_finite_or(row["score"], -math.inf), -_finite_or(row["val_loss"], math.inf)]


def best_row(rows: list[dict[str, float]]) -> dict[str, float] | None:
    """The history row of the epoch kept as ``_best.pt`` (the earliest among equals)."""
    best = None
    for row in rows:
        if best is None or rank_key(row) > rank_key(best):
            best = row
    return best


def _nanmean(values: list[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return float(np.mean(finite)) if finite else math.nan


def _finite_or(x: float, default: float) -> float:
    return x if math.isfinite(x) else default


# --- data ----------------------------------------------------------------------------------


def sample_source(
    cfg: Config, run_dir: Path, dataset: Any = None, progress: bool = True
) -> SampleSource:
    """(split, obj_id) -> samples, from ``dataset`` (see :func:`train`) or the config."""
    if callable(dataset) and not hasattr(dataset, "frame_keys"):
        return dataset
    if dataset is None:
        dataset = open_dataset(cfg, run_dir, progress)
    from rcvbench.data.samples import ObjectSamples

    def source(split: str, obj_id: int) -> Dataset:
        return ObjectSamples(
            dataset, split, obj_id, cfg.data, seed=cfg.seed, cache_dir=run_dir / "cache"
        )

    return source


def open_dataset(cfg: Config, run_dir: Path, progress: bool = True):
    """``cfg.data.root`` as a BopDataset; empty root -> ``run_dir/dataset``, generated from
    ``cfg.synth`` and ``cfg.seed`` unless a dataset of that seed and config is there."""
    from rcvbench.data.bop import BopDataset

    if cfg.data.root:
        return BopDataset(cfg.data.root)
    root = run_dir / "dataset"
    want = {"seed": cfg.seed, "synth": to_dict(cfg.synth)}
    info = root / "synth_info.json"  # written last by synth.generate
    have = json.loads(info.read_text()) if info.exists() else {}
    if {k: have.get(k) for k in want} != want:
        from rcvbench.data import synth

        synth.generate(root, cfg.synth, seed=cfg.seed, progress=progress)
    return BopDataset(root)


def split_train_val(samples: Dataset, cfg: Config, obj_id: int) -> tuple[Dataset, Dataset]:
    """Hold out ``train.val_fraction`` of the samples (at least 1) with the run seed.

    A single sample serves as both sets. Raises DatasetError when there is none.
    """
    n = len(samples)
    if n == 0:
        raise DatasetError(
            f"{cfg.data.root or 'synthetic dataset'}: object {obj_id} has no "
            f"sample in split {cfg.data.train_split!r}"
        )
    if n == 1:
        return samples, samples
    n_val = min(max(1, round(cfg.train.val_fraction * n)), n - 1)
    order = np.random.default_rng([cfg.seed, obj_id]).permutation(n)
    return Subset(samples, sorted(order[n_val:].tolist())), Subset(
        samples, sorted(order[:n_val].tolist())
    )


def to_device(batch: Batch, device: torch.device) -> Batch:
    return {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


def resolve_device(name: str) -> torch.device:
    """``train.device``: ``auto`` -> CUDA when available, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError(
            "train.device = 'cuda' but no CUDA device is available (use 'auto' or 'cpu')"
        )
    return torch.device(name)


# --- seeds and RNG state -------------------------------------------------------------------


def derive_seed(*parts: Any) -> int:
    """A 63-bit seed from the run seed and names (object, network, epoch)."""
    digest = hashlib.sha256("/".join(map(str, parts)).encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1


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


# --- checkpoints ---------------------------------------------------------------------------


# Part of every training hash: bump it when the code changes what trained weights mean, so
# that older checkpoints are refused instead of silently misread (2: ED_M in object radii,
# pointnet2's finest skip carries xyz).
TRAINING_VERSION = 2


def training_hash(cfg: Config) -> str:
    """12-hex digest of everything that shapes training: seed, synth, data, model, loss,
    train, minus what does not: run name, preset label, train.device, train.threads,
    data.test_split, data.objects (each object's checkpoints live in their own folder, so
    objects can be added to a run), and the eval, voting and record sections (voting.rho
    only enters through the VCS that ranks epochs for ``_best.pt``)."""
    blob = json.dumps(_training_dict(cfg), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def _training_dict(cfg: Config) -> dict[str, Any]:
    d = to_dict(cfg)
    d = {k: d[k] for k in ("seed", "synth", "data", "model", "loss", "train")}
    d["train"] = {k: v for k, v in d["train"].items() if k not in ("device", "threads")}
    d["data"] = {k: v for k, v in d["data"].items() if k not in ("test_split", "objects")}
    d["version"] = TRAINING_VERSION
    return d


# The synthetic test split's size: its scenes are seeded by (seed, split, scene), so it does
# not change the training split. training_hash keeps it (checkpoints carry that hash, and
# changing it would orphan every stored one); network_hash leaves it out.
_TEST_SPLIT_SYNTH = ("test_scenes", "test_frames_per_scene")


def checkpoint_path(run_dir: Path, obj_id: int, network: str, which: str) -> Path:
    """``run_dir/checkpoints/obj_<id>/<network>_<which>.pt`` (which: last | best)."""
    return Path(run_dir) / "checkpoints" / f"obj_{obj_id:06d}" / f"{network}_{which}.pt"


def save_checkpoint(state: dict[str, Any], path: Path) -> None:
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: Path, cfg: Config, device: torch.device | str = "cpu") -> dict[str, Any]:
    """A checkpoint written by :func:`fit` for this config (weights_only loading).

    Raises CheckpointError if it is missing, unreadable, or from another config.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except Exception as e:  # torch raises many types for a truncated or foreign file
        raise CheckpointError(f"{path}: not a readable rcvbench checkpoint ({e})") from None
    if not isinstance(state, dict) or "config_hash" not in state:
        raise CheckpointError(f"{path}: not an rcvbench checkpoint (no config hash)")
    want = training_hash(cfg)
    if state["config_hash"] != want:
        raise CheckpointError(
            f"{path}: checkpoint belongs to another config or an older rcvbench (its "
            f"training-config hash is {state['config_hash']}, this config's is {want}); use "
            "a new run directory or --no-resume to start over"
        )
    return state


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
    for network, module in model.networks().items():
        state = load_checkpoint(checkpoint_path(Path(run_dir), obj_id, network, which), cfg, device)
        module.load_state_dict(state["model"])
        if network == "ed_m" and state.get("voter_scale") is not None:
            model.voter_scale = float(state["voter_scale"])
    return model.to(device).eval()


# --- one network's weights, shared between runs (rcvbench.ablation) --------------------------


def network_hash(cfg: Config, network: str) -> str:
    """12-hex digest of what shapes ``network``'s weights alone (:func:`fit` read closely).

    ED_S (cascade only) sees the N scene points and labels: not M (the voters are drawn
    after the scene points, from the same generator), not the keypoints (placed from the
    model alone, they only shape the radii), not the regression loss or train.batch_reg; its
    best epoch is ranked by mIoU at eval.seg_threshold, which is therefore in. Other
    networks: what training_hash digests plus the ranking settings (eval.seg_threshold,
    voting.rho): shared only by equal trainings. Neither sees the synthetic test split's
    size (``_TEST_SPLIT_SYNTH``).
    """
    d = to_dict(cfg)
    ranking = {"seg_threshold": cfg.eval.seg_threshold}
    synth = {k: v for k, v in d["synth"].items() if k not in _TEST_SPLIT_SYNTH}
    if network != "ed_s" or cfg.model.architecture != "cascade":
        ranking["rho"] = cfg.voting.rho
        training = {**_training_dict(cfg), "synth": synth}
        return _digest({"network": network, "training": training, **ranking})
    skip_data = ("test_split", "objects", "n_foreground")
    skip_data += ("n_keypoints", "keypoint_strategy", "keypoint_scale")
    blob = {
        "network": network,
        "version": TRAINING_VERSION,
        "seed": d["seed"],
        "synth": synth,
        "data": {k: v for k, v in d["data"].items() if k not in skip_data},
        "model": d["model"],
        "seg_loss": losses.loss_variant(cfg.loss.name).seg.__name__,
        "train": {
            k: v for k, v in d["train"].items() if k not in ("device", "threads", "batch_reg")
        },
        **ranking,
    }
    return _digest(blob)


def _digest(obj: Any) -> str:
    blob = json.dumps(obj, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def adopt_network(
    src_dir: str | os.PathLike[str],
    src_cfg: Config,
    dst_dir: str | os.PathLike[str],
    dst_cfg: Config,
    obj_id: int,
    network: str,
) -> bool:
    """Copy ``network``'s finished checkpoints of ``obj_id`` from ``src_dir`` to ``dst_dir``.

    Only when :func:`network_hash` agrees and the source trained all ``train.epochs``; the
    copies carry ``dst_cfg``'s training hash, so :func:`train` into ``dst_dir`` resumes past
    the network's last epoch (no training) and its history. Returns whether it copied.
    """
    if network_hash(src_cfg, network) != network_hash(dst_cfg, network):
        return False
    src_last = checkpoint_path(Path(src_dir), obj_id, network, "last")
    if not src_last.exists() or checkpoint_path(Path(dst_dir), obj_id, network, "last").exists():
        return False
    last = load_checkpoint(src_last, src_cfg)
    if last["epoch"] + 1 < src_cfg.train.epochs:
        return False
    for which in ("best", "last"):
        state = load_checkpoint(checkpoint_path(Path(src_dir), obj_id, network, which), src_cfg)
        state["config_hash"] = training_hash(dst_cfg)
        save_checkpoint(state, checkpoint_path(Path(dst_dir), obj_id, network, which))
    return True


def _write_history(run_dir: Path, history: dict[int, dict[str, list]]) -> None:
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


__all__ = [
    "train",
    "fit",
    "TrainResult",
    "validate",
    "seg_step",
    "reg_step",
    "parallel_step",
    "STEP_LOSSES",
    "rank_key",
    "best_row",
    "sample_source",
    "open_dataset",
    "split_train_val",
    "resolve_device",
    "derive_seed",
    "seed_everything",
    "get_rng_state",
    "set_rng_state",
    "training_hash",
    "checkpoint_path",
    "save_checkpoint",
    "load_checkpoint",
    "load_trained",
    "network_hash",
    "adopt_network",
]
