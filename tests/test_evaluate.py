"""rcvbench.evaluate and pipeline: the oracle chain, a whole ci run, failures as rows."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from rcvbench import cli, config, evaluate, export, metrics, pipeline, runs
from rcvbench.data import synth
from rcvbench.data.bop import BopDataset


@pytest.fixture(scope="module")
def clean_dataset(tmp_path_factory):
    """A noise-free ci synthetic dataset (exact ray-cast depth)."""
    cfg = replace(config.preset("ci").synth, noise=False)
    root = tmp_path_factory.mktemp("clean") / "dataset"
    synth.generate(root, cfg, seed=0, progress=False)
    return BopDataset(root)


def _cfg(**sections) -> config.Config:
    base = config.preset("ci")
    d = {"voting": {"rho": 0.005}, "data": {"n_points": 2048, "n_foreground": 256}}
    for key, values in sections.items():
        d.setdefault(key, {}).update(values)
    return config.from_dict(d, base=base)


def test_oracle_radii_give_correct_poses_on_noise_free_frames(clean_dataset, tmp_path):
    cfg = _cfg(eval={"icp": False})
    summary = evaluate.evaluate(tmp_path, cfg, dataset=clean_dataset, oracle=True, progress=False)
    mean = summary["mean"]
    assert summary["n_rows"] >= 3
    assert mean["acc_add_or_adds"] == 100.0
    assert mean["kp_err_mm"] < 2 * cfg.voting.rho * 1000
    assert mean["failed"] == 0
    rows = pd.read_parquet(tmp_path / "results.parquet")
    assert (rows["add"] < 0.1 * rows["diameter"]).all()


def test_rows_and_summary_have_exactly_the_declared_columns(clean_dataset, tmp_path):
    from rcvbench import columns

    cfg = _cfg(eval={"icp": True})
    summary = evaluate.evaluate(tmp_path, cfg, dataset=clean_dataset, oracle=True, progress=False)
    rows = pd.read_parquet(tmp_path / "results.parquet")
    assert not rows["failed"].any()  # every row posed and refined: every column is there
    assert list(rows.columns) == list(columns.FRAME_COLUMNS)
    for per_object in summary["objects"].values():
        assert list(per_object) == list(columns.SUMMARY_COLUMNS)


def test_evaluation_gives_the_callers_thread_count_back(clean_dataset, tmp_path):
    import torch

    before = torch.get_num_threads()
    cfg = _cfg(eval={"icp": False}, train={"threads": before + 1})
    try:
        torch.set_num_threads(before)
        evaluate.evaluate(tmp_path, cfg, dataset=clean_dataset, oracle=True, progress=False)
        assert torch.get_num_threads() == before
    finally:
        torch.set_num_threads(before)


@pytest.fixture(scope="module")
def ci_run(clean_dataset, tmp_path_factory):
    """A whole ci run (train + evaluate + recording). Threshold 0 makes every point a voter
    candidate, so sampling, regression and voting run even though two epochs of ED_S do not
    yet segment; the fit may still refuse the (untrained) keypoints."""
    cfg = _cfg(eval={"seg_threshold": 0.0}, train={"epochs": 2})
    run_dir = tmp_path_factory.mktemp("run") / "run"
    summary = pipeline.run(cfg, run_dir, dataset=clean_dataset, progress=False)
    return cfg, run_dir, summary


def test_a_ci_run_writes_a_row_per_frame_with_finite_metrics_or_a_reason(ci_run):
    cfg, run_dir, summary = ci_run
    rows = pd.read_parquet(run_dir / "results.parquet")
    assert len(rows) == summary["n_rows"] > 0
    for column in ("miou", "vcs", "kp_err_mm", "n_voters", "t_total"):
        assert np.isfinite(rows[column]).all(), column
    posed = rows[~rows["failed"]]
    for column in ("add", "adds", "add_s", "add_s_icp"):
        assert np.isfinite(posed[column]).all(), column
    assert (posed["adds"] <= posed["add"] + 1e-9).all()
    failed = rows[rows["failed"]]
    assert (failed["failure"].str.len() > 0).all() and np.isinf(failed["add"]).all()
    assert (rows["n_voters"] == cfg.data.n_foreground).all()
    for stage in evaluate.STAGES:
        assert (rows[f"t_{stage}"] >= 0).all()
    assert (rows["t_vote"] > 0).all()
    on_disk = json.loads((run_dir / "summary.json").read_text())
    assert on_disk["n_rows"] == len(rows)
    assert set(on_disk["objects"]) == {str(o) for o in cfg.data.objects}


def test_the_bop_csv_holds_one_pose_per_posed_row_in_millimetres(ci_run):
    _, run_dir, _ = ci_run
    rows = pd.read_parquet(run_dir / "results.parquet")
    posed = rows[~rows["failed"]]
    poses = export.read_bop_csv(run_dir / "bop_results.csv")
    assert len(poses) == len(posed)
    for pose, (_, row) in zip(poses, posed.iterrows()):
        assert (pose["scene_id"], pose["im_id"], pose["obj_id"]) == (
            row["scene_id"],
            row["im_id"],
            row["obj_id"],
        )
        assert np.allclose(pose["t"], np.asarray(row["t_est_icp"]), atol=1e-6)
        image = rows[(rows["scene_id"] == row["scene_id"]) & (rows["im_id"] == row["im_id"])]
        assert pose["time"] == pytest.approx(image["t_total"].sum())  # the image's total


def test_the_recording_holds_training_curves_and_frames(ci_run):
    from rcvbench.recording import read_component, rrd_summary, timeline_range

    cfg, run_dir, summary = ci_run
    rrd = run_dir / "recording.rrd"
    entities = {e.entity_path: e for e in rrd_summary(rrd)}
    assert any(p.startswith("/train/obj_000001/ed_s") for p in entities)
    assert any(p.startswith("/train/obj_000001/ed_m") for p in entities)
    assert timeline_range(rrd, "frame") == (0, summary["n_rows"] - 1)
    miou = read_component(rrd, "metrics/ratio/miou", "Scalars:scalars", "frame")
    assert len(miou) == summary["n_rows"]
    keypoints = read_component(rrd, "world/keypoints/est", "Points3D:positions", "frame")
    assert keypoints and all(k.shape == (cfg.data.n_keypoints, 3) for _, k in keypoints)
    for i in range(cfg.data.n_keypoints):
        assert read_component(rrd, f"world/accumulator/kp{i}", "Points3D:positions", "frame")
    gt = read_component(rrd, "world/keypoints/gt", "Points3D:positions", "frame")
    assert len(gt) == min(summary["n_rows"], cfg.record.detail_first + cfg.record.detail_worst)


def _rows_by_entity(rrd) -> dict[str, int]:
    from rcvbench.recording import rrd_summary

    return {e.entity_path: e.rows for e in rrd_summary(rrd)}


def test_eval_command_reevaluates_a_run_and_replaces_its_recordings_evaluation(ci_run, capsys):
    from rcvbench.recording import read_component, timeline_range

    def frame_lines():
        return [str(v) for _, v in read_component(rrd, "log/frames", "TextLog:text", "frame")]

    _, run_dir, summary = ci_run
    rrd = run_dir / "recording.rrd"
    before = _rows_by_entity(rrd)
    assert all("-> ICP" in line for line in frame_lines())
    assert cli.main(["eval", str(run_dir), "--no-icp", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "before ICP" in out and "after ICP" in out and "mean" in out
    again = json.loads((run_dir / "summary.json").read_text())
    assert again["n_rows"] == summary["n_rows"]
    assert math.isnan(again["mean"]["acc_add_or_adds_icp"])  # ICP was off
    after = _rows_by_entity(rrd)
    trained = {p: n for p, n in before.items() if p.startswith("/train/")}
    assert {p: after[p] for p in trained} == trained  # the training stays, steps included
    assert not any("-> ICP" in line for line in frame_lines())  # the ICP-on one is gone
    assert after["/metrics/ratio/miou"] == summary["n_rows"]  # one evaluation, not two
    assert timeline_range(rrd, "frame") == (0, summary["n_rows"] - 1)


def test_eval_on_another_dataset_writes_only_to_out(ci_run, tmp_path, capsys):
    # A test-only dataset of the same objects, seeded apart: the run's own results and
    # recording stay those of its own test split.
    _, run_dir, _ = ci_run
    before = {p.name: p.stat().st_mtime_ns for p in run_dir.iterdir()}
    other = tmp_path / "wide"
    argv = ["synth", "--preset", "ci", "--out", str(other), "--seed", "7", "--quiet"]
    assert cli.main([*argv, "--train-scenes", "0", "--test-scenes", "2", "--test-frames", "2"]) == 0
    out = tmp_path / "on_wide"
    argv = ["eval", str(run_dir), "--data", str(other), "--out", str(out), "--quiet"]
    assert cli.main([*argv, "--seg-threshold", "0.0", "--no-icp"]) == 0
    capsys.readouterr()
    rows = pd.read_parquet(out / "results.parquet")
    assert sorted(rows["scene_id"].unique()) == [0, 1] and len(rows) >= 2
    assert (out / "summary.json").is_file() and (out / "recording.rrd").is_file()
    assert {p.name: p.stat().st_mtime_ns for p in run_dir.iterdir()} == before


def test_eval_seg_min_points_gives_voters_where_none_pass_the_threshold(ci_run, tmp_path, capsys):
    _, run_dir, _ = ci_run
    argv = ["eval", str(run_dir), "--seg-threshold", "1.0", "--no-icp", "--no-record", "--quiet"]
    assert cli.main([*argv, "--out", str(tmp_path / "none")]) == 0  # no probability is 1
    none = pd.read_parquet(tmp_path / "none" / "results.parquet")
    assert (none["n_voters"] == 0).all() and none["failure"].str.startswith("only 0 voters").all()
    assert cli.main([*argv, "--out", str(tmp_path / "some"), "--seg-min-points", "16"]) == 0
    capsys.readouterr()
    some = pd.read_parquet(tmp_path / "some" / "results.parquet")
    assert (some["n_voters"] == 16).all()  # they vote (the ci networks' votes may not fit)
    assert not some["failure"].str.contains("voters above the segmentation threshold").any()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--data", "{other}"], "--data {other}: needs --out (where its results go)"),
        (["--seg-threshold", "1.5"], "eval.seg_threshold = 1.5 must lie in [0, 1]"),
        (["--seg-min-points", "-2"], "--seg-min-points: eval.seg_min_points = -2 must be >= 0"),
        (["--data", "{missing}", "--out", "{out}"], "{missing}"),
    ],
)
def test_eval_refuses_bad_options_before_writing_anything(ci_run, tmp_path, capsys, extra, message):
    _, run_dir, _ = ci_run
    paths = {"other": tmp_path / "other", "missing": tmp_path / "missing", "out": tmp_path / "out"}
    (paths["other"]).mkdir()
    extra = [a.format(**paths) for a in extra]
    before = {p.name: p.stat().st_mtime_ns for p in run_dir.iterdir()}
    assert cli.main(["eval", str(run_dir), *extra, "--quiet"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("rcvbench eval: error: ") and message.format(**paths) in line
    assert not paths["out"].exists()
    assert {p.name: p.stat().st_mtime_ns for p in run_dir.iterdir()} == before


def test_eval_checkpoint_last_evaluates_the_last_epoch(ci_run, tmp_path, monkeypatch, capsys):
    _, run_dir, _ = ci_run
    loaded = []
    real = runs.load_trained
    monkeypatch.setattr(
        runs, "load_trained", lambda *a, **k: loaded.append(k["which"]) or real(*a, **k)
    )
    argv = ["eval", str(run_dir), "--out", str(tmp_path), "--no-record", "--no-icp", "--quiet"]
    assert cli.main([*argv, "--checkpoint", "last"]) == 0
    assert cli.main(argv) == 0
    capsys.readouterr()
    assert loaded == ["last", "best"]


def test_an_empty_prediction_is_a_failed_row_and_the_run_goes_on(ci_run, clean_dataset, tmp_path):
    cfg, run_dir, _ = ci_run
    cfg = replace(cfg, eval=replace(cfg.eval, seg_threshold=1.0))  # nothing passes
    summary = evaluate.evaluate(
        run_dir, cfg, dataset=clean_dataset, progress=False, out_dir=tmp_path
    )
    rows = pd.read_parquet(tmp_path / "results.parquet")
    assert rows["failed"].all()
    assert rows["failure"].str.contains("voters").all()
    assert np.isinf(rows["add"]).all() and not rows["correct"].any()
    assert summary["mean"]["acc_add_or_adds"] == 0.0 and summary["mean"]["auc_adds"] == 0.0
    assert export.read_bop_csv(tmp_path / "bop_results.csv") == []


def test_worst_frames_keeps_the_n_largest_errors():
    worst = evaluate.WorstFrames(2)
    for index, error in enumerate([0.01, 0.5, math.inf, 0.2, 0.5]):
        worst.offer(index, error, {"i": index})
    assert [i for i, _ in worst.items()] == [2, 1]


def test_best_frames_keeps_the_n_smallest_errors_and_matches_the_reference():
    from rcvbench.recording import select_detail_frames

    errors = [0.3, math.inf, 0.01, 0.2, 0.01, math.nan, 0.5]
    best = evaluate.BestFrames(3)
    for index, error in enumerate(errors):
        best.offer(index, error, None)
    assert sorted(i for i, _ in best.items()) == [2, 3, 4]
    reference = [None if not math.isfinite(e) else e for e in errors]
    assert select_detail_frames(reference, first=0, worst=0, best=3) == {2, 3, 4}


def test_summary_counts_failures_as_incorrect_with_no_auc_area():
    def row(err, correct, failed=False):
        return {
            "obj_id": 1,
            "add": err,
            "adds": err,
            "add_s": err,
            "add_icp": err,
            "adds_icp": err,
            "add_s_icp": err,
            "correct": correct,
            "correct_icp": correct,
            "icp": True,
            "miou": 0.5,
            "vcs": 0.5,
            "kp_err_mm": 1.0,
            "failed": failed,
            **{f"t_{s}": 0.01 for s in evaluate.STAGES},
            "t_total": 0.06,
        }

    s = evaluate.summarise([row(0.0, True), row(math.inf, False, failed=True)])["objects"]["1"]
    assert s["acc_add_or_adds"] == 50.0 and s["failed"] == 1.0
    assert s["auc_adds"] == pytest.approx(50.0)  # one perfect frame of two
    assert s["fps"] == pytest.approx(1 / 0.06)


def test_the_recording_details_the_first_worst_and_best_frames(clean_dataset, tmp_path):
    from rcvbench.recording import open_recorder, read_component, select_detail_frames

    cfg = _cfg(record={"detail_first": 0, "detail_worst": 1, "detail_best": 1}, eval={"icp": False})
    rrd = tmp_path / "recording.rrd"
    with open_recorder(rrd, "best", config=cfg.record) as rec:  # GT radii: finite errors
        evaluate.evaluate(
            tmp_path, cfg, dataset=clean_dataset, oracle=True, recorder=rec, progress=False
        )
    rows = pd.read_parquet(tmp_path / "results.parquet")
    score = rows["add_s_icp"] if cfg.eval.icp else rows["add_s"]
    want = select_detail_frames(rows["add"].tolist(), 0, 1, 1, scores=score.tolist())
    gt = read_component(rrd, "world/keypoints/gt", "Points3D:positions", "frame")
    assert {int(frame) for frame, _ in gt} == want
    # the worst by ADD and the best by the cell's ADD(S) error: two frames
    assert want == {int(rows["add"].idxmax()), int(score.idxmin())} and len(want) == 2


def test_every_estimate_of_an_image_carries_the_images_total_time(tmp_path):
    """BOP's time is per image: two objects in scene 1 image 0 (one failed) share 0.5 s."""

    def row(im_id, obj_id, seconds, failed=False):
        pose = {} if failed else {"R_est": np.eye(3).ravel().tolist(), "t_est": [0, 0, 0.5]}
        return {"scene_id": 1, "im_id": im_id, "obj_id": obj_id, "failed": failed,
                "t_total": seconds, **pose}  # fmt: skip

    rows = [row(0, 1, 0.2), row(0, 2, 0.1), row(0, 3, 0.2, failed=True), row(1, 1, 0.25)]
    path = tmp_path / "bop_results.csv"
    export.write_bop_csv(evaluate._bop_rows(rows), path)
    back = export.read_bop_csv(path)
    assert [(r["im_id"], r["obj_id"]) for r in back] == [(0, 1), (0, 2), (1, 1)]
    assert [r["time"] for r in back] == [pytest.approx(0.5), pytest.approx(0.5), 0.25]


