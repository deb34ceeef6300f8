"""The whole check: :func:`run` every phase in order, writing the results after each one,
and the command line (:func:`main`, ``python -m rcvbench.devicecheck``)."""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import torch

from rcvbench.config import BACKENDS
from rcvbench.devicecheck.bench import bench_backends, bench_voting
from rcvbench.devicecheck.checks import run_checks, run_pytest
from rcvbench.devicecheck.data import folder_mb, open_data, prepare_data
from rcvbench.devicecheck.device import free_memory
from rcvbench.devicecheck.environment import environment, heavy_modules
from rcvbench.devicecheck.evaluation import evaluate_object
from rcvbench.devicecheck.extrapolation import extrapolate
from rcvbench.devicecheck.output import OUTPUT_MD, SCHEMA, write_outputs
from rcvbench.devicecheck.settings import (
    DRY,
    GPU,
    SHARES,
    Deadline,
    Mode,
    base_config,
    budget_steps,
)
from rcvbench.devicecheck.training import train_object, warm_cache
from rcvbench.errors import ConfigError, RcvbenchError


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
            "data_mb": folder_mb(data),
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
        free_memory(device)
        save()
        return value

    save()
    # Samples first: the benchmark runs on real clouds, and training must not pay for
    # building them. The cache lives in the work folder (it is large: ~1 MB a sample).
    from rcvbench.data.open import sample_source  # the samples; no open3d on this path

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
