"""rcvbench.ablation: expansion, stable ids, malformed matrices, kill-and-resume, Ray = local."""

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest
from conftest import wait_for_exit, wait_until

from rcvbench import ablation, columns
from rcvbench.ablation import executors, jobs
from rcvbench.ablation.adoption import all_adopted
from rcvbench.config import preset, to_dict
from rcvbench.errors import AblationError


def tiny_base(epochs: int = 1) -> str:
    """Everything that shapes the tiny runs: ci sizes, one object, one step of two samples
    per epoch for each network; a threshold of 0 keeps every point a voter so an untrained
    ED_S still hands voters to ED_M."""
    return f"""
[base]
data.objects = [1]
train.epochs = {epochs}
train.seg_steps = {epochs}
train.reg_steps = {epochs}
train.batch_seg = 2
train.batch_reg = 2
eval.seg_threshold = 0.0
eval.icp = false
"""


TINY_BASE = tiny_base()


def write_matrix(path: Path, body: str, name: str = "m", dataset: str = "synthetic") -> Path:
    path.write_text(f'name = "{name}"\npreset = "ci"\ndataset = "{dataset}"\n{body}')
    return path


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory) -> Path:
    """A tiny synthetic BOP dataset with object 1 in every frame, shared by the module."""
    from rcvbench.data import synth

    root = tmp_path_factory.mktemp("ablation") / "tinyset"
    cfg = replace(
        preset("ci").synth,
        n_objects=2,
        train_scenes=1,
        train_frames_per_scene=3,
        test_scenes=1,
        test_frames_per_scene=2,
        objects_per_scene=2,
        distractors_per_scene=0,
    )
    synth.generate(root, cfg, seed=0, progress=False)
    return root


# --- expansion ---------------------------------------------------------------------------------


def test_expansion_with_excludes_is_exact(tmp_path):
    path = write_matrix(
        tmp_path / "m.toml",
        """
[axes]
"model.architecture" = ["parallel", "cascade"]
"loss.name" = ["Ls", "Lr+Lbce", "Leps+Lbce"]
"eval.icp" = [false, true]
[[exclude]]
"model.architecture" = "cascade"
"loss.name" = "Ls"
[[exclude]]
"loss.name" = "Leps+Lbce"
"eval.icp" = true
""",
    )
    cells = ablation.expand(ablation.load_matrix(path))
    got = [tuple(c.values.values()) for c in cells]
    assert got == [
        ("parallel", "Ls", False),
        ("parallel", "Ls", True),
        ("parallel", "Lr+Lbce", False),
        ("parallel", "Lr+Lbce", True),
        ("parallel", "Leps+Lbce", False),
        ("cascade", "Lr+Lbce", False),
        ("cascade", "Lr+Lbce", True),
        ("cascade", "Leps+Lbce", False),
    ]
    assert cells[0].config.model.architecture == "parallel" and cells[1].config.eval.icp
    # ICP is an evaluation setting: the pairs share a training group, nothing else does
    assert len({c.group for c in cells}) == 5
    assert cells[0].group == cells[1].group != cells[2].group
    assert len({c.cell_id for c in cells}) == 8


def test_nested_and_dotted_axes_are_the_same_matrix(tmp_path):
    dotted = write_matrix(tmp_path / "a.toml", '[axes]\n"model.backend" = ["dgcnn", "lppf"]\n')
    nested = write_matrix(tmp_path / "b.toml", '[axes.model]\nbackend = ["dgcnn", "lppf"]\n')
    a = ablation.expand(ablation.load_matrix(dotted))
    b = ablation.expand(ablation.load_matrix(nested))
    assert [c.cell_id for c in a] == [c.cell_id for c in b]


# --- stable ids -----------------------------------------------------------------------------------


def test_cell_ids_are_stable_across_runs_order_and_machines(tmp_path):
    body = """
[base]
train.epochs = 3
data.objects = [1, 2]
[axes]
"model.architecture" = ["parallel", "cascade"]
"eval.icp" = [false, true]
"""
    reordered = """
[base]
data.objects = [1, 2]
train.epochs = 3
[axes]
"model.architecture" = ["parallel", "cascade"]
"eval.icp" = [false, true]
"""
    a = write_matrix(tmp_path / "a.toml", body)
    ids = [c.cell_id for c in ablation.expand(ablation.load_matrix(a))]
    assert ids == [c.cell_id for c in ablation.expand(ablation.load_matrix(a))]
    b = write_matrix(tmp_path / "b.toml", reordered)
    assert ids == [c.cell_id for c in ablation.expand(ablation.load_matrix(b))]
    # another machine: another checkout path, another working directory, another hash seed
    code = (
        "import sys; from rcvbench import ablation; "
        "print(' '.join(c.cell_id for c in ablation.expand(ablation.load_matrix(sys.argv[1]))))"
    )
    other = tmp_path / "elsewhere"
    other.mkdir()
    (other / "a.toml").write_text(a.read_text())
    out = subprocess.run(
        [sys.executable, "-c", code, "a.toml"],
        cwd=other,
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONHASHSEED": "123"},
        check=True,
    )
    assert out.stdout.split() == ids
    # a BOP root enters the id by its folder name, never by its absolute path
    x = ablation.expand(ablation.load_matrix(a, dataset=str(tmp_path / "one" / "lmo")))
    y = ablation.expand(ablation.load_matrix(a, dataset="/data/bop/lmo"))
    assert [c.cell_id for c in x] == [c.cell_id for c in y] != ids


