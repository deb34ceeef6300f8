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

Modules: :mod:`~rcvbench.devicecheck.settings` (modes, budget, the paper's numbers),
:mod:`~rcvbench.devicecheck.data`, :mod:`~rcvbench.devicecheck.device` (timing and memory),
one per phase (:mod:`~rcvbench.devicecheck.checks`, :mod:`~rcvbench.devicecheck.bench`,
:mod:`~rcvbench.devicecheck.training`, :mod:`~rcvbench.devicecheck.evaluation`,
:mod:`~rcvbench.devicecheck.extrapolation`), :mod:`~rcvbench.devicecheck.environment`,
:mod:`~rcvbench.devicecheck.output` and :mod:`~rcvbench.devicecheck.driver` (:func:`run`,
:func:`main`).
"""

from rcvbench.config import BACKENDS
from rcvbench.devicecheck.bench import bench_backends, bench_voting
from rcvbench.devicecheck.checks import (
    CHECKS,
    PYTEST_FILES,
    Check,
    check_backend,
    checks_for,
    compare_close,
    compare_equal,
    run_checks,
    run_pytest,
)
from rcvbench.devicecheck.data import open_data, prepare_data, synth_config
from rcvbench.devicecheck.device import NoTF32, timed_runs
from rcvbench.devicecheck.driver import build_parser, main, run
from rcvbench.devicecheck.environment import environment, heavy_modules
from rcvbench.devicecheck.evaluation import eval_config, evaluate_object
from rcvbench.devicecheck.extrapolation import extrapolate, paper_hours
from rcvbench.devicecheck.output import OUTPUT_JSON, OUTPUT_MD, SCHEMA, markdown, plain
from rcvbench.devicecheck.settings import (
    BUDGET_EPOCHS,
    BUDGET_LR,
    DRY,
    EVAL_GRID_DIAMETERS,
    GPU,
    OVERRUN,
    PAPER_FPS,
    PAPER_HOURS,
    PAPER_MEMORY_GB,
    PAPER_PARAMS_M,
    PAPER_TRAIN_SAMPLES,
    PAPER_TRAIN_SAMPLES_SMALL,
    SHARES,
    Deadline,
    Mode,
    base_config,
    budget_steps,
    budgeted_config,
)
from rcvbench.devicecheck.training import StepTimer, TimedDataset, train_object, warm_cache

__all__ = [
    "BACKENDS",
    "SCHEMA",
    "OUTPUT_JSON",
    "OUTPUT_MD",
    "PYTEST_FILES",
    "PAPER_FPS",
    "PAPER_MEMORY_GB",
    "PAPER_HOURS",
    "PAPER_PARAMS_M",
    "PAPER_TRAIN_SAMPLES",
    "PAPER_TRAIN_SAMPLES_SMALL",
    "Mode",
    "GPU",
    "DRY",
    "SHARES",
    "OVERRUN",
    "EVAL_GRID_DIAMETERS",
    "BUDGET_EPOCHS",
    "BUDGET_LR",
    "budgeted_config",
    "budget_steps",
    "base_config",
    "Deadline",
    "synth_config",
    "prepare_data",
    "open_data",
    "NoTF32",
    "timed_runs",
    "Check",
    "compare_close",
    "compare_equal",
    "check_backend",
    "checks_for",
    "CHECKS",
    "run_checks",
    "run_pytest",
    "bench_backends",
    "bench_voting",
    "StepTimer",
    "TimedDataset",
    "warm_cache",
    "train_object",
    "eval_config",
    "evaluate_object",
    "paper_hours",
    "extrapolate",
    "environment",
    "heavy_modules",
    "plain",
    "markdown",
    "run",
    "build_parser",
    "main",
]
