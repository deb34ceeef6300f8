"""Training: one pair of networks per target object (cascade) or one ED_SM (parallel).

Read top to bottom: :func:`train` opens the data, then for every object in
``cfg.data.objects`` builds a model and fits each of its networks in turn with :func:`fit`,
whose epoch loop is the whole story (a cascade's ED_M, which learns from GT voters and needs
nothing of ED_S, fits beside it in a second process on a multi-core CPU,
``train.side_process``: the same weights as in turn, at the threads each got)::

    cascade   ED_S  on the N scene points, loss L_bce or L_s, batch train.batch_seg
              ED_M  on the GT foreground (up to M voters), L_r or L_eps, batch train.batch_reg
    parallel  ED_SM on the N scene points, seg loss + reg loss summed, batch train.batch_seg

All networks: Adam (train.lr), learning rate x train.lr_decay every train.lr_step_epochs
epochs, alpha/beta of L_r switched at loss.alpha_beta_switch_epoch (losses.alpha_beta).
Each step's loss is :mod:`rcvbench.steps`'s; each epoch's validation, its ranking and the
BatchNorm re-estimate before it are :mod:`rcvbench.validation`'s.

Decisions where the paper is silent:

- Validation: a held-out share (``train.val_fraction``, at least one sample, drawn with the
  run seed) of the *training* split's frames; the test split stays untouched until
  ``rcvbench eval``. Every epoch gives the validation loss and mIoU (ED_S, thresholded at
  ``train.val_threshold``) or VCS (ED_M, on the GT foreground, rho = ``train.val_rho``, metres);
  ED_SM gets both and is ranked by their mean. ``<network>_best.pt`` is the epoch with the
  best score (ties: the lower validation loss, then the earlier epoch). With a single
  training sample the validation set is that sample.
- Radii units: ED_M regresses radii in units of the object's radius (its voters are
  centred and divided by half the model diameter, which the ED_M checkpoint keeps), ED_SM
  in the scene normalisation's units; VCS is computed after converting back to metres
  (see ``models``).
- ED_SM's regression loss runs on the same GT voters (``fg_index``, up to M) that ED_M
  trains on, so the two architectures see the same regression targets.

Files (every one written to a temporary name and renamed; the layout and the checkpoint's
contents are :mod:`rcvbench.runs`'s)::

    run_dir/config.toml                          the resolved config (config.save)
    run_dir/history.json                         {obj: {network: [per-epoch rows]}}
    run_dir/checkpoints/obj_<id>/<network>_last.pt, <network>_best.pt
    run_dir/cache/                               built samples (data.samples cache)
    run_dir/dataset/                             the synthetic dataset when data.root = ""

Resuming restores all of a checkpoint; each network also starts from its own derived seed
and each epoch's shuffling from a per-epoch generator, so an interrupted-then-resumed
training ends with the same weights as an uninterrupted one (bit for bit on CPU).
"""

from __future__ import annotations

import math
import os
import pickle
import shutil
import sys
import time
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, RandomSampler, Subset

from rcvbench import losses, runs
from rcvbench.aside import Aside
from rcvbench.config import Config, networks_of, save, scoped
from rcvbench.data.open import sample_source
from rcvbench.data.samples import collate
from rcvbench.errors import DatasetError
from rcvbench.models import Cascade, Parallel, build_model, native_bfloat16
from rcvbench.progress import progress_bar
from rcvbench.runs import Batch
from rcvbench.steps import STEP_LOSSES
from rcvbench.validation import rank_key, recompute_batch_norm, validate