# --- malformed matrices ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("body", "match"),
    [
        (
            '[axes]\n"model.colour" = ["red"]\n',
            r"m\.toml: axes: unknown config key 'model\.colour'",
        ),
        (
            '[axes]\n"model.backend" = ["pointnet2", "pointnet3"]\n',
            r"axes\.model\.backend = "
            r"'pointnet3'.*not one of",
        ),
        ('[axes]\n"eval.icp" = []\n', r"axes\.eval\.icp must be a non-empty list"),
        ('[axes]\n"eval.icp" = [true]\n[[exclude]]\n"eval.icp" = true\n', r"matrix is empty"),
        ("[axes]\n", r"axes: no axis"),
        ('colour = 1\n[axes]\n"eval.icp" = [true]\n', r"unknown key 'colour'"),
        (
            '[axes]\n"eval.icp" = [true]\n[[exclude]]\n"loss.name" = "Ls"\n',
            r"exclude\[0\]: 'loss\.name' is not an axis",
        ),
        ('[axes]\n"data.root" = ["a", "b"]\n', r"'data\.root' cannot vary per cell"),
        ('tables = ["tab9"]\n[axes]\n"eval.icp" = [true]\n', r"unknown paper table 'tab9'"),
        (
            '[base]\nmodel.backend = "nope"\n[axes]\n"eval.icp" = [true]\n',
            r"\[base\]: model\.backend = 'nope'",
        ),
        ('[axes]\n"eval.icp" = [true, true]\n', r"resolve to the same config"),
    ],
)
def test_malformed_matrix_names_the_file_and_key(tmp_path, body, match):
    path = write_matrix(tmp_path / "m.toml", body)
    with pytest.raises(AblationError, match=match):
        ablation.expand(ablation.load_matrix(path))


def test_missing_and_invalid_files(tmp_path):
    with pytest.raises(AblationError, match="no such matrix file"):
        ablation.load_matrix(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("axes = [")
    with pytest.raises(AblationError, match="bad.toml: not valid TOML"):
        ablation.load_matrix(bad)


# --- running: kill and resume, then Ray ---------------------------------------------------------

TWO_TRAININGS = TINY_BASE + '[axes]\n"model.architecture" = ["parallel", "cascade"]\n'


def _stable(df: pd.DataFrame) -> pd.DataFrame:
    keep = [c for c in df.columns if not c.startswith(ablation.VOLATILE_PREFIXES)]
    return df[keep].sort_values(["cell_id", "obj_id"]).reset_index(drop=True)


@pytest.fixture(scope="module")
def killed_then_resumed(tmp_path_factory, dataset_root):
    """Run a 2-training matrix in a subprocess (process pool), SIGKILL it once the first cell
    is done (the second is then training), then finish it in this process."""
    tmp = tmp_path_factory.mktemp("resume")
    path = write_matrix(tmp / "m.toml", TWO_TRAININGS, dataset=str(dataset_root))
    m = ablation.load_matrix(path)
    cells = ablation.expand(m)
    store = ablation.Store(tmp / "runs" / m.name)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rcvbench.cli",
            "ablate",
            str(path),
            "--runs",
            str(tmp / "runs"),
            "--workers",
            "1",
            "--quiet",
        ],
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        wait_until(
            lambda: any(store.is_done(c.cell_id) for c in cells),
            watch=tmp,
            timeout=240,
            proc=proc,
            what="the first cell finishing",
        )
    finally:
        with contextlib.suppress(ProcessLookupError):  # gone already if it failed
            os.killpg(proc.pid, signal.SIGKILL)  # the CLI and its pool worker, mid-run
    proc.wait()
    # the driver gathers after each job returns: killed before that, there is no file yet
    after_kill = pd.read_parquet(store.results) if store.results.exists() else None
    done_after_kill = [c.cell_id for c in cells if store.is_done(c.cell_id)]
    report = ablation.run_matrix(m, runs=tmp / "runs", workers=0, progress=False)
    return cells, after_kill, done_after_kill, report


def test_kill_and_resume_gives_exactly_one_row_per_cell(killed_then_resumed):
    cells, after_kill, done_after_kill, report = killed_then_resumed
    assert len(done_after_kill) == 1  # killed while the second cell was still running
    if after_kill is not None:  # never a row of an unfinished cell
        assert set(after_kill["cell_id"]) <= set(done_after_kill)
    assert report.skipped == 1 and report.finished == 1
    df = report.results
    assert sorted(df["cell_id"]) == sorted(c.cell_id for c in cells)  # no loss, no duplicate
    assert df.groupby(["cell_id", "obj_id"]).size().eq(1).all()
    assert set(df["model.architecture"]) == {"parallel", "cascade"}
    declared = {*columns.GATHERED_COLUMNS, *columns.SUMMARY_COLUMNS, "model.architecture"}
    assert set(df.columns) == declared
    assert (df["params"] > 0).all() and (df["n"] == 2).all()
    assert df["symmetric"].tolist() == [False, False]  # synth's obj 1 is asymmetric: ADD
    # results.parquet on disk is the returned table, and a third run changes nothing
    pd.testing.assert_frame_equal(pd.read_parquet(report.store.results), df)
    again = ablation.run_matrix(
        ablation.load_matrix(report.store.root / "matrix.toml"),
        runs=report.store.root.parent,
        workers=0,
        progress=False,
    )
    assert again.finished == 0 and len(again.results) == len(df)
    manifest = json.loads((report.store.root / "cells.json").read_text())
    assert [c["cell_id"] for c in manifest] == [c.cell_id for c in cells]