def test_a_finished_run_run_again_keeps_its_whole_recording(ci_run, clean_dataset):
    """`nox -s demo` twice: training is skipped the second time, and its curves stay."""
    cfg, run_dir, _ = ci_run
    rrd = run_dir / "recording.rrd"
    pipeline.run(cfg, run_dir, dataset=clean_dataset, progress=False)  # as the fixture did
    before = _rows_by_entity(rrd)
    pipeline.run(cfg, run_dir, dataset=clean_dataset, progress=False)
    assert _rows_by_entity(rrd) == before  # same entities and rows: nothing lost or doubled
    assert sum(p.startswith("/train/") for p in before) > 10


def test_a_recording_lost_with_its_process_is_rebuilt_from_history(ci_run, clean_dataset):
    """Training killed (SIGKILL) before its recording was written: the next run's recording
    holds every epoch, from history.json, and the dead process's part file is gone."""
    from rcvbench.recording import read_component

    cfg, run_dir, _ = ci_run
    (run_dir / "recording.rrd").unlink()
    part = run_dir / ".recording.rrd.4194305.deadbeef.part"  # above Linux's pid_max: dead
    part.write_bytes(b"a killed recorder's data")
    pipeline.run(cfg, run_dir, dataset=clean_dataset, progress=False)
    history = runs.load_history(run_dir)
    assert history and not part.exists()
    for obj, nets in history.items():
        for network, rows in nets.items():
            logged = read_component(
                run_dir / "recording.rrd", f"train/{obj}/{network}/train_loss", "Scalars:scalars",
                "epoch",
            )  # fmt: skip
            assert [t for t, _ in logged] == [r["epoch"] for r in rows]
            assert [v[0] for _, v in logged] == pytest.approx([r["train_loss"] for r in rows])


