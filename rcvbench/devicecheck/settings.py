"""What the check runs at and against: the paper's numbers it prints ours beside, the two
modes' sizes (:data:`GPU`, the paper preset's; :data:`DRY`, seconds on a CPU), how the time
budget is shared out, and the one place that turns a step budget into config fields."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

from rcvbench import paper
from rcvbench.config import BACKENDS, Config, preset, validate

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
BUDGET_LR = 1e-3  # as the CPU presets: a short run starts 10x above the paper's 1e-4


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