@pytest.mark.skipif(
    not Path("/proc/self/task").exists() or not hasattr(os, "pidfd_open"),
    reason="reads /proc and waits on pidfds (Linux)",
)
@pytest.mark.parametrize("stop", ["kill", "terminate"])
def test_a_stopped_driver_takes_its_pool_worker_with_it(stop, dataset_root, tmp_path):
    # SIGKILL: the worker sees its driver gone. SIGTERM (a `timeout`, a scheduler's stop):
    # the driver ends its workers and exits at once, not when the training would have ended.
    body = tiny_base(epochs=500)  # trains for minutes
    body += '[axes]\n"model.architecture" = ["cascade"]\n'
    path = write_matrix(tmp_path / "m.toml", body, dataset=str(dataset_root))
    cmd = [sys.executable, "-m", "rcvbench.cli", "ablate", str(path), "--runs", str(tmp_path)]
    driver = subprocess.Popen(
        [*cmd, "--workers", "1", "--quiet"], start_new_session=True, stderr=subprocess.PIPE
    )
    children = Path(f"/proc/{driver.pid}/task/{driver.pid}/children")
    try:
        wait_until(
            lambda: bool(list((tmp_path / "m" / "train").glob("*/checkpoints/*/*_last.pt"))),
            watch=tmp_path,
            timeout=120,
            proc=driver,
            what="a pool worker writing its first checkpoint",
        )
        workers = [int(p) for p in children.read_text().split()]
        assert workers
        getattr(driver, stop)()  # the driver alone, not its process group
        _, err = driver.communicate(timeout=30)  # not the minutes the training has left
        if stop == "terminate":
            assert driver.returncode == 143 and b"terminated" in err, err
            assert not (tmp_path / "m" / ".lock").exists()
        # the worker notices within its poll_s (0.5 s); 10 s is the bound, not the wait
        assert wait_for_exit(workers, timeout=10) == [], "a pool worker outlived its driver"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(driver.pid, signal.SIGKILL)  # whatever is left of its group


def test_ray_executor_matches_local(killed_then_resumed, dataset_root, tmp_path):
    ray = pytest.importorskip(
        "ray", reason="the Ray executor needs ray (pip install ray; CI has it)"
    )

    cells, _, _, local = killed_then_resumed
    path = write_matrix(tmp_path / "m.toml", TWO_TRAININGS, dataset=str(dataset_root))
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        remote = ablation.run_matrix(
            ablation.load_matrix(path), runs=tmp_path / "runs", executor="ray", progress=False
        )
    finally:
        ray.shutdown()
    assert remote.finished == len(cells)
    pd.testing.assert_frame_equal(_stable(remote.results), _stable(local.results))


def test_regression_variants_adopt_the_segmentation_network(
    killed_then_resumed, dataset_root, tmp_path
):
    import torch

    from rcvbench.runs import checkpoint_path

    _, _, _, reference = killed_then_resumed
    body = TINY_BASE + '[axes]\n"loss.name" = ["Leps+Lbce", "Lr+Lbce"]\n'
    path = write_matrix(tmp_path / "m.toml", body, dataset=str(dataset_root))
    run = ablation.run_matrix(
        ablation.load_matrix(path), runs=tmp_path / "runs", workers=0, progress=False
    )
    first, second = run.cells  # cascade with L_eps trains ED_S; with L_r it adopts that ED_S
    facts = json.loads((run.store.train_dir(second.group) / "trained.json").read_text())
    assert facts["adopted_ed_s"] == {"1": first.group}
    a, b = (
        torch.load(
            checkpoint_path(run.store.train_dir(c.group), 1, "ed_s", "best"), weights_only=True
        )
        for c in (first, second)
    )
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    # the adopting cell scores exactly what the same cell trained from scratch scored
    ours = run.results[run.results["cell_id"] == second.cell_id]
    theirs = reference.results[reference.results["cell_id"] == second.cell_id]
    assert len(ours) == len(theirs) == 1
    drop = ["group", "loss.name", "model.architecture"]  # axis columns differ by matrix
    pd.testing.assert_frame_equal(
        _stable(ours).drop(columns=drop, errors="ignore"),
        _stable(theirs).drop(columns=drop, errors="ignore"),
        check_dtype=False,  # the reference table mixes in a parallel cell (NaN params_ed_s)
    )


def _weights(run, cell, network: str) -> dict:
    """The state dict of ``network``'s best checkpoint (object 1) in ``cell``'s group."""
    import torch

    from rcvbench.runs import checkpoint_path

    path = checkpoint_path(run.store.train_dir(cell.group), 1, network, "best")
    return torch.load(path, weights_only=True)["model"]


def _same(a: dict, b: dict) -> bool:
    import torch

    return all(torch.equal(a[k], b[k]) for k in a)


def test_keypoint_variants_share_one_segmentation_network(dataset_root, tmp_path):
    body = TINY_BASE + '[axes]\n"data.keypoint_scale" = [2.0, 0.5]\n'
    path = write_matrix(tmp_path / "m.toml", body, dataset=str(dataset_root))
    run = ablation.run_matrix(
        ablation.load_matrix(path), runs=tmp_path / "runs", workers=0, progress=False
    )
    first, second = run.cells
    facts = json.loads((run.store.train_dir(second.group) / "trained.json").read_text())
    assert facts["adopted_ed_s"] == {"1": first.group}
    # and the adopted ED_S is the one a training at keypoint_scale 0.5 reaches on its own
    alone = TINY_BASE + '[axes]\n"data.keypoint_scale" = [0.5]\n'
    path = write_matrix(tmp_path / "alone.toml", alone, name="alone", dataset=str(dataset_root))
    scratch = ablation.run_matrix(
        ablation.load_matrix(path), runs=tmp_path / "other_runs", workers=0, progress=False
    )
    assert _same(_weights(run, second, "ed_s"), _weights(scratch, scratch.cells[0], "ed_s"))