if TYPE_CHECKING:
    from rcvbench.recording.protocol import TrainingRecorder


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
    recorder: TrainingRecorder | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
) -> TrainResult:
    """Train every network of every target object of ``cfg`` into ``run_dir``.

    dataset: a ``data.bop.BopDataset``, or a :data:`rcvbench.data.open.SampleSource`
        callable ``(split, obj_id) -> Dataset`` (tests, custom data), or None:
        ``cfg.data.root`` if set, else the synthetic dataset generated into
        ``run_dir/dataset``.
    resume: continue from ``*_last.pt`` checkpoints (refused with CheckpointError if they
        belong to another config); False deletes this run's checkpoints and starts over.
    cache_dir: where built samples are cached (default ``run_dir/cache``; runs on the same
        dataset may share one, an ablation store's groups do).
    recorder: a :class:`~rcvbench.recording.protocol.TrainingRecorder` (``log_step`` and
        ``log_epoch``; ``network`` is ``"obj_<id>/<ed_s|...>"``), or None.
    Raises DatasetError for an object absent from the training split. Torch runs on
    ``train.threads`` threads (:func:`rcvbench.runs.threads_of`); the caller's count is
    restored on return.
    """
    with runs.torch_threads(runs.threads_of(cfg)):
        return _train(cfg, Path(run_dir), dataset, resume, progress, recorder, cache_dir)


def warn_emulated_bfloat16(cfg: Config, device: torch.device) -> None:
    """Warn for each precision field of a network this architecture trains that asks for
    bfloat16 where ``device`` has no native bfloat16 (it would train slower, not faster)."""
    shaping = scoped(cfg.model, *networks_of(cfg))  # defaults (float32) are left out
    for key in ("seg_precision", "reg_precision"):
        if shaping.get(key) == "bfloat16" and not native_bfloat16(device):
            warnings.warn(
                f"model.{key} = 'bfloat16' on a CPU without AVX512-BF16 or AMX: its GEMMs "
                "are emulated and train slower than in float32",
                stacklevel=4,
            )


def _train(
    cfg: Config,
    run_dir: Path,
    dataset: Any,
    resume: bool,
    progress: bool,
    recorder: TrainingRecorder | None,
    cache_dir: str | os.PathLike[str] | None,
) -> TrainResult:
    t_start = time.perf_counter()
    device = runs.resolve_device(cfg.train.device)
    warn_emulated_bfloat16(cfg, device)

    # Refuse a foreign run before writing anything into it.
    if resume:
        for path in sorted((run_dir / "checkpoints").glob("*/*_last.pt")):
            runs.load_checkpoint(path, cfg, path.name.removesuffix("_last.pt"), device)
        # A process killed while writing a checkpoint leaves its temporary file (a checkpoint's
        # size each); the renamed ones are whole, so the leftovers are only litter.
        for tmp in (run_dir / "checkpoints").glob("*/.*.pt.*.tmp"):
            tmp.unlink(missing_ok=True)
    else:
        shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)
        (run_dir / "history.json").unlink(missing_ok=True)
    run_dir.mkdir(parents=True, exist_ok=True)
    save(cfg, run_dir / "config.toml")

    source = sample_source(cfg, run_dir, dataset, progress, cache_dir)
    result = TrainResult(run_dir=run_dir)
    threads = torch.get_num_threads()
    for obj_id in cfg.data.objects:
        train_set, val_set, model = _object(cfg, source, obj_id, device)
        result.history[obj_id], result.checkpoints[obj_id] = {}, {}
        side = _side_network(cfg, model, device, dataset, threads)
        aside = None
        if side:  # started first, so that it runs while this process fits the others
            job = (cfg, run_dir, dataset, cache_dir, obj_id, side, resume)
            aside = Aside(f"obj_{obj_id:06d}/{side}", _fit_aside, *job)
            if progress:
                print(
                    f"{aside.label}: trains in a second process beside the first", file=sys.stderr
                )
        try:
            for network in model.networks():
                if network == side:
                    continue

                def on_epoch(rows, obj_id=obj_id, network=network):
                    result.history[obj_id][network] = rows
                    runs.write_history(run_dir, result.history)

                with runs.torch_threads(threads - 1 if side else threads):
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
            if aside is not None:
                result.history[obj_id][side] = _aside_rows(aside, recorder)
        finally:
            if aside is not None:
                aside.close()
        for network in model.networks():
            result.checkpoints[obj_id][network] = runs.checkpoint_path(
                run_dir, obj_id, network, "best"
            )
        runs.write_history(run_dir, result.history)
    result.seconds = time.perf_counter() - t_start
    return result


