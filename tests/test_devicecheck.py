"""rcvbench.devicecheck: the GPU check's dry run end to end, its CUDA comparisons (skipped
without CUDA), its arithmetic (step budgets, extrapolated hours, step timing), and that
the learned path and the check run on a machine without open3d and rerun."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from rcvbench import devicecheck as dc
from rcvbench import train
from rcvbench.config import preset

ROOT = Path(dc.__file__).resolve().parents[2]  # rcvbench/devicecheck/__init__.py
NEEDS_CUDA = pytest.mark.skipif(
    not torch.cuda.is_available(), reason="needs CUDA (the GPU check runs these on the device)"
)

# Prepended to a subprocess: open3d and rerun look uninstalled, as on a torch-only GPU box.
BLOCK_HEAVY = """
import sys
class _Absent:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("open3d", "rerun", "rerun_cli"):
            raise ImportError(name + " is blocked: simulating a machine without it")
        return None
sys.meta_path.insert(0, _Absent())
"""


def _python(code: str, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-c", BLOCK_HEAVY + code],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=timeout,
    )


@pytest.fixture(scope="module")
def dry_dataset(tmp_path_factory):
    """The dry run's dataset, generated here (with open3d) as --prepare-data does."""
    root = tmp_path_factory.mktemp("devicecheck") / "dataset"
    info = dc.prepare_data(root, dc.DRY, progress=False)
    assert info["frames"] > 0 and (root / "synth_info.json").exists()
    return root


# --- the check as a whole ------------------------------------------------------------------


@pytest.mark.slow
def test_dry_run_runs_every_phase_without_open3d_or_rerun(dry_dataset, tmp_path):
    out, work = tmp_path / "out", tmp_path / "work"
    code = (
        "from rcvbench.devicecheck import main\n"
        # a generous budget: a busy machine must not make the dry run skip a backend
        f"rc = main(['--cpu-dry-run', '--budget-s', '900', '--data', {str(dry_dataset)!r},"
        f" '--out', {str(out)!r}, '--work', {str(work)!r}])\n"
        "assert 'open3d' not in sys.modules and 'rerun' not in sys.modules\n"
        "sys.exit(rc)\n"
    )
    proc = _python(code)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads((out / dc.OUTPUT_JSON).read_text())
    assert result["failures"] == []
    assert result["mode"] == "cpu-dry-run"
    assert set(result["phases"]) == {"checks", "bench", "train", "eval", "extrapolation"}
    assert result["modules"] == {"open3d": False, "rerun": False}
    assert result["settings"]["icp"] is False and result["settings"]["recording"] is False
    names = [c["name"] for c in result["phases"]["checks"]["items"]]
    assert names == list(dc.CHECKS) and all(
        c["passed"] for c in result["phases"]["checks"]["items"]
    )
    assert result["phases"]["checks"]["pytest"]["status"] == "passed"
    bench = {r["backend"]: r for r in result["phases"]["bench"]["backends"]}
    assert set(bench) == set(dc.BACKENDS)
    for row in bench.values():
        for item in ("ed_s_forward", "ed_s_train", "ed_m_forward", "ed_m_train"):
            assert row[item]["ms"] > 0, (row["backend"], item, row[item])
    nets = result["phases"]["train"]["networks"]
    for net in ("ed_s", "ed_m"):
        assert nets[net]["steps"] >= dc.DRY.min_steps and nets[net]["steps_per_s"] > 0
    ev = result["phases"]["eval"]
    assert ev["icp"] is False and ev["frames"] > 0 and ev["paper_fps"] == 15
    assert 0 <= ev["add_s_acc"] <= 100 and 0 <= ev["add_s_auc"] <= 100  # summary's own keys
    hours = result["phases"]["extrapolation"]["training_loop"]["hours"]
    assert hours["total"] == pytest.approx(hours["ed_s"] + hours["ed_m"]) and hours["total"] > 0
    md = (out / dc.OUTPUT_MD).read_text()
    assert "ICP off, recording off" in md and "Dry run" in md
    for heading in ("## 1.", "## 2.", "## 3.", "## 4.", "## 5."):
        assert heading in md
    assert (work / "checkpoints").is_dir()  # --work is kept