def test_segmentation_variants_share_one_regression_network(dataset_root, tmp_path):
    from rcvbench.ablation.adoption import adopted_notes
    from rcvbench.ablation.jobs import make_jobs

    # an ED_S-only axis: the cascade's ED_M trains on GT voters, the same in both groups
    body = TINY_BASE + '[axes]\n"loss.seg_pos_weight" = [1.0, 4.0]\n'
    path = write_matrix(tmp_path / "m.toml", body, dataset=str(dataset_root))
    matrix = ablation.load_matrix(path)
    store = ablation.Store(tmp_path / "runs" / "m")
    cells = ablation.expand(matrix)
    jobs = make_jobs(store, {}, cells)
    assert [j.after for j in jobs] == [(), (cells[0].group,)]  # the second waits for ED_M
    run = ablation.run_matrix(matrix, runs=tmp_path / "runs", workers=0, progress=False)
    first, second = run.cells
    where = f"m/train/{first.group}"
    assert adopted_notes(run.store.train_dir(second.group)) == {"1": {"ed_m": where}}
    facts = json.loads((run.store.train_dir(second.group) / "trained.json").read_text())
    assert facts["adopted_ed_s"] == {} and facts["adopted"] == {"1": {"ed_m": where}}
    assert _same(_weights(run, first, "ed_m"), _weights(run, second, "ed_m"))
    # the ED_S differ (their loss did): each group trained its own
    assert not _same(_weights(run, first, "ed_s"), _weights(run, second, "ed_s"))


# --- sharing finished trainings across the matrices of one runs root ----------------------------

SHARE_BASE = tiny_base(epochs=2)  # room to stop halfway


@pytest.fixture(scope="module")
def donor_runs(tmp_path_factory, dataset_root) -> Path:
    """A runs root holding matrix ``a``: one cascade training (2 epochs), done."""
    tmp = tmp_path_factory.mktemp("donor")
    body = SHARE_BASE + '[axes]\n"model.architecture" = ["cascade"]\n'
    path = write_matrix(tmp / "a.toml", body, name="a", dataset=str(dataset_root))
    ablation.run_matrix(ablation.load_matrix(path), runs=tmp / "runs", workers=0, progress=False)
    return tmp / "runs"


def _run_b(tmp_path, dataset, icp=(False,), **kwargs) -> ablation.RunReport:
    """Matrix ``b`` beside a copy of ``a``: its icp=false cell is ``a``'s cell."""
    axes = f'[axes]\n"eval.icp" = [{", ".join("true" if v else "false" for v in icp)}]\n'
    path = write_matrix(tmp_path / "b.toml", SHARE_BASE + axes, name="b", dataset=str(dataset))
    m = ablation.load_matrix(path)
    return ablation.run_matrix(m, runs=tmp_path / "runs", workers=0, **kwargs)


def _copy_donor(donor_runs: Path, tmp_path: Path) -> ablation.Store:
    shutil.copytree(donor_runs / "a", tmp_path / "runs" / "a")
    return ablation.Store(tmp_path / "runs" / "a")


@pytest.fixture
def epochs(monkeypatch) -> list[str]:
    """The network of every epoch trained from now on (train.fit validates once per epoch)."""
    from rcvbench import train

    seen, validate = [], train.validate
    monkeypatch.setattr(
        train,
        "validate",
        lambda model, network, *a, **k: seen.append(network) or validate(model, network, *a, **k),
    )
    return seen


def _facts(store: ablation.Store, group: str) -> dict:
    return json.loads((store.train_dir(group) / "trained.json").read_text())


def test_a_larger_synthetic_test_split_adopts_the_trained_networks(
    donor_runs, dataset_root, tmp_path, epochs
):
    # its scenes are seeded by (seed, split, scene): the training split stays the same
    _copy_donor(donor_runs, tmp_path)
    body = SHARE_BASE + 'synth.test_scenes = 7\n[axes]\n"model.architecture" = ["cascade"]\n'
    path = write_matrix(tmp_path / "c.toml", body, name="c", dataset=str(dataset_root))
    run = ablation.run_matrix(
        ablation.load_matrix(path), runs=tmp_path / "runs", workers=0, progress=False
    )
    assert epochs == []
    assert set(_facts(run.store, run.cells[0].group)["adopted"]["1"]) == {"ed_s", "ed_m"}


def test_a_synth_axis_gives_each_cell_its_dataset_once_for_every_store(tmp_path, epochs):
    tiny = "".join(
        f"synth.{k} = {v}\n"
        for k, v in dict(
            n_objects=2,
            objects_per_scene=2,
            distractors_per_scene=0,
            train_scenes=1,
            train_frames_per_scene=2,
            test_scenes=1,
            test_frames_per_scene=1,
        ).items()
    )
    body = TINY_BASE + tiny + '[axes]\n"synth.level" = ["easy", "lmo"]\n'
    m = ablation.load_matrix(write_matrix(tmp_path / "m.toml", body))
    cells = ablation.expand(m)
    roots = ablation.dataset_roots(m, cells, tmp_path / "runs", progress=False)
    assert len(set(roots.values())) == 2
    assert {Path(r).parent for r in roots.values()} == {tmp_path / "runs" / "datasets"}
    stamp = {r: (Path(r) / "synth_info.json").stat().st_mtime_ns for r in roots.values()}
    again = ablation.dataset_roots(m, cells, tmp_path / "runs", progress=False)
    assert again == roots
    assert stamp == {r: (Path(r) / "synth_info.json").stat().st_mtime_ns for r in roots.values()}