def _object(cfg: Config, source: Any, obj_id: int, device: torch.device):
    """An object's training and validation sets and its model at its initial weights
    (seeded per object, so every process that builds it gets the same ones)."""
    samples = source(cfg.data.train_split, obj_id)
    train_set, val_set = split_train_val(samples, cfg, obj_id)
    runs.seed_everything(runs.derive_seed(cfg.seed, obj_id, "init"))
    diameter = getattr(getattr(samples, "model", None), "diameter", None)
    return train_set, val_set, build_model(cfg, object_diameter=diameter).to(device)


# --- ED_M beside ED_S ----------------------------------------------------------------------


def _side_network(
    cfg: Config, model: Cascade | Parallel, device: torch.device, dataset: Any, threads: int
) -> str | None:
    """The network to train in a second process (``train.side_process``), or None: a
    cascade's ED_M, on the CPU with 2 or more threads, where the data can be reopened in
    another process (a dataset that pickles, not a SampleSource callable)."""
    if not cfg.train.side_process or device.type != "cpu" or threads < 2:
        return None
    if "ed_m" not in model.networks():
        return None
    if callable(dataset) and not hasattr(dataset, "frame_keys"):
        return None
    try:
        pickle.dumps(dataset)
    except Exception:  # noqa: BLE001 - a dataset held open trains in turn
        return None
    return "ed_m"


def _fit_aside(
    cfg: Config,
    run_dir: Path,
    dataset: Any,
    cache_dir: Any,
    obj_id: int,
    network: str,
    resume: bool,
) -> tuple[list[dict[str, float]], list[tuple]]:
    """The second process's job (an :class:`~rcvbench.aside.Aside`): :func:`fit` of one
    network on one thread, the object set up by :func:`_object` as in :func:`_train`.
    Returns its history rows and its recorder calls, for the parent's recorder to replay."""
    torch.set_num_threads(1)
    device = torch.device("cpu")
    source = sample_source(cfg, run_dir, dataset, False, cache_dir)
    train_set, val_set, model = _object(cfg, source, obj_id, device)
    log = _CallLog()
    rows = fit(model, network, obj_id, train_set, val_set, cfg, run_dir, device, resume, False, log)
    return rows, log.calls