def test_learned_path_imports_and_runs_without_open3d_and_rerun():
    code = (
        "import rcvbench.train, rcvbench.models, rcvbench.voting, rcvbench.metrics\n"
        "import rcvbench.evaluate, rcvbench.losses, rcvbench.pose, rcvbench.data.samples\n"
        "import rcvbench.devicecheck\n"
        "from rcvbench.backends import build_backend\n"
        "from rcvbench.config import BACKENDS\n"
        "import torch\n"
        "for b in BACKENDS:\n"
        "    net = build_backend(b, 0, 1, 'ci')\n"
        "    if b in ('lppf', 'lfpfh'):  # normals / FPFH fall back to the KD-tree path\n"
        "        assert net(torch.rand(1, 64, 3)).shape == (1, 64, 1)\n"
        "try:\n"
        "    import open3d\n"
        "except ImportError:\n"
        "    pass\n"
        "else:\n"
        "    raise SystemExit('the blocker let open3d through')\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('open3d', 'rerun')))\n"
    )
    proc = _python(code)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "[]"


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_gpu_check_without_cuda_exits_2_and_says_what_to_use(tmp_path, capsys):
    assert dc.main(["--out", str(tmp_path), "--data", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "needs CUDA" in err and "--cpu-dry-run" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / dc.OUTPUT_JSON).exists()


def test_gpu_check_without_a_dataset_exits_2_naming_prepare_data(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)  # get past the CUDA test
    assert dc.main(["--out", str(tmp_path / "out"), "--data", str(tmp_path / "none")]) == 2
    assert "--prepare-data" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # refused before anything was written


# --- CUDA against CPU (the device check's phase 1; skipped here without CUDA) -------------


@NEEDS_CUDA
@pytest.mark.parametrize("name", list(dc.CHECKS))
def test_cuda_matches_cpu(name):
    with dc.NoTF32():
        check = dc.CHECKS[name](torch.device("cuda"), dc.GPU.check_points)
    assert check.passed, check.detail


def test_comparisons_catch_a_disagreement():
    want = torch.linspace(0, 1, 10_000)
    assert dc.compare_close("same", want.clone(), want, rtol=1e-6, atol=0).passed
    off = want.clone()
    off[17] += 1e-3
    assert not dc.compare_close("one off", off, want, rtol=1e-6, atol=0).passed
    assert dc.compare_close("one off, 99.9 %", off, want, rtol=1e-6, atol=0, frac=0.999).passed
    nan = want.clone()
    nan[3] = math.nan
    assert not dc.compare_close("NaN", nan, want, rtol=1e-3, atol=1e-3).passed
    assert not dc.compare_close("shape", want[:-1], want, rtol=1, atol=1).passed
    idx = torch.arange(10_000)
    flipped = idx.clone()
    flipped[[5, 6]] = flipped[[6, 5]]
    assert not dc.compare_equal("two swapped", flipped, idx).passed
    assert dc.compare_equal("two swapped, 99.9 %", flipped, idx, frac=0.999).passed


# --- arithmetic ----------------------------------------------------------------------------


def test_budgeted_config_trains_each_network_for_its_steps():
    cfg = preset("paper")
    seg = dc.budgeted_config(cfg, "ed_s", 90)
    reg = dc.budgeted_config(cfg, "ed_m", 300)
    plan = {n: train.Budget.of(c, n).epoch_samples(1000) for n, c in (("ed_s", seg), ("ed_m", reg))}
    assert sum(plan["ed_s"]) == 90 * 8 and sum(plan["ed_m"]) == 300 * 32  # steps x batch
    assert seg.train.lr_step_epochs == seg.loss.alpha_beta_switch_epoch == 2  # 2/5 of 5
    assert seg.data == cfg.data and seg.model == cfg.model  # sizes stay the paper's
    tiny = dc.budgeted_config(cfg, "ed_s", 3)
    assert tiny.train.epochs == 3 and tiny.train.seg_steps == 3
    assert dc.budget_steps(100.0, 0.5, dc.GPU) == 200
    assert dc.budget_steps(1.0, 0.5, dc.GPU) == dc.GPU.min_steps
    assert dc.budget_steps(100.0, None, dc.GPU) == dc.GPU.min_steps


def test_paper_hours_count_epochs_batches_and_validation():
    cfg = preset("paper")  # 250 epochs, batch 8 / 32, 10 % validation
    h = dc.paper_hours({"ed_s": 1.0, "ed_m": 0.5}, 1200, cfg)
    # 120 held out: 1080 / 8 = 135 steps of 1 s, ceil(1080 / 32) = 34 steps of 0.5 s
    assert h["ed_s"] == pytest.approx(250 * 135 / 3600)
    assert h["ed_m"] == pytest.approx(250 * 34 * 0.5 / 3600)
    with_val = dc.paper_hours({"ed_s": 1.0, "ed_m": 0.5}, 1200, cfg, {"ed_s": 0.1, "ed_m": 0.0})
    assert with_val["ed_s"] - h["ed_s"] == pytest.approx(250 * 120 * 0.1 / 3600)
    assert with_val["total"] == pytest.approx(with_val["ed_s"] + with_val["ed_m"])


def test_extrapolation_uses_the_training_loop_and_each_backends_steps():
    train = {
        "backend": "pointnet2",
        "networks": {
            "ed_s": {"step_s": 1.0, "val_s_per_sample": 0.0},
            "ed_m": {"step_s": 0.5, "val_s_per_sample": 0.0},
        },
    }
    bench = [
        {"backend": "pointnet2", "ed_s_train": {"ms": 1000.0}, "ed_m_train": {"ms": 500.0}},
        {"backend": "dgcnn", "ed_s_train": {"status": "oom"}, "ed_m_train": {"ms": 10.0}},
    ]
    ex = dc.extrapolate(train, bench)
    loop = ex["training_loop"]["hours"]["total"]
    assert ex["bench_hours"]["pointnet2"] == pytest.approx(loop)
    assert ex["bench_hours"]["dgcnn"] is None
    assert ex["paper_hours"]["pointnet2"] == 16 and ex["train_samples"] == dc.PAPER_TRAIN_SAMPLES
    assert "training_loop" not in dc.extrapolate({}, bench)


def test_step_timer_splits_steps_from_epoch_ends():
    timer = dc.StepTimer()
    t = 100.0
    timer.events = [(t, "start")]
    for _epoch in range(2):  # 4 steps of 0.5 s, then 2 s of validation + checkpoints
        for _ in range(4):
            t += 0.5
            timer.events.append((t, "step"))
        t += 2.0
        timer.events.append((t, "epoch"))
    s = timer.summary(warmup=2)
    assert s["steps"] == 8 and s["epochs"] == 2
    assert s["steps_per_s"] == pytest.approx(2.0) and s["epoch_overhead_s"] == pytest.approx(2.0)
    assert s["wall_s"] == pytest.approx(8.0)


def test_results_are_strict_json():
    out = dc.plain(
        {"a": math.nan, "b": [np.float32(1.5), math.inf], "c": np.int64(3), 4: Path("x")}
    )
    assert out == {"a": None, "b": [1.5, None], "c": 3, "4": "x"}
    json.dumps(out, allow_nan=False)