def test_an_object_missing_from_the_test_split_is_refused_before_training(tmp_path, epochs):
    # seed 0 rests objects 2 and 3 in the two training scenes, only 2 in the test scene
    synth = "".join(
        f"synth.{k} = {v}\n"
        for k, v in dict(
            n_objects=3,
            objects_per_scene=2,
            distractors_per_scene=0,
            train_scenes=2,
            train_frames_per_scene=2,
            test_scenes=1,
            test_frames_per_scene=2,
        ).items()
    )
    body = TINY_BASE.replace("[1]", "[1, 2, 3]") + synth + '[axes]\n"eval.icp" = [false]\n'
    path = write_matrix(tmp_path / "m.toml", body)
    with pytest.raises(AblationError) as e:
        ablation.run_matrix(
            ablation.load_matrix(path), runs=tmp_path / "runs", workers=0, progress=False
        )
    (root,) = (tmp_path / "runs" / "datasets").iterdir()
    assert str(e.value) == (
        f"{path}: object 3 has no visible instance in split 'test' of {root} "
        "(raise synth.test_scenes)"
    )
    assert epochs == []
    assert not list((tmp_path / "runs" / "m").glob("train/*/checkpoints"))


def _job(run, group: str) -> ablation.Job:
    cell = next(c for c in run.cells if c.group == group)
    return ablation.Job(str(run.store.root), "", group, ((cell.cell_id, {}, to_dict(cell.config)),))


def test_another_matrix_adopts_an_identical_training_instead_of_retraining(
    donor_runs, dataset_root, tmp_path, epochs, capsys
):
    a = _copy_donor(donor_runs, tmp_path)
    run = _run_b(tmp_path, dataset_root, icp=(False, True), progress=True)
    group = run.cells[0].group
    assert epochs == []  # not one epoch trained
    where = f"a/train/{group}"
    assert _facts(run.store, group)["adopted"] == {"1": {"ed_s": where, "ed_m": where}}
    for cell in run.cells:
        meta = json.loads((run.store.cell_dir(cell.cell_id) / "cell.json").read_text())
        assert meta["adopted"] == {"1": {"ed_s": where, "ed_m": where}}
    line = f"b: training {group} adopted obj 1 ed_s+ed_m from {where} (not retrained)"
    err = capsys.readouterr().err
    assert line in err
    # a job that trained nothing does not set the bar's rate
    assert all_adopted(run.store, _job(run, group))
    assert "1 jobs left, ETA after the first training" in err and "0 jobs left" in err
    # the copies carry the donor's history: its real training seconds, not ~0
    history = json.loads((a.train_dir(group) / "history.json").read_text())
    assert json.loads((run.store.train_dir(group) / "history.json").read_text()) == history
    # the shared cell scores what it scored in `a`, with a's training time and memory
    ours = run.results[run.results["cell_id"] == run.cells[0].cell_id].reset_index(drop=True)
    theirs = pd.read_parquet(a.results)
    assert len(ours) == len(theirs) == 1
    drop = ["eval.icp", "model.architecture"]  # the axis columns differ by matrix
    pd.testing.assert_frame_equal(
        _stable(ours).drop(columns=drop, errors="ignore"),
        _stable(theirs).drop(columns=drop, errors="ignore"),
    )
    seconds = sum(r["seconds"] for nets in history.values() for rows in nets.values() for r in rows)
    assert ours["train_seconds"][0] == theirs["train_seconds"][0] == pytest.approx(seconds)
    assert ours["train_seconds"][0] > 0
    for col in ("converge_seconds", "memory_mb"):
        assert ours[col][0] == theirs[col][0]


def test_no_share_trains_again(donor_runs, dataset_root, tmp_path, epochs):
    _copy_donor(donor_runs, tmp_path)
    run = _run_b(tmp_path, dataset_root, progress=False, share=False)
    assert epochs == ["ed_s", "ed_s", "ed_m", "ed_m"]
    assert not all_adopted(run.store, _job(run, run.cells[0].group))
    assert _facts(run.store, run.cells[0].group)["adopted"] == {}


def _rewind(path: Path) -> None:
    """Make a finished checkpoint look like one interrupted after its first epoch."""
    import torch

    from rcvbench.runs import save_checkpoint

    state = torch.load(path, weights_only=True)
    state["epoch"], state["history"] = 0, state["history"][:1]
    save_checkpoint(state, path)


@pytest.mark.parametrize(
    ("spoil", "trained"),
    [
        ("unfinished ed_m", ["ed_m", "ed_m"]),
        ("corrupt ed_s", ["ed_s", "ed_s"]),
        ("unreadable config", ["ed_s", "ed_s", "ed_m", "ed_m"]),
        ("live lock", ["ed_s", "ed_s", "ed_m", "ed_m"]),
        ("other dataset", ["ed_s", "ed_s", "ed_m", "ed_m"]),
    ],
)
def test_a_donor_that_is_unfinished_unreadable_busy_or_foreign_is_skipped(
    donor_runs, dataset_root, tmp_path, epochs, spoil, trained
):
    import socket

    from rcvbench.runs import checkpoint_path

    a = _copy_donor(donor_runs, tmp_path)
    (group,) = (p.name for p in (a.root / "train").iterdir())
    dataset = dataset_root
    if spoil == "unfinished ed_m":
        _rewind(checkpoint_path(a.train_dir(group), 1, "ed_m", "last"))
        (a.train_dir(group) / "trained.json").unlink()
    elif spoil == "corrupt ed_s":
        checkpoint_path(a.train_dir(group), 1, "ed_s", "last").write_bytes(b"\0" * 100)
    elif spoil == "unreadable config":
        (a.train_dir(group) / "config.toml").write_text("seed = [")
    elif spoil == "live lock":
        (a.root / ".lock").write_text(
            json.dumps({"host": socket.gethostname(), "pid": os.getpid()})
        )
    else:  # the same frames under another name: not the dataset `a` was trained on
        dataset = tmp_path / "otherset"
        shutil.copytree(dataset_root, dataset)
    run = _run_b(tmp_path, dataset, progress=False)
    assert epochs == trained
    kept = {n for n in ("ed_s", "ed_m") if n not in trained}
    want = {"1": {n: f"a/train/{group}" for n in kept}} if kept else {}
    assert _facts(run.store, run.cells[0].group)["adopted"] == want
    assert len(run.results) == 1