class _CallLog:
    """A TrainingRecorder that keeps its calls, for the parent's recorder to replay."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple[Any, ...], dict[str, float]]] = []

    def log_step(self, step: int, network: str, **scalars: float) -> None:
        self.calls.append(("log_step", (step, network), scalars))

    def log_epoch(self, epoch: int, network: str, **scalars: float) -> None:
        self.calls.append(("log_epoch", (epoch, network), scalars))


def _aside_rows(aside: Aside, recorder: TrainingRecorder | None) -> list[dict[str, float]]:
    """The second process's history rows, once it ends, its recorder calls replayed."""
    rows, calls = aside.result()
    for name, args, scalars in calls if recorder is not None else ():
        getattr(recorder, name)(*args, **scalars)
    return rows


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
    recorder: TrainingRecorder | None = None,
    on_epoch: Callable[[list[dict[str, float]]], None] | None = None,
) -> list[dict[str, float]]:
    """Train ``model.networks()[network]`` for ``cfg.train.epochs``; returns its history rows.

    ``on_epoch(rows)`` is called with the rows so far after each epoch's checkpoint (and
    once at the start with the resumed rows); train() uses it to keep history.json current.
    """
    module = model.networks()[network]
    variant = losses.variant_of(cfg.loss)
    step_loss = STEP_LOSSES[network]
    budget = Budget.of(cfg, network)
    train_set = budget.training_frames(train_set)
    val_set = budget.validation_subset(val_set, cfg.seed, obj_id)
    batch_size = budget.batch
    plan = budget.epoch_samples(len(train_set))  # samples drawn in each epoch
    label = f"obj_{obj_id:06d}/{network}"

    optimizer = torch.optim.Adam(module.parameters(), lr=cfg.train.lr)
    scheduler = torch.optim.lr_scheduler.StepLR(
        optimizer, step_size=cfg.train.lr_step_epochs, gamma=cfg.train.lr_decay
    )
    runs.seed_everything(runs.derive_seed(cfg.seed, obj_id, network))
    rows: list[dict[str, float]] = []
    best: list[float] | None = None  # [score, -val_loss] of the best epoch so far
    start = 0
    last_path = runs.checkpoint_path(run_dir, obj_id, network, "last")
    if resume and last_path.exists():
        state = runs.load_checkpoint(last_path, cfg, network, device)
        module.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        runs.set_rng_state(state["rng"])
        rows, best, start = list(state["history"]), state["best"], state["epoch"] + 1
    if on_epoch is not None:
        on_epoch(rows)

    n_steps = [math.ceil(n / batch_size) for n in plan]
    bar = progress_bar(  # off a terminal: a line per epoch, not per step
        sum(n_steps[start:]), label, enabled=progress, every=max(n_steps[start:] or [1])
    )
    step = sum(n_steps[:start])
    for epoch in range(start, cfg.train.epochs):
        t0 = time.perf_counter()
        alpha, beta = losses.alpha_beta(epoch, cfg.loss)
        lr = optimizer.param_groups[0]["lr"]

        # one epoch of steps
        module.train()
        total, count = 0.0, 0
        keep = budget.bn_batches if cfg.train.bn_source == "epoch" else 0
        recent: deque[Batch] = deque(maxlen=keep)  # the epoch's last batches
        for batch in _loader(train_set, batch_size, plan[epoch], cfg, obj_id, network, epoch):
            batch = runs.to_device(batch, device)
            recent.append(batch)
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

        # validation (BatchNorm statistics first, when asked), checkpoints, history
        t_val = time.perf_counter()
        if budget.bn_batches:
            batches = (
                list(recent)
                if cfg.train.bn_source == "epoch"
                else _bn_draws(train_set, budget, cfg, obj_id, network, epoch)
            )
            _batch_norm_at_weights(
                model, network, batches, device, step_loss, (variant, alpha, beta)
            )
        val = validate(model, network, val_set, cfg, device, variant, alpha, beta, batch_size)
        t_val = time.perf_counter() - t_val
        row = {
            "epoch": epoch,
            "step": step,
            "train_loss": total / max(count, 1),
            **val,
            "lr": lr,
            "alpha": alpha,
            "beta": beta,
            "seconds": time.perf_counter() - t0,  # the epoch's steps and its validation
            "val_seconds": t_val,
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
            "rng": runs.get_rng_state(),
            "history": rows,
            "best": best,
            "network_id": runs.network_id(cfg, network),
            # ED_M's unit of length comes from the object, not the config: keep it with it.
            "voter_scale": runs.voter_scale_of(model),
        }
        # best before last: a kill between the two then only repeats this epoch on resume
        # (exact, so the same best is written again); the other order would resume past an
        # improved epoch whose _best.pt was never written.
        if improved:
            runs.save_checkpoint(state, runs.checkpoint_path(run_dir, obj_id, network, "best"))
        runs.save_checkpoint(state, last_path)
        if on_epoch is not None:
            on_epoch(rows)
        bar.set_postfix(
            epoch=epoch, loss=f"{row['train_loss']:.4f}", val=f"{val['score']:.3f}", lr=f"{lr:.1e}"
        )
        if recorder is not None:
            recorder.log_epoch(
                epoch, label, **{k: v for k, v in row.items() if k not in ("epoch", "step")}
            )
    bar.close()
    return rows


def _loader(
    dataset: Dataset,
    batch_size: int,
    n_samples: int,
    cfg: Config,
    obj_id: int,
    network: str,
    epoch: int | str,
) -> DataLoader:
    """This epoch's ``n_samples`` draws (whole permutations of ``dataset`` as long as they
    last), shuffled by a generator seeded from (seed, obj, network, epoch), so the order does
    not depend on whether the run was resumed."""
    gen = torch.Generator().manual_seed(runs.derive_seed(cfg.seed, obj_id, network, epoch))
    sampler = RandomSampler(dataset, num_samples=n_samples, generator=gen)
    return DataLoader(
        dataset, batch_size=batch_size, sampler=sampler, collate_fn=collate, num_workers=0
    )