def test_a_resumed_training_records_the_epochs_before_the_kill_too(clean_dataset, tmp_path):
    """Killed after ED_S's first epoch, before its recording was written; the resumed run's
    recording still holds both epochs of both networks."""
    from rcvbench import recording
    from rcvbench.recording import read_component

    cfg = _cfg(train={"epochs": 2}, eval={"icp": False})
    run_dir = tmp_path / "run"
    log_epoch = recording.Recorder.log_epoch

    def killed_after_first_epoch(self, epoch, network, **scalars):
        log_epoch(self, epoch, network, **scalars)
        self.close = lambda: None  # a SIGKILL: the recorder never writes its file
        raise KeyboardInterrupt

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(recording.Recorder, "log_epoch", killed_after_first_epoch)
        with pytest.raises(KeyboardInterrupt):
            pipeline.run(cfg, run_dir, dataset=clean_dataset, progress=False)
    assert not (run_dir / "recording.rrd").exists()
    pipeline.run(cfg, run_dir, dataset=clean_dataset, progress=False)  # resumes at epoch 1
    for network in ("ed_s", "ed_m"):
        path = f"train/obj_000001/{network}/train_loss"
        logged = read_component(run_dir / "recording.rrd", path, "Scalars:scalars", "epoch")
        assert [t for t, _ in logged] == [0, 1], network