def test_cli_no_share_turns_sharing_off(tmp_path, monkeypatch):
    from rcvbench import cli

    seen = []
    monkeypatch.setattr(ablation, "run_matrix", lambda m, **kw: seen.append(kw["share"]))
    monkeypatch.setattr(ablation, "format_run", lambda report: "")
    path = write_matrix(tmp_path / "m.toml", TWO_TRAININGS)
    for flags in ([], ["--no-share"]):
        assert cli.main(["ablate", str(path), "--quiet", *flags]) == 0
    assert seen == [True, False]


def test_groups_split_by_objects(tmp_path):
    path = write_matrix(
        tmp_path / "m.toml", '[axes]\n"data.objects" = [[1], [2]]\n"eval.icp" = [false, true]\n'
    )
    cells = ablation.expand(ablation.load_matrix(path))
    assert len({c.group for c in cells}) == 2  # one training per object, shared by ICP off/on


def test_trainings_of_other_objects_run_side_by_side_and_adopt_nothing(tmp_path):
    # backends.toml runs object by object: ED_S of obj 2 is not obj 1's, so obj 2's job must
    # not wait for obj 1's nor name it as a donor
    path = write_matrix(
        tmp_path / "m.toml",
        '[axes]\n"data.objects" = [[1], [2], [1, 2]]\n"data.keypoint_scale" = [2.0, 0.5]\n',
    )
    cells = ablation.expand(ablation.load_matrix(path))
    store = ablation.Store(tmp_path / "runs" / "m")
    jobs = ablation.make_jobs(store, {}, cells)
    labels = {
        j.group: (j.cells[0][1]["data.objects"], j.cells[0][1]["data.keypoint_scale"]) for j in jobs
    }
    waits = [(labels[j.group], sorted(labels[g] for g in j.after)) for j in jobs]
    # the two trainings first; each adopter waits for the jobs training its objects' ED_S
    # (keypoint_scale shapes only ED_M) and, where another group trains them, their ED_M
    assert waits == [
        (([1], 2.0), []),
        (([2], 2.0), []),
        (([1], 0.5), [([1], 2.0)]),
        (([2], 0.5), [([2], 2.0)]),
        (([1, 2], 2.0), [([1], 2.0), ([2], 2.0)]),
        (([1, 2], 0.5), [([1], 0.5), ([1], 2.0), ([2], 0.5), ([2], 2.0)]),
    ]
    for job in jobs:  # a donor shares an object (and a network) with its adopter
        mine = set(labels[job.group][0])
        assert job.donors and all(mine & set(labels[g][0]) for g, _ in job.donors)


def test_a_group_of_several_objects_trains_the_ed_s_nobody_else_does(tmp_path):
    # obj 2's ED_S is trained only by the [1, 2] group: the obj-2 group waits for it
    path = write_matrix(
        tmp_path / "m.toml",
        '[axes]\n"data.objects" = [[1], [1, 2], [2]]\n"data.keypoint_scale" = [2.0, 0.5]\n',
    )
    m = ablation.load_matrix(path)
    cells = [c for c in ablation.expand(m) if c.values["data.keypoint_scale"] == 2.0]
    jobs = ablation.make_jobs(ablation.Store(tmp_path / "runs" / "m"), {}, cells)
    objects = {j.group: j.cells[0][1]["data.objects"] for j in jobs}
    assert [(objects[j.group], [objects[g] for g in j.after]) for j in jobs] == [
        ([1], []),
        ([1, 2], [[1]]),
        ([2], [[1, 2]]),
    ]


def _waiting_job(group: str, after: tuple[str, ...] = ()) -> jobs.Job:
    return jobs.Job(store="", dataset_root="", group=group, cells=(), after=after)


def test_an_adopter_starts_when_its_own_trainer_ends_not_when_all_have():
    # 3 trainings on 2 workers: t2 runs alone unless a1 (waiting for t1 only) starts beside it
    t0, t1, t2 = _waiting_job("t0"), _waiting_job("t1"), _waiting_job("t2")
    a0, a1 = _waiting_job("a0", ("t0",)), _waiting_job("a1", ("t1",))
    order = [t0, t1, t2, a0, a1]
    capacity, started, queued, log = 2, [], [], []

    def submit(job):
        queued.append(job.group)
        log.append(("submit", job.group))
        return job.group

    def first_ended(handles):
        while len(started) < capacity and queued:  # a pool of 2 takes jobs in FIFO order
            started.append(queued.pop(0))
        group = started.pop(0)  # the oldest running job ends first
        log.append(("end", group))
        return group, lambda: [group]

    done = []
    errors = executors.run_when_ready(order, submit, first_ended, lambda j, d: done.extend(d))
    assert errors == [] and sorted(done) == ["a0", "a1", "t0", "t1", "t2"]
    assert log.index(("submit", "a1")) < log.index(("end", "t2"))
    assert log.index(("submit", "a0")) > log.index(("end", "t0"))
    assert log.index(("submit", "a1")) > log.index(("end", "t1"))


def test_a_failed_trainer_releases_the_jobs_waiting_for_it():
    t, a = _waiting_job("t"), _waiting_job("a", ("t",))

    def boom():
        raise RuntimeError("boom")

    def first_ended(handles):
        group = handles[0]
        return group, boom if group == "t" else (lambda: [group])

    done = []
    errors = executors.run_when_ready(
        [t, a], lambda j: j.group, first_ended, lambda j, d: done.extend(d)
    )
    assert done == ["a"] and [(j.group, str(e)) for j, e in errors] == [("t", "boom")]


