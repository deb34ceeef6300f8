"""The one-command GPU check (issue 18): is the CUDA path right, how fast is it, and what
does the paper preset cost on this GPU?

    python -m rcvbench.devicecheck --prepare-data --data data/devicecheck  # once, with open3d
    python -m rcvbench.devicecheck --data data/devicecheck --out "$OUT"     # on the GPU
    python -m rcvbench.devicecheck --cpu-dry-run --out /tmp/dc              # CPU, seconds

Phases, in this order (``devicecheck.json`` and ``devicecheck.md`` in the output folder are
rewritten after each one, so a run cut short still leaves what it measured):

1. ``checks``: each CUDA op, the six backends, voting and the losses against their CPU
   results on the same inputs and weights (TF32 off while comparing; :data:`CHECKS`), then
   the repository's own CUDA tests (``pytest -k cuda`` on :data:`PYTEST_FILES`).
2. ``bench``: forward (eval mode, no grad) and training step (forward, loss, backward, Adam)
   of every backend at the paper width: ED_S at train.batch_seg x N scene points, ED_M at
   train.batch_reg x M voters, on real samples of the dataset, with peak GPU memory; beside
   the paper's parameter counts (Tab. convergenceTrainableParam), memory (25.1 GB, the
   cascade with PointNet++, Tab. e2evs2s) and training hours. Radial voting on the CPU and
   on the GPU, on one sample's voters with noisy radii.
3. ``train``: one object's cascade at the paper's sizes through :func:`rcvbench.train.fit`,
   a step budget per network (:func:`budgeted_config`, the one place that turns steps into
   config fields), steps/s measured on the training loop itself (data loading included).
4. ``eval``: the test split through :func:`rcvbench.evaluate.evaluate_sample` with ICP
   off: per-stage ms, fps beside the paper's 15, mIoU, VCS, ADD(S).
5. ``extrapolation``: the paper preset's training time on this GPU (:func:`extrapolate`),
   beside the paper's 16 h, under a stated training-set size (:data:`PAPER_TRAIN_SAMPLES`).

ICP and recording are off, and the dataset is generated beforehand on a machine that has
open3d (``--prepare-data``): this module imports neither open3d nor rerun, so it runs on
a GPU machine with only torch (any torch >= 2.4; nothing here depends on the pin). Asking
for the GPU check where torch sees no CUDA device is an error (exit 2). A check that
fails, or a phase that raises, is recorded and the run goes on; the exit status is then 1.
An out-of-memory error in the benchmark is a result (``oom``), not a failure.

``--budget-s`` scales the benchmark repetitions and the training steps (the CUDA checks and
the evaluation have fixed sizes); ``--cpu-dry-run`` runs every phase on the CPU at tiny
sizes, which CI does, so the path the GPU takes is exercised on every commit.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rcvbench import paper
from rcvbench.config import BACKENDS, Config, atomic_write_text, preset, validate
from rcvbench.errors import ConfigError, DatasetError, RcvbenchError

SCHEMA = 1
OUTPUT_JSON, OUTPUT_MD = "devicecheck.json", "devicecheck.md"
PYTEST_FILES = ("tests/test_voting.py",)  # test files whose CUDA tests import without open3d

# The paper's numbers this check prints ours beside (rcvbench.paper, the paper as data).
_CASCADE = ("cascade", "Lr+Lbce", False)
PAPER_FPS = paper.E2E_VS_S2S_LMO.value(_CASCADE, "fps")  # 15
PAPER_MEMORY_GB = paper.E2E_VS_S2S_LMO.value(_CASCADE, "memory_gb")  # 25.1, PointNet++
PAPER_HOURS = {b: paper.CONVERGENCE_PARAMS.value(b, "time_h") for b in BACKENDS}  # 16 h ...
PAPER_PARAMS_M = {b: paper.CONVERGENCE_PARAMS.value(b, "params_m") for b in BACKENDS}

# Training-set size per object assumed for the extrapolation. The paper trains on LINEMOD
# for LM-O and does not say how many frames per object; LINEMOD has about 1,200 real
# frames per object sequence (1,100-1,300), the usual pose-estimation split keeps ~15 % of
# them (about 180) for training. The first is our assumption, the second is printed too;
# the hours scale linearly with the size (hours per 1,000 samples are printed as well).
PAPER_TRAIN_SAMPLES = 1200
PAPER_TRAIN_SAMPLES_SMALL = 180


# --- sizes and budget ---------------------------------------------------------------------


@dataclass(frozen=True)
class Mode:
    """Sizes of one kind of run. GPU: the paper preset's; dry run: tiny, seconds on a CPU.

    width: backend size of the benchmark and the training; check_width / check_points: the
    backends and ops compared against the CPU (their CPU side must stay quick).
    """

    name: str
    device: str  # cuda | cpu
    dry: bool  # the dry run: tiny dataset, generated when --data is not given
    n_points: int
    n_foreground: int
    batch_seg: int
    batch_reg: int
    width: str
    check_width: str
    check_points: int
    rho: float
    budget_s: float  # default of --budget-s
    min_steps: int
    max_steps: int
    max_reps: int  # timed repetitions of a benchmark item at most


_PAPER = preset("paper")
GPU = Mode(
    "gpu",
    device="cuda",
    dry=False,
    n_points=_PAPER.data.n_points,
    n_foreground=_PAPER.data.n_foreground,
    batch_seg=_PAPER.train.batch_seg,
    batch_reg=_PAPER.train.batch_reg,
    width=_PAPER.model.size,
    check_width="smoke",
    check_points=4096,
    rho=_PAPER.voting.rho,
    budget_s=360.0,
    min_steps=20,
    max_steps=3000,
    max_reps=5,
)
DRY = Mode(
    "cpu-dry-run",
    device="cpu",
    dry=True,
    n_points=512,
    n_foreground=64,
    batch_seg=2,
    batch_reg=4,
    width="ci",
    check_width="ci",
    check_points=256,
    rho=0.01,
    budget_s=30.0,
    min_steps=2,
    max_steps=4,
    max_reps=1,
)

# Share of --budget-s each scaled phase may spend. The rest covers what does not scale:
# start-up, the CUDA checks, building the sample cache and the evaluation.
SHARES = {"bench": 0.30, "ed_s": 0.25, "ed_m": 0.10, "eval": 0.08}
OVERRUN = 0.25  # past the budget by this share, the benchmark skips the backends left
EVAL_GRID_DIAMETERS = 5.0  # the evaluation's accumulators: at most this many diameters a side
BUDGET_EPOCHS = 5  # epochs a step budget is cut into: validation and the schedule run 5x
BUDGET_LR = 1e-3  # as the smoke preset: a short run starts 10x above the paper's 1e-4


def budgeted_config(cfg: Config, network: str, steps: int, epochs: int = BUDGET_EPOCHS) -> Config:
    """``cfg`` with a budget of ``steps`` optimiser steps for ``network`` (ed_s | ed_m).

    The one place that turns a step budget into config fields (``train.seg_steps`` /
    ``reg_steps``; an epoch is a 1/epochs share of them). The schedule follows the CPU
    presets: lr ``BUDGET_LR``, its x0.1 step and the alpha/beta switch at 2/5 of the epochs.
    Returns a validated Config whose network trains exactly ``steps`` steps.
    """
    epochs = max(1, min(epochs, steps))
    at = max(1, round(epochs * 2 / 5))
    key = "reg_steps" if network == "ed_m" else "seg_steps"
    out = replace(
        cfg,
        train=replace(cfg.train, epochs=epochs, lr=BUDGET_LR, lr_step_epochs=at, **{key: steps}),
        loss=replace(cfg.loss, alpha_beta_switch_epoch=at),
    )
    return validate(out, f"devicecheck budget of {network}")


def budget_steps(seconds: float, step_s: float | None, mode: Mode) -> int:
    """Steps that fit ``seconds`` at ``step_s`` per step, clamped to the mode's range."""
    if not step_s or not math.isfinite(step_s) or step_s <= 0:
        return mode.min_steps
    return int(min(mode.max_steps, max(mode.min_steps, seconds // step_s)))


def base_config(mode: Mode, data_root: Path, backend: str, obj_id: int, threads: int) -> Config:
    """The paper preset at ``mode``'s sizes for one object, ICP and recording off."""
    cfg = preset("paper")
    cfg = replace(
        cfg,
        name=f"devicecheck-{mode.name}",
        data=replace(
            cfg.data,
            root=str(data_root),
            objects=(obj_id,),
            n_points=mode.n_points,
            n_foreground=mode.n_foreground,
        ),
        model=replace(cfg.model, backend=backend, size=mode.width),
        train=replace(
            cfg.train,
            batch_seg=mode.batch_seg,
            batch_reg=mode.batch_reg,
            device=mode.device,
            threads=threads,
        ),
        voting=replace(cfg.voting, rho=mode.rho),
        eval=replace(cfg.eval, icp=False),
        record=replace(cfg.record, enabled=False),
    )
    return validate(cfg, "devicecheck")


class Deadline:
    """Seconds since the start and left of the budget."""

    def __init__(self, budget_s: float):
        self.budget_s, self.t0 = float(budget_s), time.perf_counter()

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def left(self) -> float:
        return self.budget_s - self.elapsed()


# --- the dataset --------------------------------------------------------------------------


def synth_config(mode: Mode):
    """What ``--prepare-data`` generates: the paper preset's synth settings cut to 140
    training and 16 test frames (37.5 MiB measured, so the working tree that travels stays
    well under 64 MiB); the dry run takes the ci preset's handful of frames."""
    if mode.dry:
        return preset("ci").synth
    return replace(
        preset("paper").synth,
        train_scenes=28,
        train_frames_per_scene=5,
        test_scenes=2,
        test_frames_per_scene=8,
    )


def prepare_data(root: Path, mode: Mode, seed: int = 0, progress: bool = True) -> dict[str, Any]:
    """Generate the dataset this check trains and evaluates on (needs open3d: CPU side)."""
    from rcvbench.data import synth  # the only open3d user here, never on the GPU path

    report = synth.generate(root, synth_config(mode), seed=seed, progress=progress)
    return {"root": str(root), "frames": report.frames, "seconds": report.seconds, "mb": _mb(root)}


def open_data(root: Path):
    """The prepared dataset, or DatasetError saying how to make it."""
    from rcvbench.data.bop import BopDataset

    if not (Path(root) / "synth_info.json").exists() and not (Path(root) / "models").is_dir():
        raise DatasetError(
            f"{root}: no dataset (expected the folder written by "
            f"'python -m rcvbench.devicecheck --prepare-data --data {root}')"
        )
    return BopDataset(root)


def _mb(root: Path) -> float:
    return sum(f.stat().st_size for f in Path(root).rglob("*") if f.is_file()) / 2**20


# --- helpers: devices, timing, memory -----------------------------------------------------


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _reset_peak(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)


def _peak_gib(device: torch.device) -> dict[str, float | None]:
    """Peak allocated and reserved GPU memory since the last reset (None on the CPU)."""
    if device.type != "cuda":
        return {"peak_gib": None, "peak_reserved_gib": None}
    return {
        "peak_gib": torch.cuda.max_memory_allocated(device) / 2**30,
        "peak_reserved_gib": torch.cuda.max_memory_reserved(device) / 2**30,
    }


def _free(device: torch.device) -> None:
    """Give cached GPU memory back (after an OOM above all); nothing to do on the CPU."""
    if device.type == "cuda":
        gc.collect()
        torch.cuda.empty_cache()


def _is_oom(e: BaseException) -> bool:
    return isinstance(e, torch.cuda.OutOfMemoryError) or "out of memory" in str(e).lower()


class _NoTF32:
    """TF32 off (matmul and cuDNN) inside the block: comparisons against float32 CPU."""

    def __enter__(self):
        self.saved = (torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32)
        torch.backends.cuda.matmul.allow_tf32 = False
        torch.backends.cudnn.allow_tf32 = False

    def __exit__(self, *exc):
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = self.saved


def timed_runs(fn: Callable[[], Any], device: torch.device, budget_s: float, max_reps: int):
    """Time ``fn``: one warm-up call, then as many timed calls as fit ``budget_s`` (at most
    ``max_reps``), each waited for on the GPU. Peak memory covers all calls. A warm-up that
    alone took more than ``budget_s`` is the only call (``reps`` 0: ``ms`` is the warm-up's,
    one-time start-up costs included).

    Returns {ms (median), min_ms, reps, warmup_ms, peak_gib, peak_reserved_gib}.
    """
    _reset_peak(device)
    t0 = time.perf_counter()
    fn()
    _sync(device)
    warm = time.perf_counter() - t0
    reps = 0 if warm > budget_s else int(min(max_reps, max(1, (budget_s - warm) // warm)))
    times = [warm] if reps == 0 else []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t0)
    return {
        "ms": 1000 * float(np.median(times)),
        "min_ms": 1000 * float(np.min(times)),
        "reps": reps,
        "warmup_ms": 1000 * warm,
        **_peak_gib(device),
    }


# --- phase 1: CUDA against CPU ------------------------------------------------------------


@dataclass
class Check:
    """One comparison of the target device against the CPU."""

    name: str
    passed: bool
    detail: str
    error: float | None = None  # the largest disagreement (its unit is in ``detail``)
    seconds: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "passed": self.passed,
            "detail": self.detail,
            "error": self.error,
            "seconds": self.seconds,
        }


def compare_close(
    name: str, got: torch.Tensor, want: torch.Tensor, rtol: float, atol: float, frac: float = 1.0
) -> Check:
    """``got`` (any device) against the CPU's ``want``: elementwise |got - want| <= atol +
    rtol * max|want|, for at least ``frac`` of the elements (1.0: all of them)."""
    got, want = got.detach().cpu().double(), want.detach().cpu().double()
    if got.shape != want.shape:
        return Check(name, False, f"shape {tuple(got.shape)} vs CPU {tuple(want.shape)}", math.inf)
    if got.numel() == 0:
        return Check(name, True, "empty on both", 0.0)
    both_nan = torch.isnan(got) & torch.isnan(want)
    diff = torch.where(both_nan, torch.zeros_like(got), (got - want).abs())
    diff = torch.nan_to_num(diff, nan=math.inf)
    finite = want[torch.isfinite(want)].abs()
    tol = atol + rtol * (float(finite.max()) if finite.numel() else 0.0)
    within = float((diff <= tol).double().mean())
    err = float(diff.max())
    ok = within >= frac
    return Check(
        name,
        ok,
        f"max abs diff {err:.3g} (tol {tol:.3g}), {100 * within:.3f} % within"
        + ("" if frac >= 1.0 else f" (need {100 * frac:g} %)"),
        err,
    )


def compare_equal(name: str, got: torch.Tensor, want: torch.Tensor, frac: float = 1.0) -> Check:
    """Integer results (indices, counts): equal in at least ``frac`` of the elements."""
    got, want = got.detach().cpu(), want.detach().cpu()
    if got.shape != want.shape:
        return Check(name, False, f"shape {tuple(got.shape)} vs CPU {tuple(want.shape)}", math.inf)
    same = float((got == want).double().mean()) if got.numel() else 1.0
    return Check(
        name,
        same >= frac,
        f"{100 * same:.3f} % equal" + ("" if frac >= 1.0 else f" (need {100 * frac:g} %)"),
        1.0 - same,
    )


def _merge(name: str, parts: list[Check]) -> Check:
    """One check of several parts: passed if all passed, detail of each."""
    return Check(
        name,
        all(p.passed for p in parts),
        "; ".join(f"{p.name}: {p.detail}" for p in parts),
        max((p.error for p in parts if p.error is not None), default=None),
    )


def _cloud(b: int, n: int, seed: int) -> torch.Tensor:
    """Points in a 20 cm cube 1 m away (an object in a depth frame), (B, N, 3)."""
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, n, 3, generator=g) * 0.2 + torch.tensor([0.0, 0.0, 1.0])


def check_fps(dev: torch.device, n: int) -> Check:
    from rcvbench.ops import fps

    xyz = _cloud(2, n, 1)
    return compare_equal("fps", fps(xyz.to(dev), n // 4), fps(xyz, n // 4))


def check_knn(dev: torch.device, n: int) -> Check:
    from rcvbench.ops import knn

    ref, query = _cloud(2, n, 2), _cloud(2, n // 4, 3)
    d_dev, i_dev = knn(query.to(dev), ref.to(dev), 16)
    d_cpu, i_cpu = knn(query, ref, 16)
    return _merge(
        "knn",
        [
            compare_equal("idx", i_dev, i_cpu, frac=0.999),
            compare_close("dist2", d_dev, d_cpu, rtol=1e-5, atol=1e-9),
        ],
    )


def check_ball_query(dev: torch.device, n: int) -> Check:
    from rcvbench.ops import ball_query

    ref, query = _cloud(2, n, 4), _cloud(2, n // 4, 5)
    got = ball_query(query.to(dev), ref.to(dev), 0.02, 32)
    return compare_equal("ball_query", got, ball_query(query, ref, 0.02, 32), frac=0.999)


def check_group_interpolate(dev: torch.device, n: int) -> Check:
    from rcvbench.ops import group, interpolate, knn

    xyz, coarse = _cloud(2, n, 6), _cloud(2, n // 4, 7)
    feats = torch.randn(2, n // 4, 8, generator=torch.Generator().manual_seed(8))
    _, idx = knn(coarse, xyz, 8)
    f_all = torch.randn(2, n, 4, generator=torch.Generator().manual_seed(9))
    rel_cpu, grp_cpu = group(xyz, f_all, idx[..., 0], idx)
    rel_dev, grp_dev = group(xyz.to(dev), f_all.to(dev), idx[..., 0].to(dev), idx.to(dev))
    return _merge(
        "group+interpolate",
        [
            compare_close("group xyz", rel_dev, rel_cpu, rtol=0, atol=0),
            compare_close("group features", grp_dev, grp_cpu, rtol=0, atol=0),
            compare_close(
                "interpolate",
                interpolate(xyz.to(dev), coarse.to(dev), feats.to(dev)),
                interpolate(xyz, coarse, feats),
                rtol=1e-5,
                atol=1e-7,
            ),
        ],
    )


def check_normals_ppf_fpfh(dev: torch.device, n: int) -> Check:
    from rcvbench.ops import estimate_normals, fpfh, ppf

    xyz = _cloud(1, n, 10)
    n_cpu = estimate_normals(xyz, k=16, impl="kdtree")
    n_dev = estimate_normals(xyz.to(dev), k=16)
    # Normals agree up to round-off where the neighbourhood's smallest eigenvalue is
    # separated; compare |cos| of the angle between them (1 = same line, orientation rule
    # identical on both sides).
    cos = (n_dev.cpu() * n_cpu).sum(-1).abs()
    parts = [compare_close("normals |cos|", cos, torch.ones_like(cos), 0, 1e-4, frac=0.999)]
    p2 = xyz.roll(1, dims=1)
    n2 = n_cpu.roll(1, dims=1)
    parts.append(
        compare_close(
            "ppf",
            ppf(xyz.to(dev), n_cpu.to(dev), p2.to(dev), n2.to(dev)),
            ppf(xyz, n_cpu, p2, n2),
            rtol=1e-5,
            atol=1e-5,
        )
    )
    parts.append(
        compare_close(
            "fpfh",
            fpfh(xyz.to(dev), n_cpu.to(dev), 0.03, 32),
            fpfh(xyz, n_cpu, 0.03, 32, impl="kdtree"),
            rtol=1e-4,
            atol=1e-3,
            frac=0.999,
        )
    )
    return _merge("normals+ppf+fpfh", parts)


def check_mesh(dev: torch.device, n: int) -> Check:
    from rcvbench.ops import face_adjacency, faces_to_points, triangulate_delaunay

    uv = _cloud(1, n, 11)[0, :, :2]
    faces_cpu = triangulate_delaunay(uv)
    faces_dev = triangulate_delaunay(uv.to(dev))
    feats = torch.randn(len(faces_cpu), 6, generator=torch.Generator().manual_seed(12))
    return _merge(
        "mesh",
        [
            compare_equal("delaunay faces", faces_dev, faces_cpu),
            compare_equal("adjacency", face_adjacency(faces_dev), face_adjacency(faces_cpu)),
            compare_close(
                "faces_to_points",
                faces_to_points(feats.to(dev), faces_dev, n),
                faces_to_points(feats, faces_cpu, n),
                rtol=1e-6,
                atol=1e-7,
            ),
        ],
    )


def _voting_case(m: int, seed: int, noise: float = 0.003):
    """Voters on a 3 cm sphere, radii to 3 keypoints 6-10 cm away, metres, noisy."""
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(m, 3, generator=g)
    voters = torch.tensor([0.0, 0.0, 0.8]) + 0.03 * d / d.norm(dim=1, keepdim=True)
    kps = torch.tensor([0.0, 0.0, 0.8]) + torch.tensor(
        [[0.06, 0.01, -0.02], [-0.02, 0.08, 0.0], [0.0, -0.03, 0.1]]
    )
    radii = torch.cdist(voters, kps) + noise * torch.randn(m, 3, generator=g)
    return voters, radii.clamp_min(0)


def check_voting(dev: torch.device, n: int) -> Check:
    from rcvbench import voting

    voters, radii = _voting_case(max(64, n // 4), 13)
    cpu = voting.vote(voters, radii, 0.005)
    got = voting.vote(voters.to(dev), radii.to(dev), 0.005)
    return _merge(
        "voting",
        [
            compare_equal("counts", got.counts, cpu.counts),
            compare_equal("peaks", got.peaks, cpu.peaks),
            compare_close("keypoints", got.keypoints, cpu.keypoints, rtol=0, atol=1e-6),
        ],
    )


def check_losses(dev: torch.device, n: int) -> Check:
    from rcvbench import losses

    g = torch.Generator().manual_seed(14)
    logits = torch.randn(2, n, generator=g)
    labels = (torch.rand(2, n, generator=g) < 0.2).float()
    valid = torch.rand(2, n, generator=g) < 0.9
    pred = torch.rand(2, n // 4, 3, generator=g)
    target = torch.rand(2, n // 4, 3, generator=g)
    fg_valid = torch.rand(2, n // 4, generator=g) < 0.9
    parts = []
    for fname, fn, x, args in (
        ("bce", losses.bce, logits, (labels, valid)),
        ("seg_smooth_l1", losses.seg_smooth_l1, logits, (labels, valid)),
        ("residual", losses.residual_loss, pred, (target, fg_valid)),
        ("radial_pair", losses.radial_pair_loss, pred, (target, fg_valid)),
    ):
        values, grads = [], []
        for d in (torch.device("cpu"), dev):
            xd = x.to(d).requires_grad_(True)
            value = fn(xd, *(a.to(d) for a in args))
            value.backward()
            values.append(value.detach())
            grads.append(xd.grad)
        parts.append(compare_close(f"{fname} value", values[1], values[0], 1e-5, 1e-8))
        parts.append(compare_close(f"{fname} grad", grads[1], grads[0], 1e-5, 1e-10))
    return _merge("losses", parts)


def check_backend(name: str, width: str) -> Callable[[torch.device, int], Check]:
    """The backend ``name`` on the device against the CPU: the same weights (eval mode: no
    dropout, BatchNorm's running statistics), output and every parameter's gradient."""

    def run(dev: torch.device, n: int) -> Check:
        from rcvbench.backends import build_backend

        torch.manual_seed(15)
        net = build_backend(name, 0, 4, width).eval()
        net_dev = build_backend(name, 0, 4, width).eval()
        net_dev.load_state_dict(net.state_dict())
        net_dev.to(dev)
        g = torch.Generator().manual_seed(16)
        xyz = torch.rand(2, n, 3, generator=g) * 2 - 1
        w = torch.randn(2, n, 4, generator=g)
        out_cpu, out_dev = net(xyz), net_dev(xyz.to(dev))
        (out_cpu * w).sum().backward()
        (out_dev * w.to(dev)).sum().backward()
        parts = [compare_close("output", out_dev, out_cpu, 1e-3, 1e-6, frac=0.999)]
        worst = None
        for (pname, p_cpu), p_dev in zip(net.named_parameters(), net_dev.parameters()):
            if p_cpu.grad is None:
                continue
            c = compare_close(pname, p_dev.grad, p_cpu.grad, 1e-3, 1e-7, frac=0.999)
            if worst is None or (not c.passed, c.error) > (not worst.passed, worst.error):
                worst = c
        if worst is not None:
            parts.append(replace(worst, name=f"worst gradient ({worst.name})"))
        return _merge(f"backend {name}", parts)

    return run


def checks_for(mode: Mode) -> dict[str, Callable[[torch.device, int], Check]]:
    """Every comparison, by name: ops, voting, losses, then the six backends."""
    checks = {
        "fps": check_fps,
        "knn": check_knn,
        "ball_query": check_ball_query,
        "group_interpolate": check_group_interpolate,
        "normals_ppf_fpfh": check_normals_ppf_fpfh,
        "mesh": check_mesh,
        "voting": check_voting,
        "losses": check_losses,
    }
    for b in BACKENDS:
        checks[f"backend_{b}"] = check_backend(b, mode.check_width)
    return checks


CHECKS = checks_for(GPU)


def run_checks(device: torch.device, mode: Mode, deadline: Deadline, log) -> list[dict]:
    """Every comparison on ``device`` (the CPU in a dry run: the code runs, nothing is
    compared that could differ). A check that raises counts as failed."""
    rows = []
    with _NoTF32():
        for name, fn in checks_for(mode).items():
            t0 = time.perf_counter()
            try:
                c = fn(device, mode.check_points)
            except Exception as e:  # a crash on the device is the finding: record, go on
                c = Check(name, False, f"raised {type(e).__name__}: {e}")
            c.name, c.seconds = name, time.perf_counter() - t0
            log(f"  check {name}: {'ok' if c.passed else 'FAILED'} ({c.seconds:.1f} s) {c.detail}")
            rows.append(c.as_dict())
            _free(device)
    return rows


def run_pytest(files: tuple[str, ...] = PYTEST_FILES, timeout_s: float = 180) -> dict[str, Any]:
    """``pytest -q -k cuda`` on ``files`` in a subprocess; counts from its summary line."""
    root = Path(__file__).resolve().parents[1]
    paths = [str(root / f) for f in files if (root / f).exists()]
    if not paths:
        return {"status": "skipped", "detail": f"none of {', '.join(files)} found under {root}"}
    cmd = [sys.executable, "-m", "pytest", "-q", "-rs", "-k", "cuda", "-p", "no:cacheprovider"]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]),
    }
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(
            cmd + paths, cwd=root, env=env, capture_output=True, text=True, timeout=timeout_s
        )
    except subprocess.TimeoutExpired:
        return {"status": "failed", "detail": f"timed out after {timeout_s:.0f} s", "rc": None}
    out = (proc.stdout + proc.stderr).strip().splitlines()
    counts = {}
    for word in ("passed", "failed", "skipped", "error", "errors", "deselected"):
        for line in out[-3:]:
            for chunk in line.replace(",", " ,").split(","):
                bits = chunk.split()
                if len(bits) >= 2 and bits[1] == word and bits[0].isdigit():
                    counts[word.rstrip("s") if word == "errors" else word] = int(bits[0])
    ok = proc.returncode in (0, 5) and not counts.get("failed") and not counts.get("error")
    return {
        "status": "passed" if ok else "failed",
        "rc": proc.returncode,
        "files": list(files),
        "counts": counts,
        "seconds": time.perf_counter() - t0,
        "tail": "\n".join(out[-15:]),
    }


# --- phase 2: backends at the paper's sizes ----------------------------------------------


def _batches(samples, cfg: Config, device: torch.device) -> tuple[dict, dict]:
    """ED_S and ED_M batches of real samples (cycled when there are fewer than a batch)."""
    from rcvbench.data.samples import collate
    from rcvbench.runs import to_device

    n = len(samples)
    seg = collate([samples[i % n] for i in range(cfg.train.batch_seg)])
    reg = collate([samples[i % n] for i in range(cfg.train.batch_reg)])
    return to_device(seg, device), to_device(reg, device)


def bench_backends(
    cfg: Config,
    samples,
    device: torch.device,
    mode: Mode,
    seconds: float,
    deadline: Deadline,
    backends: tuple[str, ...] = BACKENDS,
    log=print,
) -> list[dict]:
    """Forward and training step of ED_S and ED_M for each backend at ``cfg``'s sizes.

    seconds: the whole benchmark's share; each of the 4 items of a backend gets an equal part
    (a slow item still runs once after its warm-up). Rows: backend, params (M) of each
    network, ``<net>_<forward|train>``: {ms, reps, peak_gib, ...} or {status: oom | error}.
    """
    from rcvbench import losses
    from rcvbench.backends import count_parameters
    from rcvbench.models import build_model
    from rcvbench.train import STEP_LOSSES

    seg_batch, reg_batch = _batches(samples, cfg, device)
    variant = losses.loss_variant(cfg.loss.name)
    item_s = seconds / (4 * max(1, len(backends)))
    rows = []
    for name in backends:
        row: dict[str, Any] = {
            "backend": name,
            "paper_params_m": PAPER_PARAMS_M.get(name),
            "paper_time_h": PAPER_HOURS.get(name),
        }
        if deadline.left() < -OVERRUN * deadline.budget_s:
            row["status"] = f"skipped: {100 * OVERRUN:.0f} % past --budget-s"
            rows.append(row)
            continue
        cfg_b = replace(cfg, model=replace(cfg.model, backend=name))
        torch.manual_seed(0)
        model = build_model(cfg_b, object_diameter=float(samples.model.diameter)).to(device)
        for network, batch in (("ed_s", seg_batch), ("ed_m", reg_batch)):
            module = model.networks()[network]
            row[f"{network}_params_m"] = count_parameters(module) / 1e6
            optimizer = torch.optim.Adam(module.parameters(), lr=cfg.train.lr)

            def forward(model=model, network=network, batch=batch):
                with torch.no_grad():
                    if network == "ed_s":
                        return model.segment(batch["points"])
                    return model.regress_voters(batch["fg_points"], batch["fg_valid"])[0]

            def train_step(model=model, network=network, batch=batch, optimizer=optimizer):
                loss, _ = STEP_LOSSES[network](model, batch, variant, 0.8, 0.2)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()

            for kind, fn, train_mode in (("forward", forward, False), ("train", train_step, True)):
                module.train(train_mode)
                key = f"{network}_{kind}"
                try:
                    row[key] = timed_runs(fn, device, item_s, mode.max_reps)
                except Exception as e:  # OOM is a result; anything else a failure
                    peak = _peak_gib(device)
                    status = "oom" if _is_oom(e) else "error"
                    row[key] = {"status": status, "detail": f"{type(e).__name__}: {e}"[:300]}
                    row[key].update(peak)
                    if status == "oom":
                        optimizer.zero_grad(set_to_none=True)
                _free(device)
                log(f"  bench {name} {key}: {_item_text(row[key])}")
            del optimizer
        del model
        _free(device)
        rows.append(row)
    return rows


def _item_text(item: dict) -> str:
    if "status" in item:
        return f"{item['status']} ({item.get('detail', '')[:120]})"
    mem = f", peak {item['peak_gib']:.2f} GiB" if item.get("peak_gib") is not None else ""
    return f"{item['ms']:.1f} ms x{item['reps'] or 'warm-up only'}{mem}"


def bench_voting(samples, cfg: Config, device: torch.device, mode: Mode) -> dict[str, Any]:
    """Radial voting of one sample's GT voters with radii + 5 mm noise, CPU and device."""
    from rcvbench import voting

    s = samples[0]
    valid = s["fg_valid"].bool()
    voters = s["fg_points"][valid]
    g = torch.Generator().manual_seed(17)
    radii = (s["radii"][valid] + 0.005 * torch.randn(s["radii"][valid].shape, generator=g)).clamp(0)
    out: dict[str, Any] = {"voters": int(valid.sum()), "rho": cfg.voting.rho, "noise_m": 0.005}
    if len(voters) < 3:
        return {**out, "status": "skipped: fewer than 3 voters in the first sample"}
    for name, dev in (("cpu", torch.device("cpu")), ("device", device)):
        v, r = voters.to(dev), radii.to(dev)
        try:
            out[name] = timed_runs(
                lambda v=v, r=r: voting.vote(v, r, cfg.voting.rho), dev, 2.0, mode.max_reps
            )
        except RcvbenchError as e:  # e.g. the grid is over voxel_budget
            out[name] = {"status": "error", "detail": str(e)[:300]}
    return out


# --- phase 3: training the cascade of one object -----------------------------------------


class StepTimer:
    """A ``recorder`` for :func:`rcvbench.train.fit`: stamps each step (after its
    ``loss.item()``, which waits for the GPU) and each epoch's end (after validation and
    checkpoints). ``summary`` splits the time into steps and per-epoch overhead."""

    enabled = False  # not a recording: evaluate() would otherwise ask for frame details

    def __init__(self):
        self.events: list[tuple[float, str]] = [(time.perf_counter(), "start")]

    def log_step(self, step: int, network: str, **scalars: float) -> None:
        self.events.append((time.perf_counter(), "step"))

    def log_epoch(self, epoch: int, network: str, **scalars: float) -> None:
        self.events.append((time.perf_counter(), "epoch"))

    def summary(self, warmup: int = 2) -> dict[str, float]:
        """steps, steps_per_s (the steps after the first ``warmup``, which carry CUDA and
        allocator start-up), step_s, epoch_overhead_s (mean end-of-epoch gap), wall_s."""
        steps, overhead = [], []
        for (t_a, _), (t_b, kind) in zip(self.events, self.events[1:]):
            (steps if kind == "step" else overhead).append(t_b - t_a)
        steady = steps[warmup:] if len(steps) > warmup else steps
        step_s = float(np.mean(steady)) if steady else math.nan
        return {
            "steps": len(steps),
            "steps_per_s": 1.0 / step_s if step_s > 0 else math.nan,
            "step_s": step_s,
            "first_step_s": steps[0] if steps else math.nan,
            "epochs": len(overhead),
            "epoch_overhead_s": float(np.mean(overhead)) if overhead else 0.0,
            "wall_s": self.events[-1][0] - self.events[0][0],
        }


class TimedDataset(torch.utils.data.Dataset):
    """``dataset`` that adds up the seconds spent in ``__getitem__`` (data loading)."""

    def __init__(self, dataset):
        self.dataset, self.seconds = dataset, 0.0

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i):
        t0 = time.perf_counter()
        try:
            return self.dataset[i]
        finally:
            self.seconds += time.perf_counter() - t0


def warm_cache(samples, log=print) -> dict[str, float]:
    """Build every sample once (into the cache), then time reading a few back."""
    t0 = time.perf_counter()
    for i in range(len(samples)):
        samples.sample(i)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    k = min(8, len(samples))
    for i in range(k):
        samples[i]
    read = (time.perf_counter() - t0) / max(k, 1)
    log(f"  {len(samples)} {samples.split} samples: built {build:.1f} s, read {read * 1e3:.1f} ms")
    return {"samples": len(samples), "build_s": build, "read_s": read}


def train_object(
    cfg: Config,
    samples,
    work: Path,
    device: torch.device,
    steps: dict[str, int],
    log=print,
) -> dict[str, Any]:
    """Train ED_S then ED_M of ``samples``' object with :func:`rcvbench.train.fit`, each
    for its step budget (:func:`budgeted_config`). Returns per network: the budget, the
    StepTimer summary, data-loading seconds, peak memory and the validation scores."""
    from rcvbench import runs, train
    from rcvbench.models import build_model

    obj_id = cfg.data.objects[0]
    train_set, val_set = train.split_train_val(samples, cfg, obj_id)
    runs.seed_everything(runs.derive_seed(cfg.seed, obj_id, "init"))
    model = build_model(cfg, object_diameter=float(samples.model.diameter)).to(device)
    out: dict[str, Any] = {
        "obj_id": obj_id,
        "train_samples": len(train_set),
        "val_samples": len(val_set),
        "networks": {},
    }
    for network in model.networks():
        ncfg = budgeted_config(cfg, network, steps[network])
        timer, timed = StepTimer(), TimedDataset(train_set)
        _reset_peak(device)
        rows = train.fit(
            model,
            network,
            obj_id,
            timed,
            val_set,
            ncfg,
            work,
            device,
            resume=False,
            progress=False,
            recorder=timer,
        )
        s = timer.summary()
        best = train.best_row(rows) or {}
        last = rows[-1] if rows else {}
        out["networks"][network] = {
            "budget_steps": steps[network],
            "epochs": ncfg.train.epochs,
            "batch": ncfg.train.batch_reg if network == "ed_m" else ncfg.train.batch_seg,
            **s,
            "data_s": timed.seconds,
            "data_share": timed.seconds / max(s["steps"] * s["step_s"], 1e-9),
            "val_s_per_sample": s["epoch_overhead_s"] / max(len(val_set), 1),
            **_peak_gib(device),
            "best": {k: best.get(k) for k in ("epoch", "val_loss", "val_miou", "val_vcs")},
            "last": {
                k: last.get(k) for k in ("epoch", "train_loss", "val_loss", "val_miou", "val_vcs")
            },
            "config_budget": {
                "epochs": ncfg.train.epochs,
                "seg_steps": ncfg.train.seg_steps,
                "reg_steps": ncfg.train.reg_steps,
                "lr": ncfg.train.lr,
                "lr_step_epochs": ncfg.train.lr_step_epochs,
                "alpha_beta_switch_epoch": ncfg.loss.alpha_beta_switch_epoch,
            },
        }
        log(
            f"  train {network}: {s['steps']} steps, {s['steps_per_s']:.2f} steps/s, "
            f"wall {s['wall_s']:.1f} s, data {timed.seconds:.1f} s"
        )
    return out


# --- phase 4: evaluation without ICP ------------------------------------------------------


def eval_config(cfg: Config, diameter: float) -> Config:
    """``cfg`` with voting.voxel_budget capped at a cube of :data:`EVAL_GRID_DIAMETERS`
    object diameters. A prediction that could be right never needs more (voters span one
    diameter, radii reach keypoints at most ~1.5 diameters away), while an undertrained
    network's scene-wide voters ask for up to the preset's 64 M voxels, which took 2-200 s
    a frame on the CPU where evaluate votes (measured here, 2 busy cores): the frame then
    fails at once instead of eating the device's minutes."""
    cap = math.ceil(EVAL_GRID_DIAMETERS * diameter / cfg.voting.rho) ** 3
    voting = replace(cfg.voting, voxel_budget=min(cfg.voting.voxel_budget, cap))
    return validate(replace(cfg, voting=voting), "devicecheck evaluation")


def evaluate_object(
    cfg: Config,
    samples,
    work: Path,
    device: torch.device,
    steps: dict[str, int],
    seconds: float,
    min_frames: int = 3,
) -> dict[str, Any]:
    """The trained cascade (each network's ``_best.pt``) over ``samples`` (the test split)
    with :func:`rcvbench.evaluate.evaluate_sample`, ICP off, voxels capped (:func:`eval_config`).

    One frame is run first and dropped (CUDA warm-up); then frames in order until
    ``seconds`` are spent (at least ``min_frames``). Returns the summary of those rows,
    stage timings over all of them and over the frames that gave a pose (``*_posed``).
    """
    from collections import Counter

    from rcvbench import evaluate, runs
    from rcvbench.models import build_model

    obj_id, obj = cfg.data.objects[0], samples.model
    cfg = eval_config(cfg, float(obj.diameter))
    model = build_model(cfg, object_diameter=float(obj.diameter))
    for network in model.networks():
        ncfg = budgeted_config(cfg, network, steps[network])
        path = runs.checkpoint_path(work, obj_id, network, "best")
        runs.load_network(model, network, runs.load_checkpoint(path, ncfg, network, device))
    model = model.to(device).eval()
    gen = torch.Generator(device=device).manual_seed(
        runs.derive_seed(cfg.seed, obj_id, "eval") % 2**63
    )
    t0 = time.perf_counter()
    warm = evaluate.evaluate_sample(samples[0], model, obj, cfg, gen).row
    warm_s = time.perf_counter() - t0
    rows, t0 = [], time.perf_counter()
    for i in range(len(samples)):
        if len(rows) >= min_frames and time.perf_counter() - t0 > seconds:
            break
        rows.append(evaluate.evaluate_sample(samples[i], model, obj, cfg, gen).row)
    summary = evaluate.summarise(rows)["mean"]
    posed = [r for r in rows if not r["failed"]]

    def mean_ms(rs, key):
        return 1000 * float(np.mean([r[key] for r in rs])) if rs else math.nan

    total_posed = mean_ms(posed, "t_total")
    return {
        "frames": len(rows),
        "frames_available": len(samples),
        "icp": cfg.eval.icp,
        "voxel_budget": cfg.voting.voxel_budget,
        "warmup_frame_ms": 1000 * warm_s,
        "warmup_t_total_ms": 1000 * warm["t_total"],
        "stage_ms": {s: summary.get(f"t_{s}_ms") for s in evaluate.STAGES},
        "stage_ms_posed": {s: mean_ms(posed, f"t_{s}") for s in evaluate.STAGES},
        "t_total_ms": mean_ms(rows, "t_total"),
        "t_total_ms_posed": total_posed,
        "fps": summary.get("fps"),
        "fps_posed": 1000 / total_posed if posed else math.nan,
        "paper_fps": PAPER_FPS,
        "miou": summary.get("miou"),
        "vcs": summary.get("vcs"),
        "add_s_acc": summary.get("add_s_acc"),
        "add_s_auc": summary.get("add_s_auc"),
        "kp_err_mm": summary.get("kp_err_mm"),
        "failed": summary.get("failed"),
        "failures": dict(Counter(r["failure"].split(":")[0] for r in rows if r["failed"])),
    }


# --- phase 5: the paper preset's training time --------------------------------------------


def paper_hours(
    step_s: dict[str, float],
    n_train: int,
    cfg: Config | None = None,
    val_s_per_sample: dict[str, float] | None = None,
) -> dict[str, float]:
    """Hours to train ED_S and ED_M with the paper preset on ``n_train`` samples per object.

    step_s: seconds per optimiser step of ``ed_s`` (batch train.batch_seg) and ``ed_m``
    (batch train.batch_reg). Each of train.epochs epochs takes ceil(n_train / batch) steps
    plus, if ``val_s_per_sample`` is given, validation of train.val_fraction * n_train
    samples (and the checkpoints, which that per-sample time also carries).
    """
    cfg = cfg or preset("paper")
    t = cfg.train
    n_val = max(1, round(t.val_fraction * n_train))
    out = {}
    for network, batch in (("ed_s", t.batch_seg), ("ed_m", t.batch_reg)):
        per_epoch = math.ceil((n_train - n_val) / batch) * step_s[network]
        if val_s_per_sample:
            per_epoch += n_val * val_s_per_sample[network]
        out[network] = t.epochs * per_epoch / 3600
    out["total"] = out["ed_s"] + out["ed_m"]
    return out


def extrapolate(train_result: dict[str, Any], bench_rows: list[dict]) -> dict[str, Any]:
    """The paper preset (250 epochs, batch 8 / 32) on this GPU, from the training loop's
    measured step times (data loading and validation included) and, per backend, from the
    benchmark's training steps (GPU work only), for :data:`PAPER_TRAIN_SAMPLES` samples."""
    cfg = preset("paper")
    out: dict[str, Any] = {
        "epochs": cfg.train.epochs,
        "batch_seg": cfg.train.batch_seg,
        "batch_reg": cfg.train.batch_reg,
        "train_samples": PAPER_TRAIN_SAMPLES,
        "train_samples_small": PAPER_TRAIN_SAMPLES_SMALL,
        "paper_hours": PAPER_HOURS,
        "assumption": (
            f"{PAPER_TRAIN_SAMPLES} training samples per object (about a LINEMOD object "
            f"sequence; {PAPER_TRAIN_SAMPLES_SMALL} for the usual ~15 % split), "
            f"{cfg.train.val_fraction:.0%} of them held out for validation every epoch, "
            "one object; the paper (three RTX6000 GPUs) does not say its training-set size"
        ),
    }
    nets = (train_result or {}).get("networks", {})
    if all(n in nets and math.isfinite(nets[n]["step_s"]) for n in ("ed_s", "ed_m")):
        step_s = {n: nets[n]["step_s"] for n in ("ed_s", "ed_m")}
        val = {n: nets[n]["val_s_per_sample"] for n in ("ed_s", "ed_m")}
        out["training_loop"] = {
            "backend": train_result.get("backend"),
            "hours": paper_hours(step_s, PAPER_TRAIN_SAMPLES, cfg, val),
            "hours_small": paper_hours(step_s, PAPER_TRAIN_SAMPLES_SMALL, cfg, val),
            "hours_per_1000": paper_hours(step_s, 1000, cfg, val)["total"],
        }
    per_backend = {}
    for row in bench_rows or []:
        items = [row.get("ed_s_train", {}), row.get("ed_m_train", {})]
        if all("ms" in it for it in items):
            step_s = {"ed_s": items[0]["ms"] / 1000, "ed_m": items[1]["ms"] / 1000}
            per_backend[row["backend"]] = paper_hours(step_s, PAPER_TRAIN_SAMPLES, cfg)["total"]
        else:
            per_backend[row["backend"]] = None
    out["bench_hours"] = per_backend
    return out


# --- the environment ----------------------------------------------------------------------


def environment(device: torch.device) -> dict[str, Any]:
    """What ran it: Python, torch, CUDA, the GPU, threads, float32 precision settings."""
    env: dict[str, Any] = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "cuda_available": torch.cuda.is_available(),
        "torch_cuda": torch.version.cuda,
        "cudnn": torch.backends.cudnn.version() if torch.backends.cudnn.is_available() else None,
        "matmul_allow_tf32": torch.backends.cuda.matmul.allow_tf32,
        "cudnn_allow_tf32": torch.backends.cudnn.allow_tf32,
        "float32_matmul_precision": torch.get_float32_matmul_precision(),
        "device": str(device),
    }
    if device.type == "cuda":
        p = torch.cuda.get_device_properties(device)
        env.update(
            gpu=p.name,
            gpu_memory_gib=p.total_memory / 2**30,
            gpu_capability=f"{p.major}.{p.minor}",
            gpu_sms=p.multi_processor_count,
        )
    if shutil.which("nvidia-smi"):
        try:
            q = "--query-gpu=name,driver_version,memory.total,clocks.max.sm"
            env["nvidia_smi"] = subprocess.run(
                ["nvidia-smi", q, "--format=csv,noheader"],
                capture_output=True,
                text=True,
                timeout=20,
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            pass
    return env


def heavy_modules() -> dict[str, bool]:
    """Whether open3d or rerun got imported (the GPU path must import neither)."""
    return {m: m in sys.modules and sys.modules[m] is not None for m in ("open3d", "rerun")}


# --- writing the results ------------------------------------------------------------------


def plain(x: Any) -> Any:
    """JSON-safe copy: NaN/inf -> None, numpy scalars -> Python, paths -> str."""
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, Path):
        return str(x)
    return x


def _f(x: Any, spec: str = ".1f", unit: str = "") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:{spec}}{unit}"


def _cell(item: dict | None, key: str = "ms", spec: str = ".1f") -> str:
    if not item:
        return "-"
    if "status" in item:
        return item["status"]
    return _f(item.get(key), spec) + ("*" if key == "ms" and item.get("reps") == 0 else "")


def markdown(result: dict[str, Any]) -> str:
    """The Markdown report (``reports/gpu.md`` is made from it)."""
    env, s, ph = result["environment"], result["settings"], result["phases"]
    gpu = env.get("gpu") or "no GPU (CPU dry run)"
    lines = [
        f"# rcvbench device check ({result['mode']})",
        "",
        f"{gpu}; torch {env['torch']} (CUDA {env.get('torch_cuda')}), Python {env['python']}, "
        f"{env['cpu_count']} CPUs, {env['torch_threads']} torch threads. "
        f"Started {result['started']}, {result['seconds']:.0f} s of a {s['budget_s']:.0f} s budget."
        + (f" Note: {s['note']}." if s.get("note") else ""),
        "",
        f"**ICP off, recording off.** Backend `{s['backend']}`, object {s['obj_id']}, "
        f"N = {s['n_points']}, M = {s['n_foreground']}, batch {s['batch_seg']} / "
        f"{s['batch_reg']}, width `{s['width']}`, rho {1000 * s['rho']:.0f} mm. "
        f"Dataset `{s['data']}` ({_f(s.get('data_mb'), '.1f')} MB). "
        f"Float32: matmul TF32 {env['matmul_allow_tf32']}, cuDNN TF32 {env['cudnn_allow_tf32']} "
        "in the benchmark and training; both off in the CUDA checks. "
        f"open3d imported: {result['modules']['open3d']}, rerun imported: "
        f"{result['modules']['rerun']}.",
        "",
    ]
    if result["failures"]:
        lines += ["**Failures:** " + "; ".join(result["failures"]), ""]
    if result["dry"]:
        lines += [
            "_Dry run: every phase ran on the CPU at tiny sizes; the comparisons compare the "
            "CPU with itself and no number below says anything about a GPU._",
            "",
        ]

    checks = ph.get("checks")
    if checks:
        lines += [
            "## 1. CUDA against CPU",
            "",
            "| check | result | s | detail |",
            "|---|---|---|---|",
        ]
        for c in checks["items"]:
            lines.append(
                f"| {c['name']} | {'pass' if c['passed'] else '**FAIL**'} | "
                f"{_f(c['seconds'])} | {c['detail']} |"
            )
        pt = checks.get("pytest", {})
        lines += [
            "",
            f"pytest -k cuda ({', '.join(pt.get('files', []))}): {pt.get('status')} "
            f"{pt.get('counts', '')}",
            "",
        ]

    bench = ph.get("bench")
    if bench:
        lines += [
            "## 2. Backends at the paper's sizes",
            "",
            f"ED_S: batch {s['batch_seg']} x N = {s['n_points']}; ED_M: batch {s['batch_reg']} x "
            f"M = {s['n_foreground']}; real samples. Forward: eval mode, no grad. Train: forward, "
            "loss, backward, Adam. Median ms of the timed repetitions after one warm-up; peak "
            "GiB = torch.cuda.max_memory_allocated over the item (weights and Adam state "
            f"included). Paper memory: {PAPER_MEMORY_GB} GB for the PointNet++ cascade "
            "(Tab. e2evs2s, no per-backend figure). Hours: the paper preset extrapolated from "
            "the train-step times alone (no data loading or validation; section 5). * = one "
            "call only, its warm-up (start-up costs included).",
            "",
            "| backend | params M ED_S / ED_M (paper) | ED_S fwd ms | ED_S train ms | "
            "ED_S peak GiB fwd / train | ED_M fwd ms | ED_M train ms | ED_M peak GiB train | "
            "h (paper h) |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        hours = (ph.get("extrapolation") or {}).get("bench_hours", {})
        for r in bench["backends"]:
            if "ed_s_params_m" not in r:
                lines.append(f"| {r['backend']} | {r.get('status', '-')} ||||||||")
                continue
            lines.append(
                f"| {r['backend']} | {_f(r['ed_s_params_m'], '.2f')} / "
                f"{_f(r['ed_m_params_m'], '.2f')} ({_f(r['paper_params_m'])}) | "
                f"{_cell(r.get('ed_s_forward'))} | {_cell(r.get('ed_s_train'))} | "
                f"{_cell(r.get('ed_s_forward'), 'peak_gib', '.2f')} / "
                f"{_cell(r.get('ed_s_train'), 'peak_gib', '.2f')} | "
                f"{_cell(r.get('ed_m_forward'))} | {_cell(r.get('ed_m_train'))} | "
                f"{_cell(r.get('ed_m_train'), 'peak_gib', '.2f')} | "
                f"{_f(hours.get(r['backend']))} ({_f(r['paper_time_h'], '.0f')}) |"
            )
        v = bench.get("voting", {})
        if "cpu" in v:
            lines += [
                "",
                f"Radial voting, {v['voters']} voters, K = 3, rho {1000 * v['rho']:.0f} mm, radii "
                f"+ {1000 * v['noise_m']:.0f} mm noise: CPU {_cell(v.get('cpu'))} ms, "
                f"{s['device']} {_cell(v.get('device'))} ms (evaluate votes on the CPU).",
            ]
        lines.append("")

    tr = ph.get("train")
    if tr:
        lines += [
            "## 3. Training one object's cascade",
            "",
            f"`rcvbench.train.fit` per network on {tr['train_samples']} training samples "
            f"({tr['val_samples']} held out for validation); sample cache built in "
            f"{_f(tr['cache']['build_s'])} s beforehand. Steps/s: mean over the steps after "
            "the first two, data loading included (num_workers = 0, cached samples).",
            "",
            "| network | steps (epochs) | steps/s | data share | first step s | "
            "epoch overhead s | wall s | peak GiB | best val mIoU / VCS |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for net, n in tr["networks"].items():
            best = n["best"]
            lines.append(
                f"| {net} | {n['steps']} ({n['epochs']}) | "
                f"{_f(n['steps_per_s'], '.2f')} | {_f(100 * n['data_share'], '.0f', ' %')} | "
                f"{_f(n['first_step_s'], '.2f')} | {_f(n['epoch_overhead_s'], '.2f')} | "
                f"{_f(n['wall_s'])} | {_f(n.get('peak_gib'), '.2f')} | "
                f"{_f(best.get('val_miou'), '.3f')} / {_f(best.get('val_vcs'), '.3f')} |"
            )
        lines.append("")

    ev = ph.get("eval")
    if ev:

        def stages(st):
            return ", ".join(f"{k} {_f(v)}" for k, v in st.items())

        fails = ", ".join(f"{n} {k}" for k, n in ev["failures"].items()) or "none"
        lines += [
            "## 4. Evaluation of the test split (no ICP)",
            "",
            f"{ev['frames']} of {ev['frames_available']} frames (as many as the time allowed) "
            f"after one warm-up frame ({_f(ev['warmup_frame_ms'])} ms); accumulators capped at "
            f"{ev['voxel_budget']:,} voxels ({EVAL_GRID_DIAMETERS:g} object diameters a side). "
            f"Stage ms, mean of all frames: {stages(ev['stage_ms'])}; total "
            f"{_f(ev['t_total_ms'])} ms = **{_f(ev['fps'])} fps** (paper: {ev['paper_fps']:.0f} "
            f"fps). Frames that gave a pose: {stages(ev['stage_ms_posed'])}; total "
            f"{_f(ev['t_total_ms_posed'])} ms = {_f(ev['fps_posed'])} fps. The total runs from "
            "the normalised cloud to the pose: reading the depth image and sampling the N "
            "points are not in it.",
            "",
            f"mIoU {_f(ev['miou'])} %, VCS {_f(ev['vcs'])} %, ADD(S) {_f(ev['add_s_acc'])} % "
            f"(AUC {_f(ev['add_s_auc'])}), keypoint error {_f(ev['kp_err_mm'])} mm; "
            f"{_f(ev['failed'], '.0f')} frames without a pose ({fails}). After a budget of "
            "minutes on a small synthetic set these say whether the pipeline learns, not how "
            "well it can.",
            "",
        ]

    ex = ph.get("extrapolation")
    if ex:
        lines += ["## 5. The paper preset's training time on this machine", ""]
        lines.append(
            f"{ex['epochs']} epochs, batch {ex['batch_seg']} / {ex['batch_reg']}; assumption: "
            f"{ex['assumption']}."
        )
        loop = ex.get("training_loop")
        if loop:
            h = loop["hours"]
            lines += [
                "",
                f"From the training loop ({s['backend']}, data loading and validation in): "
                f"ED_S {_f(h['ed_s'])} h + ED_M {_f(h['ed_m'])} h = **{_f(h['total'])} h** per "
                f"object for {ex['train_samples']} samples ({_f(loop['hours_small']['total'])} h "
                f"for {ex['train_samples_small']}; {_f(loop['hours_per_1000'], '.2f')} h per "
                f"1,000 samples), beside the paper's {PAPER_HOURS['pointnet2']:.0f} h for "
                "PointNet++ on three RTX6000.",
            ]
        lines.append("")

    if result["notes"]:
        lines += ["## Notes", ""] + [f"- {n}" for n in result["notes"]] + [""]
    return "\n".join(lines)


def write_outputs(out: Path, result: dict[str, Any]) -> None:
    """devicecheck.json and devicecheck.md in ``out``, each written atomically."""
    atomic_write_text(out / OUTPUT_JSON, json.dumps(plain(result), indent=1, allow_nan=False))
    atomic_write_text(out / OUTPUT_MD, markdown(plain(result)))


# --- the whole check ----------------------------------------------------------------------


def run(args: argparse.Namespace, mode: Mode | None = None, log=print) -> dict[str, Any]:
    """Every phase (see the module docstring); returns the result written to ``args.out``.

    mode: :data:`GPU` or :data:`DRY` by ``args.cpu_dry_run``, unless given (another size).
    """
    mode = mode or (DRY if args.cpu_dry_run else GPU)
    if mode.device == "cuda" and not torch.cuda.is_available():
        raise ConfigError(
            f"the GPU check needs CUDA, but torch {torch.__version__} sees no "
            "CUDA device (use --cpu-dry-run to run the same path on the CPU)"
        )
    data = Path(args.data) if args.data else None
    if data is None and not mode.dry:
        raise ConfigError(
            "--data is required on the GPU (a dataset prepared beforehand with "
            "'python -m rcvbench.devicecheck --prepare-data --data DIR', carried along)"
        )
    if data is not None:
        dataset = open_data(data)  # DatasetError before anything is written or started
    device = torch.device(mode.device)
    budget = args.budget_s if args.budget_s is not None else mode.budget_s
    threads = args.threads or (1 if mode.dry else os.cpu_count() or 1)
    torch.set_num_threads(threads)
    deadline = Deadline(budget)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="rcvbench-devicecheck-"))
    if data is None:
        data = work / "dataset"
        log(f"[data] generating the dry run's dataset into {data}")
        prepare_data(data, mode, progress=False)
        dataset = open_data(data)
    cfg = base_config(mode, data, args.backend, args.obj, threads)

    result: dict[str, Any] = {
        "schema": SCHEMA,
        "mode": mode.name,
        "dry": mode.dry,
        "started": datetime.now(UTC).isoformat(timespec="seconds"),
        "seconds": 0.0,
        "settings": {
            "budget_s": budget,
            "icp": cfg.eval.icp,
            "recording": cfg.record.enabled,
            "backend": cfg.model.backend,
            "obj_id": args.obj,
            "n_points": cfg.data.n_points,
            "n_foreground": cfg.data.n_foreground,
            "batch_seg": cfg.train.batch_seg,
            "batch_reg": cfg.train.batch_reg,
            "width": cfg.model.size,
            "check_width": mode.check_width,
            "check_points": mode.check_points,
            "rho": cfg.voting.rho,
            "data": str(data),
            "data_mb": _mb(data),
            "device": str(device),
            "note": args.note,
            "skip": sorted(args.skip),
        },
        "environment": environment(device),
        "phases": {},
        "failures": [],
        "notes": [],
        "modules": heavy_modules(),
    }

    def save():
        result["seconds"] = deadline.elapsed()
        result["modules"] = heavy_modules()
        write_outputs(out, result)

    def phase(name: str, fn: Callable[[], Any]) -> Any:
        if name in args.skip:
            result["notes"].append(f"phase {name} skipped (--skip)")
            return None
        log(f"[{name}] {deadline.elapsed():.0f} s in, {deadline.left():.0f} s of the budget left")
        try:
            value = fn()
        except Exception as e:  # record, write, go on: the other phases still tell something
            result["failures"].append(f"phase {name} raised {type(e).__name__}: {e}"[:500])
            log(f"[{name}] FAILED: {type(e).__name__}: {e}")
            value = None
        else:
            if value is not None:
                result["phases"][name] = value
        _free(device)
        save()
        return value

    save()
    # Samples first: the benchmark runs on real clouds, and training must not pay for
    # building them. The cache lives in the work folder (it is large: ~1 MB a sample).
    from rcvbench.data.open import sample_source

    source = sample_source(cfg, work, dataset, progress=False)
    obj = args.obj
    train_samples = source(cfg.data.train_split, obj)
    test_samples = source(cfg.data.test_split, obj)
    cache = {"train": warm_cache(train_samples, log), "test": warm_cache(test_samples, log)}

    def checks():
        items = run_checks(device, mode, deadline, log)
        pt = run_pytest() if "pytest" not in args.skip else {"status": "skipped (--skip)"}
        for c in items:
            if not c["passed"]:
                result["failures"].append(f"check {c['name']}: {c['detail']}")
        if pt.get("status") == "failed":
            result["failures"].append(f"pytest -k cuda failed: {pt.get('tail', '')[-300:]}")
        return {"target": str(device), "items": items, "pytest": pt}

    phase("checks", checks)

    def bench():
        backends = tuple(args.backends) if args.backends else BACKENDS
        rows = bench_backends(
            cfg, train_samples, device, mode, SHARES["bench"] * budget, deadline, backends, log
        )
        for r in rows:
            for k, v in r.items():
                if isinstance(v, dict) and v.get("status") == "error":
                    result["failures"].append(f"bench {r['backend']} {k}: {v['detail']}")
        return {"backends": rows, "voting": bench_voting(train_samples, cfg, device, mode)}

    bench_result = phase("bench", bench)

    # Step budgets from the benchmark's train-step time of the trained backend plus reading
    # a batch from the cache; --steps-seg / --steps-reg pin them.
    rows = (bench_result or {}).get("backends", [])
    row = next((r for r in rows if r["backend"] == args.backend), {})
    # Training shrinks (to the mode's minimum steps) when the phases before it overran.
    planned = (SHARES["ed_s"] + SHARES["ed_m"]) * budget
    scale = min(1.0, max(0.0, deadline.left() - SHARES["eval"] * budget) / planned)
    steps = {}
    for network, batch, pinned in (
        ("ed_s", cfg.train.batch_seg, args.steps_seg),
        ("ed_m", cfg.train.batch_reg, args.steps_reg),
    ):
        item = row.get(f"{network}_train", {})
        step_s = item["ms"] / 1000 + batch * cache["train"]["read_s"] if "ms" in item else None
        steps[network] = pinned or budget_steps(SHARES[network] * budget * scale, step_s, mode)
    result["settings"]["train_budget_scale"] = scale

    def train_phase():
        r = train_object(cfg, train_samples, work, device, steps, log)
        r.update(backend=cfg.model.backend, cache=cache["train"])
        return r

    train_result = phase("train", train_phase)
    if train_result is not None:
        eval_s = max(SHARES["eval"] * budget, min(deadline.left(), 2 * SHARES["eval"] * budget))
        phase("eval", lambda: evaluate_object(cfg, test_samples, work, device, steps, eval_s))
    elif "train" not in args.skip:
        result["notes"].append("phase eval skipped: training did not finish")
    phase("extrapolation", lambda: extrapolate(train_result, (bench_result or {}).get("backends")))

    if device.type == "cuda" and any(result["modules"].values()):
        result["failures"].append(f"heavy modules imported on the GPU path: {result['modules']}")
    result["notes"].append(
        "ICP and recording were off throughout; voting runs on the CPU inside evaluate "
        "(the predictions are moved there), as in `rcvbench eval`"
    )
    if not args.work:
        shutil.rmtree(work, ignore_errors=True)
    save()
    n_failed = len(result["failures"])
    log(f"[done] {deadline.elapsed():.0f} s, {n_failed} failures; wrote {out / OUTPUT_MD}")
    return result


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m rcvbench.devicecheck",
        description="The GPU check: CUDA vs CPU, backends at the paper's sizes, one object's "
        "cascade trained and evaluated (no ICP), the paper's training time extrapolated.",
    )
    add = p.add_argument
    add(
        "--out",
        default=os.environ.get("OUT") or "devicecheck-out",
        help="folder for devicecheck.json and .md (default: $OUT, else ./devicecheck-out)",
    )
    add("--data", help="dataset prepared by --prepare-data (dry run: generated if absent)")
    add(
        "--prepare-data",
        action="store_true",
        help="generate the dataset into --data and stop (needs open3d; any CPU machine)",
    )
    add(
        "--cpu-dry-run",
        action="store_true",
        help="every phase on the CPU at tiny sizes (seconds; what CI runs)",
    )
    add(
        "--budget-s",
        type=float,
        default=None,
        help="time budget: scales benchmark repetitions and training steps "
        f"(default {GPU.budget_s:.0f} on the GPU, {DRY.budget_s:.0f} dry)",
    )
    add("--backend", default="pointnet2", choices=BACKENDS, help="backend to train")
    add("--backends", nargs="+", choices=BACKENDS, help="backends to benchmark (default all)")
    add("--obj", type=int, default=1, help="object to train and evaluate")
    add("--steps-seg", type=int, default=None, help="pin ED_S's step budget")
    add("--steps-reg", type=int, default=None, help="pin ED_M's step budget")
    add(
        "--threads",
        type=int,
        default=0,
        help="torch threads (0: every CPU on the GPU machine, 1 in a dry run)",
    )
    add("--work", help="folder for checkpoints and the sample cache (kept; default a temp dir)")
    add(
        "--skip",
        nargs="*",
        default=[],
        choices=["checks", "pytest", "bench", "train", "eval", "extrapolation"],
        help="phases to leave out",
    )
    add("--note", default="", help="free text stored with the results (e.g. the commit)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.skip = set(args.skip)
    try:
        if args.prepare_data:
            if not args.data:
                raise ConfigError("--prepare-data needs --data DIR (where to write)")
            info = prepare_data(Path(args.data), DRY if args.cpu_dry_run else GPU)
            mb, sec = info["mb"], info["seconds"]
            print(f"wrote {info['root']}: {info['frames']} frames, {mb:.1f} MB, {sec:.0f} s")
            return 0
        result = run(args)
    except RcvbenchError as e:
        print(f"devicecheck: error: {e}", file=sys.stderr)
        return 2
    return 1 if result["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