def test_a_coarse_icp_stage_recovers_a_pose_the_fine_one_cannot():
    """A keypoint pose ~0.25 diameters off: ICP at 0.1 diameters stalls (0.2 d left), a first
    stage at 0.3 d brings it into the fine stage's basin (exact on a noise-free view)."""
    from types import SimpleNamespace

    from scipy.spatial.transform import Rotation
    from test_pose import _l_shape_points

    rng = np.random.default_rng(5)
    model = _l_shape_points(2000, rng)
    R_gt = Rotation.from_euler("xyz", [20, -30, 45], degrees=True).as_matrix()
    t_gt = np.array([0.05, -0.02, 0.6])
    scene = model @ R_gt.T + t_gt
    scene = scene[scene[:, 2] < np.median(scene[:, 2]) + 0.01]  # the near side
    obj = SimpleNamespace(points=model, diameter=0.13, surface=lambda n: (model, None))
    R0 = Rotation.from_euler("xyz", [8, -6, 10], degrees=True).as_matrix() @ R_gt
    t0 = t_gt + np.array([0.02, -0.02, 0.01])
    cfg = config.preset("easy")
    errors = {}
    for coarse in (0.0, 0.3):
        c = replace(cfg, eval=replace(cfg.eval, icp_coarse_rel=coarse))
        R, t, fitness, _ = evaluate.refine_icp(obj, scene, R0, t0, c)
        errors[coarse] = metrics.add(R, t, R_gt, t_gt, model) / obj.diameter
        assert 0.0 < fitness <= 1.0
    assert metrics.add(R0, t0, R_gt, t_gt, model) / obj.diameter > 0.2
    assert errors[0.0] > 0.1  # one stage: not correct by ADD's 0.1 d
    assert errors[0.3] < 1e-6