def test_a_failed_job_does_not_stop_the_job_waiting_for_it(dataset_root, tmp_path, monkeypatch):
    body = TINY_BASE + '[axes]\n"data.keypoint_scale" = [2.0, 0.5]\n'
    path = write_matrix(tmp_path / "m.toml", body, dataset=str(dataset_root))
    m = ablation.load_matrix(path)
    first, second = ablation.expand(m)
    real = jobs.run_job

    def run_job(job):
        if job.group == first.group:  # the job whose ED_S the second would adopt
            raise RuntimeError("boom")
        return real(job)

    monkeypatch.setattr(jobs, "run_job", run_job)  # where the executors look it up
    with pytest.raises(RuntimeError, match="boom"):
        ablation.run_matrix(m, runs=tmp_path / "runs", workers=0, progress=False)
    store = ablation.Store(tmp_path / "runs" / "m")
    assert store.is_done(second.cell_id) and not store.is_done(first.cell_id)
    assert list(pd.read_parquet(store.results)["cell_id"]) == [second.cell_id]
    facts = json.loads((store.train_dir(second.group) / "trained.json").read_text())
    assert facts["adopted_ed_s"] == {}  # its donor failed: it trained its own


def test_unknown_executor_is_refused(tmp_path):
    path = write_matrix(tmp_path / "m.toml", TWO_TRAININGS)
    with pytest.raises(AblationError, match="--executor 'slurm'"):
        ablation.run_matrix(ablation.load_matrix(path), runs=tmp_path, executor="slurm")