@dataclass(frozen=True)
class Budget:
    """What one network trains on and for how long (``train.*`` for ED_S/ED_SM or ED_M).

    steps: optimizer steps in all, or 0: ``train.epochs`` passes over the training frames
        (the paper's budget). With steps, an epoch is a ``1/train.epochs`` share of them:
        the learning-rate steps, the alpha/beta switch, validation and checkpoints keep
        their places in epochs, so a budget of steps keeps the paper's proportions.
    batch: samples per step.  frames: training frames drawn from (0: all of them).
    val_samples: the fixed validation subset (0: the whole held-out share).
    (``train.seg_val_samples`` / ``reg_val_samples``).
    bn_batches: training batches re-estimating BatchNorm before each validation (0: none;
    ED_S and ED_SM ``train.seg_bn_batches``, or ``bn_batches`` when that is 0; ED_M
    ``bn_batches``).
    """

    steps: int
    batch: int
    frames: int
    val_samples: int
    epochs: int
    bn_batches: int

    @classmethod
    def of(cls, cfg: Config, network: str) -> Budget:
        t = cfg.train
        if network == "ed_m":
            return cls(
                t.reg_steps, t.batch_reg, t.reg_frames, t.reg_val_samples, t.epochs, t.bn_batches
            )
        bn = t.seg_bn_batches or t.bn_batches
        return cls(t.seg_steps, t.batch_seg, t.seg_frames, t.seg_val_samples, t.epochs, bn)

    def epoch_samples(self, n_frames: int) -> list[int]:
        """Samples drawn in each epoch (each epoch's steps x batch, or one pass)."""
        if self.steps == 0:
            return [n_frames] * self.epochs
        ends = [e * self.steps // self.epochs for e in range(self.epochs + 1)]
        return [(b - a) * self.batch for a, b in zip(ends[:-1], ends[1:])]

    def training_frames(self, train_set: Dataset) -> Dataset:
        """``frames`` of the training samples, evenly spaced (all of them when 0)."""
        n = len(train_set)
        if self.frames <= 0 or self.frames >= n:
            return train_set
        keep = np.unique(np.linspace(0, n - 1, self.frames).round().astype(int))
        return Subset(train_set, keep.tolist())

    def validation_subset(self, val_set: Dataset, seed: int, obj_id: int) -> Dataset:
        """``val_samples`` of the validation samples, drawn once from (seed, object)."""
        n = len(val_set)
        if self.val_samples <= 0 or self.val_samples >= n:
            return val_set
        pick = np.random.default_rng([seed, obj_id, 1]).choice(n, self.val_samples, False)
        return Subset(val_set, sorted(pick.tolist()))


def _bn_draws(
    train_set: Dataset, budget: Budget, cfg: Config, obj_id: int, network: str, epoch: int
) -> DataLoader:
    """``budget.bn_batches`` training batches drawn with this epoch's own seed, for
    ``train.bn_source = "seeded"`` (``"epoch"`` reuses the epoch's last batches)."""
    n = budget.bn_batches * budget.batch
    return _loader(train_set, budget.batch, n, cfg, obj_id, network, f"bn/{epoch}")


def _batch_norm_at_weights(
    model: Cascade | Parallel,
    network: str,
    batches: Any,
    device: torch.device,
    step_loss: Callable[..., Any],
    loss: tuple[losses.LossVariant, float, float],
) -> None:
    """:func:`recompute_batch_norm` of ``network`` over ``batches`` through the step's own
    forward (``loss``: the step's (variant, alpha, beta))."""
    forward = lambda b: step_loss(model, runs.to_device(b, device), *loss)  # noqa: E731
    recompute_batch_norm(model.networks()[network], forward, batches)


# --- data ----------------------------------------------------------------------------------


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


__all__ = ["train", "fit", "TrainResult", "Budget", "split_train_val"]
