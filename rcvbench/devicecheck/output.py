"""Writing the results: ``devicecheck.json`` (strict JSON) and ``devicecheck.md``."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from rcvbench.atomic import atomic_write_text
from rcvbench.devicecheck.settings import EVAL_GRID_DIAMETERS, PAPER_HOURS, PAPER_MEMORY_GB

SCHEMA = 1
OUTPUT_JSON, OUTPUT_MD = "devicecheck.json", "devicecheck.md"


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