def test_cli_lists_cells_and_reports_a_bad_matrix_in_one_line(tmp_path, capsys):
    from rcvbench import cli

    path = write_matrix(tmp_path / "m.toml", TWO_TRAININGS)
    assert cli.main(["ablate", str(path), "--list"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 and "'model.architecture': 'parallel'" in out[0]
    bad = write_matrix(tmp_path / "bad.toml", '[axes]\n"model.backend" = ["pointnet3"]\n')
    assert cli.main(["ablate", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("rcvbench ablate: error:") and "model.backend" in err
    assert len(err.splitlines()) == 1


def test_only_runs_the_chosen_cells_and_a_later_run_finishes_the_rest(dataset_root, tmp_path):
    path = write_matrix(tmp_path / "m.toml", TWO_TRAININGS, dataset=str(dataset_root))
    m = ablation.load_matrix(path)
    cells = ablation.expand(m)
    part = ablation.run_matrix(
        m,
        runs=tmp_path / "runs",
        workers=0,
        progress=False,
        only={"model.architecture": ["cascade"]},
    )
    store = part.store
    assert [c.values["model.architecture"] for c in part.cells] == ["cascade"]
    assert [store.is_done(c.cell_id) for c in cells] == [False, True]
    assert len(store.manifest()) == 2  # the store lists every cell
    assert set(pd.read_parquet(store.results)["cell_id"]) == {cells[1].cell_id}
    rest = ablation.run_matrix(m, runs=tmp_path / "runs", workers=0, progress=False)
    assert rest.skipped == 1 and rest.finished == 1
    assert set(rest.results["cell_id"]) == {c.cell_id for c in cells}


def test_only_names_an_axis_or_value_the_matrix_lacks(tmp_path, capsys):
    from rcvbench import cli

    path = write_matrix(
        tmp_path / "m.toml", TINY_BASE + '[axes]\n"data.objects" = [[1], [2]]\n"seed" = [0, 1]\n'
    )
    assert cli.main(["ablate", str(path), "--list", "--only", "data.objects=[2]"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 and all("'data.objects': [2]" in line for line in out)
    assert cli.main(["ablate", str(path), "--list", "--only", "data.objects=[[1], [2]]"]) == 0
    assert cli.main(["ablate", str(path), "--list", "--only", "seed=1"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 4 + 2
    for bad, message in [("seeds=1", "not an axis"), ("seed=5", "[5] not among"), ("seed", "AXIS")]:
        assert cli.main(["ablate", str(path), "--only", bad]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "runs").exists()


def test_a_live_lock_refuses_a_second_driver_and_a_stale_one_is_taken_over(tmp_path):
    path = write_matrix(tmp_path / "m.toml", TWO_TRAININGS)
    m = ablation.load_matrix(path)
    store = tmp_path / "runs" / m.name
    store.mkdir(parents=True)
    import socket

    lock = store / ".lock"
    lock.write_text(json.dumps({"host": socket.gethostname(), "pid": os.getpid()}))
    with pytest.raises(AblationError, match="another `rcvbench ablate` is running this store"):
        ablation.run_matrix(m, runs=tmp_path / "runs", workers=0, progress=False)
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    lock.write_text(json.dumps({"host": socket.gethostname(), "pid": int(dead.stdout)}))
    with ablation.store_lock(store):  # the dead driver's lock is taken over
        assert json.loads(lock.read_text())["pid"] == os.getpid()
    assert not lock.exists()


# --- ablations/main_results_ycbv.toml -------------------------------------------------------------

YCBV_MATRIX = Path(__file__).parent.parent / "ablations" / "main_results_ycbv.toml"


def test_ycbv_main_results_matrix_has_42_cells_with_stable_ids():
    m = ablation.load_matrix(YCBV_MATRIX)
    assert (m.name, m.benchmark, m.dataset, m.dataset_label) == (
        "main_results_ycbv",
        "ycbv",
        "ycbv",
        "ycbv",
    )
    cells = ablation.expand(m)
    assert len(cells) == 21 * 2
    assert [c.values for c in cells] == [
        {"data.objects": [obj], "eval.icp": icp} for obj in range(1, 22) for icp in (False, True)
    ]
    assert all(c.config.model.architecture == "cascade" for c in cells)
    assert all(c.config.model.backend == "pointnet2" for c in cells)
    assert all(c.config.data.train_split == "train_real" for c in cells)
    ids = [c.cell_id for c in cells]
    assert len(set(ids)) == 42 and len({c.group for c in cells}) == 21  # ICP shares training
    assert ids == [c.cell_id for c in ablation.expand(ablation.load_matrix(YCBV_MATRIX))]
    # --dataset with any path to a folder named ycbv keeps the ids
    for root in ("/data/bop/ycbv", "/elsewhere/ycbv"):
        other = ablation.expand(ablation.load_matrix(YCBV_MATRIX, dataset=root))
        assert [c.cell_id for c in other] == ids


def test_ycbv_main_results_matrix_regenerates_the_ycb_tables():
    from rcvbench import report

    m = ablation.load_matrix(YCBV_MATRIX)
    assert m.tables == ("results_mean", "YCB")
    assert [lay.name for lay in report.report_layouts(m)] == ["results_mean", "YCB"]
    ycb_cols = [c.label for c in report.layout("results_mean").columns if c.benchmark == "ycbv"]
    assert ycb_cols == ["YCB ADD(S) AUC", "YCB ADD-S AUC"]


def test_ycbv_main_results_matrix_without_a_root_stops_naming_the_dataset(
    tmp_path, monkeypatch, capsys
):
    from rcvbench import cli

    monkeypatch.chdir(tmp_path)  # no ./ycbv here
    runs = tmp_path / "runs"
    args = ["ablate", str(YCBV_MATRIX), "--runs", str(runs), "--workers", "0", "--quiet"]
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "main_results_ycbv.toml: dataset = 'ycbv' is not a directory" in err
    assert not (runs / "main_results_ycbv").exists()  # no store, no synthetic fallback
    missing = tmp_path / "nowhere" / "ycbv"
    with pytest.raises(AblationError, match=re.escape(f"dataset = '{missing}' is not a directory")):
        m = ablation.load_matrix(YCBV_MATRIX, dataset=str(missing))
        ablation.run_matrix(m, runs=runs, workers=0, progress=False)
    assert not runs.exists()  # stopped before any store or training


def test_the_eta_counts_only_jobs_that_trained():
    assert ablation.eta_text(0.0, 0, 48) == "48 jobs left, ETA after the first training"
    # two jobs in 45 min, one of them adopted everything: 45 min per training job
    assert ablation.eta_text(2700.0, 1, 46) == "46 jobs left, 45m per training job, ETA 34h30m"
    assert ablation.eta_text(100.0, 3, 0) == "0 jobs left"


def test_cell_ids_are_the_same_on_every_machine_until_the_scheme_changes():
    # Pinned: a change of these ids orphans every run store, so it must be deliberate
    # (a new scope, a code version bumped in config.SCOPE_VERSIONS).
    demo = ablation.load_matrix(Path(__file__).parents[1] / "ablations" / "demo.toml")
    cells = ablation.expand(demo)
    assert [c.cell_id for c in cells] == [
        "3ef820614b43",
        "9d0bc4179967",
        "09f190afce4d",
        "d78451054f68",
    ]
    more = replace(cells[0].config, record=replace(cells[0].config.record, detail_best=3))
    assert ablation.cell_id(more, demo.dataset_label) != cells[0].cell_id


def test_the_learning_curve_matrix_expands_as_declared():
    from rcvbench.runs import network_id

    m = ablation.load_matrix(Path(__file__).parents[1] / "ablations" / "learning_curve.toml")
    cells = ablation.expand(m)
    levels = {"easy": (3, 2), "medium": (5, 4), "lmo": (5, 4)}  # each with its clutter
    assert len(cells) == len(levels) * 2 * 3
    for c in cells:
        s = c.config.synth
        assert (s.objects_per_scene, s.distractors_per_scene) == levels[s.level]
    budgets = {(c.config.train.reg_frames, c.config.train.reg_steps) for c in cells}
    assert budgets == {(f, s) for f in (600, 4800) for s in (250, 1000, 3000)}
    seg_steps = {"easy": 160, "medium": 320, "lmo": 480}  # each level's preset ED_S
    assert all(c.config.train.seg_steps == seg_steps[c.config.synth.level] for c in cells)
    # one ED_S per level, shared by its budgets; every cell its own ED_M
    assert len({network_id(c.config, "ed_s") for c in cells}) == len(levels)
    assert len({network_id(c.config, "ed_m") for c in cells}) == len(cells)


@pytest.mark.parametrize(
    "path", sorted((Path(__file__).parents[1] / "ablations").glob("*.toml")), ids=lambda p: p.stem
)
def test_every_committed_matrix_loads_and_expands(path):
    m = ablation.load_matrix(path)
    assert m.name == path.stem  # its store and its reports are named after the file
    assert ablation.expand(m)


def test_the_train_like_test_matrix_shares_what_it_says():
    from rcvbench.runs import network_id

    root = Path(__file__).parents[1] / "ablations"
    cells = ablation.expand(ablation.load_matrix(root / "lmo_train_like_test.toml"))
    seg_long = ablation.expand(ablation.load_matrix(root / "lmo_seg_long.toml"))
    share_0 = [c for c in cells if c.config.synth.train_like_test == 0.0]
    assert {c.cell_id for c in share_0} == {c.cell_id for c in seg_long}  # the same cells
    per_share = {}
    for c in cells:
        per_share.setdefault(c.config.synth.train_like_test, []).append(c)
    assert {k: len(v) for k, v in per_share.items()} == {0.0: 4, 0.5: 5, 1.0: 1}
    # (network ids leave the objects out) one ED_M per share: ED_S's steps do not enter it
    assert len({network_id(c.config, "ed_m") for c in cells}) == len(per_share)
    ed_s = {(c.config.synth.train_like_test, c.config.train.seg_steps) for c in cells}
    assert len({network_id(c.config, "ed_s") for c in cells}) == len(ed_s)