def test_the_robust_kernel_weighs_the_fine_icp_stage_only(monkeypatch):
    # Tukey's biweight in the coarse stage would give a pose 0.2 d off no basin
    from types import SimpleNamespace

    calls = []

    def fake_icp(src, dst, R, t, diameter, *, max_corr_rel, robust_rel, **kw):
        calls.append((max_corr_rel, robust_rel))
        return SimpleNamespace(R=R, t=t, fitness=1.0, rmse=0.0)

    monkeypatch.setattr(evaluate.pose, "icp", fake_icp)
    obj = SimpleNamespace(diameter=0.1, surface=lambda n: (np.zeros((4, 3)), None))
    cfg = config.preset("easy")
    for coarse, expected in ((0.2, [(0.2, 0.0), (0.1, 0.05)]), (0.0, [(0.1, 0.05)])):
        calls.clear()
        c = replace(cfg, eval=replace(cfg.eval, icp_coarse_rel=coarse, icp_robust_rel=0.05))
        evaluate.refine_icp(obj, np.ones((5, 3)), np.eye(3), np.zeros(3), c)
        assert calls == expected


def test_icp_onto_surface_samples_stays_at_the_pose_the_sparse_vertices_pull_it_from():
    """obj_1's mesh (1,990 vertices, unevenly spread over its parts): ICP started at the
    true pose of a noisy near-side view walks ~0.01 diameters away when it registers onto
    the vertices (each scene point's nearest vertex is millimetres off), and stays within
    0.005 d onto 20,000 area-uniform surface samples (eval.icp_model_points)."""
    from scipy.spatial.transform import Rotation

    from rcvbench.data.surface import sample_surface
    from rcvbench.data.synth.objects import make_object
    from rcvbench.data.types import ObjectModel, Symmetry

    o = make_object(1)
    v = o.vertices.astype(np.float64) / 1000
    obj = ObjectModel(1, v, o.faces, o.normals, o.diameter / 1000, np.ones(3), v.min(0), Symmetry())
    cfg = config.preset("easy")
    rng = np.random.default_rng(3)
    drift = {0: [], 20000: []}
    for view in range(4):
        R, t = Rotation.random(random_state=view).as_matrix(), np.array([0.03, -0.02, 0.8])
        truth, normals = sample_surface(v, o.faces, o.normals, 4000, seed=100 + view)
        cam = truth @ R.T + t
        near = cam[((normals @ R.T) * cam).sum(1) < 0][:300]  # faces the camera at 0
        scene = near + rng.normal(0, 0.0015, near.shape)  # the sensor's ~1.5 mm at 0.8 m
        for n in drift:
            c = replace(cfg, eval=replace(cfg.eval, icp_coarse_rel=0.0, icp_model_points=n))
            R1, t1, _, _ = evaluate.refine_icp(obj, scene, R, t, c)
            drift[n].append(metrics.add(R1, t1, R, t, v) / obj.diameter)
    assert np.mean(drift[0]) > 0.005
    assert max(drift[20000]) < 0.005 and np.mean(drift[20000]) < np.mean(drift[0]) / 2
