"""rcvbench.recording: what goes into recording.rrd, read back with rerun's own reader."""

from __future__ import annotations

import json
import os
import re
import struct
import subprocess
import sys

import numpy as np
import pytest

from rcvbench.config import RecordConfig
from rcvbench.errors import InputError, RecordingError
from rcvbench.recording import (
    PATHS,
    AccumulatorGrid,
    FrameDetail,
    NullRecorder,
    Recorder,
    open_recorder,
    read_component,
    recording_ids,
    rrd_summary,
    select_detail_frames,
)

K_KEYPOINTS = 3
FRACTION = 0.5


@pytest.fixture(autouse=True)
def strict_rerun():
    """A bad argument to a rerun archetype raises instead of logging an empty one."""
    import rerun as rr

    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(False)


def _rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], np.float32)


def make_detail(rng: np.random.Generator, n: int = 256, m: int = 32, grid: int = 8) -> FrameDetail:
    """A small, self-consistent frame: an object 0.6 m in front of the camera on a wall."""
    model = rng.uniform(-0.03, 0.03, (100, 3)).astype(np.float32)
    R, t = _rot_y(0.4), np.array([0.01, -0.02, 0.6], np.float32)
    on_object = model[rng.integers(0, len(model), n // 2)] @ R.T + t
    wall = np.c_[rng.uniform(-0.2, 0.2, (n - n // 2, 2)), np.full(n - n // 2, 0.7)]
    points = np.r_[on_object, wall].astype(np.float32)
    labels = np.r_[np.ones(n // 2), np.zeros(n - n // 2)].astype(np.int64)
    kps_gt = (np.eye(3, dtype=np.float32) * 0.06)[:K_KEYPOINTS] @ R.T + t
    accumulators = [
        AccumulatorGrid(rng.integers(0, 50, (grid, grid, grid)), kps_gt[i] - 0.02, 0.005)
        for i in range(K_KEYPOINTS)
    ]
    return FrameDetail(
        K=np.array([[572.4, 0, 320.0], [0, 573.6, 240.0], [0, 0, 1]], np.float32),
        points=points,
        probs=rng.uniform(0, 1, n).astype(np.float32),
        gt_labels=labels,
        voters=on_object[:m],
        accumulators=accumulators,
        keypoints_gt=kps_gt,
        keypoints_est=kps_gt + 0.003,
        model_points=model,
        pose_gt=(R, t),
        pose_est=(_rot_y(0.45), t + 0.002),
        pose_icp=(_rot_y(0.41), t + 0.001),
        depth=np.full((48, 64), 0.7, np.float32),
        label="scene 1 frame 0 obj 1",
    )


def write_run(path, rng, frames=3, detail=(0, 2)) -> dict[int, FrameDetail]:
    """2 epochs of curves for two networks, ``frames`` summaries, detail for ``detail``."""
    details = {i: make_detail(rng) for i in detail}
    cfg = RecordConfig(accumulator_fraction=FRACTION)
    with open_recorder(path, "run-0001", config=cfg) as rec:
        assert isinstance(rec, Recorder)
        for epoch in range(2):
            for step in range(3):
                rec.log_step(epoch * 3 + step, "seg", loss=1.0 / (1 + step), lr=1e-3)
            rec.log_epoch(epoch, "seg", loss=0.5 - 0.1 * epoch, miou=0.6, alpha=0.8, beta=0.2)
            rec.log_epoch(epoch, "reg", loss=0.9 - 0.1 * epoch, vcs=0.3)
        rec.log_frame_detail(0, details[0])  # detail before its summary ...
        for i in range(frames):
            rec.log_frame_summary(
                i, text=f"frame {i}", add_mm=10.0 * (i + 1), correct=1.0, n_voters=30 + i
            )
        for i in detail[1:]:
            rec.log_frame_detail(i, details[i])  # ... and after it
    return details


def _entities(path) -> dict[str, object]:
    return {e.entity_path: e for e in rrd_summary(path)}


def test_recording_holds_every_entity_with_rows_per_epoch_and_frame(tmp_path, rng):
    path = tmp_path / "recording.rrd"
    write_run(path, rng)
    ents = _entities(path)
    assert recording_ids(path) == ["run-0001"]
    expected_detail = [
        PATHS.camera, PATHS.depth, PATHS.points, PATHS.gt_labels, PATHS.voters,
        PATHS.keypoints_gt, PATHS.keypoints_est, PATHS.object_gt, PATHS.object_est,
        PATHS.object_icp, PATHS.box(PATHS.object_gt), PATHS.box(PATHS.object_est),
        PATHS.box(PATHS.object_icp),
        *(PATHS.accumulator_kp(i) for i in range(K_KEYPOINTS)),
        *(PATHS.accumulator_peak(i) for i in range(K_KEYPOINTS)),
    ]  # fmt: skip
    data = ("Points3D:positions", "Boxes3D:half_sizes", "Pinhole:image_from_camera",
            "DepthImage:buffer")  # fmt: skip
    for p in expected_detail:
        assert ents["/" + p].timelines == ("frame",), p
        (component,) = [c for c, _ in ents["/" + p].components if c in data]
        assert len(read_component(path, p, component, "frame")) == 2, p  # two detailed frames
    for name in ("mm/add_mm", "ratio/correct", "count/n_voters"):  # a plot per unit
        assert ents[f"/metrics/{name}"].rows == 3  # one scalar per frame
    assert ents["/log/frames"].rows == 3
    for name in ("miou", "alpha", "beta"):
        assert ents[f"/train/seg/{name}"].rows == 2  # one scalar per epoch
    assert ents["/train/reg/vcs"].rows == 2
    assert ents["/train/seg/loss"].rows == 2 + 6  # per epoch and per step
    assert ents["/train/seg/lr"].timelines == ("step",)
    points = dict(ents["/" + PATHS.points].components)
    assert points["Points3D:positions"] == "rerun.components.Position3D"
    assert points["Points3D:class_ids"] == "rerun.components.ClassId"


def test_read_back_shapes_match_what_was_logged(tmp_path, rng):
    path = tmp_path / "recording.rrd"
    details = write_run(path, rng)
    kps = read_component(path, PATHS.keypoints_est, "Points3D:positions", "frame")
    assert [t for t, _ in kps] == [0, 2]
    for t, value in kps:
        np.testing.assert_allclose(value, details[t].keypoints_est, atol=1e-6)
        assert value.shape == (K_KEYPOINTS, 3)
    for i in range(K_KEYPOINTS):
        voxels = read_component(path, PATHS.accumulator_kp(i), "Points3D:positions", "frame")
        for t, value in voxels:
            counts = np.asarray(details[t].accumulators[i].counts)
            assert value.shape == (int((counts >= FRACTION * counts.max()).sum()), 3)
        peak = read_component(path, PATHS.accumulator_peak(i), "Boxes3D:centers", "frame")
        grid = details[0].accumulators[i]
        top = np.unravel_index(np.argmax(grid.counts), grid.counts.shape)
        np.testing.assert_allclose(peak[0][1][0], grid.origin + grid.rho * np.array(top),
                                   atol=1e-6)  # fmt: skip
    for t, value in read_component(path, PATHS.object_gt, "Points3D:positions", "frame"):
        R, tr = details[t].pose_gt
        np.testing.assert_allclose(value, details[t].model_points @ R.T + tr, atol=1e-6)
    (_, n_points), *_ = read_component(path, PATHS.points, "Points3D:positions", "frame")
    assert n_points.shape == (256, 3)
    (_, voters), *_ = read_component(path, PATHS.voters, "Points3D:positions", "frame")
    assert voters.shape == (32, 3)
    epochs = read_component(path, "train/seg/miou", "Scalars:scalars", "epoch")
    assert [t for t, _ in epochs] == [0, 1]
    adds = read_component(path, "metrics/mm/add_mm", "Scalars:scalars", "frame")
    np.testing.assert_allclose([v[0] for _, v in adds], [10.0, 20.0, 30.0])


def test_frame_without_detail_clears_the_scene(tmp_path, rng):
    path = tmp_path / "recording.rrd"
    write_run(path, rng, frames=3, detail=(0, 2))
    # Frame 1 has no detail: its scene is cleared, so the viewer shows nothing stale there.
    cleared = {t for t, _ in read_component(path, PATHS.scene, "Clear:is_recursive", "frame")}
    assert 1 in cleared


def test_logged_arrays_are_copied(tmp_path, rng):
    path = tmp_path / "recording.rrd"
    detail = make_detail(rng)
    original = detail.points.copy()
    with open_recorder(path, "copy-test") as rec:
        rec.log_frame_detail(0, detail)
        detail.points[:] = 99.0  # a reused buffer, rewritten before the batcher flushes
        rec.log_frame_detail(1, detail)
    (_, first), (_, second) = read_component(path, PATHS.points, "Points3D:positions", "frame")
    np.testing.assert_allclose(first, original)
    assert np.all(second == 99.0)


def test_torch_tensors_are_accepted(tmp_path, rng):
    import torch

    path = tmp_path / "recording.rrd"
    d = make_detail(rng)
    d.points, d.probs = torch.from_numpy(d.points), torch.from_numpy(d.probs)
    d.pose_gt = tuple(torch.from_numpy(a) for a in d.pose_gt)
    with open_recorder(path, "torch") as rec:
        rec.log_frame_detail(0, d)
        rec.log_epoch(0, "seg", loss=torch.tensor(0.25))
    ((_, pts),) = read_component(path, PATHS.points, "Points3D:positions", "frame")
    np.testing.assert_allclose(pts, d.points.numpy())


def test_wrong_shape_raises_input_error_naming_the_field(tmp_path, rng):
    d = make_detail(rng)
    d.keypoints_est = np.zeros((3, 2))
    with (
        open_recorder(tmp_path / "r.rrd", "bad") as rec,
        pytest.raises(InputError, match="keypoints_est"),
    ):
        rec.log_frame_detail(0, d)


def test_file_appears_only_when_complete(tmp_path, rng):
    path = tmp_path / "recording.rrd"
    rec = open_recorder(path, "atomic")
    rec.log_frame_detail(0, make_detail(rng))
    rec._stream.flush()
    assert not path.exists()  # data so far lives in a hidden part file
    assert [p.name.startswith(".recording.rrd.") for p in tmp_path.iterdir()] == [True]
    rec.close()
    rec.close()  # idempotent
    assert [p.name for p in tmp_path.iterdir()] == ["recording.rrd"]
    assert _entities(path)["/" + PATHS.points].rows == 1


def test_exception_inside_with_still_leaves_a_readable_file(tmp_path, rng):
    path = tmp_path / "recording.rrd"
    with pytest.raises(RuntimeError), open_recorder(path, "interrupted") as rec:
        rec.log_frame_summary(0, add_mm=0.1)
        raise RuntimeError("evaluation crashed")
    assert _entities(path)["/metrics/mm/add_mm"].rows == 1


def test_keep_training_keeps_the_curves_and_replaces_the_evaluation(tmp_path, rng):
    path = tmp_path / "recording.rrd"
    write_run(path, rng)  # curves of two networks (epochs and steps) + an evaluation
    before = _entities(path)
    with open_recorder(path, "run-0001", keep_training=True) as rec:
        assert rec.kept_training
        rec.log_frame_summary(0, add_mm=20.0)  # a re-evaluation of one frame
    ents = _entities(path)
    trained = {p: e.rows for p, e in before.items() if p.startswith("/train/")}
    assert trained and {p: ents[p].rows for p in trained} == trained  # epochs and steps
    assert ents["/train/seg/loss"].timelines == ("epoch", "step")
    assert ents["/metrics/mm/add_mm"].rows == 1  # the latest evaluation only
    assert "/" + PATHS.keypoints_est not in ents  # the old evaluation's detail is gone
    assert recording_ids(path) == ["run-0001"]
    assert [p.name for p in tmp_path.iterdir()] == ["recording.rrd"]


def test_keep_training_starts_afresh_over_another_runs_recording(tmp_path, rng):
    path = tmp_path / "recording.rrd"
    write_run(path, rng)
    with open_recorder(path, "another-run", keep_training=True) as rec:
        assert not rec.kept_training
        rec.log_epoch(0, "seg", loss=1.0)
    assert recording_ids(path) == ["another-run"]
    assert _entities(path)["/train/seg/loss"].rows == 1


def test_history_adds_only_the_epochs_the_recording_lacks(tmp_path):
    path = tmp_path / "recording.rrd"
    rows = [{"epoch": e, "train_loss": 1.0 / (e + 1), "val_miou": None} for e in range(4)]
    with open_recorder(path, "resumed") as rec:
        rec.log_epoch(2, "obj_000001/ed_s", train_loss=0.33)  # trained in this process
        rec.log_epoch(3, "obj_000001/ed_s", train_loss=0.25)
        assert rec.log_history("obj_000001/ed_s", rows) == 2  # epochs 0 and 1, from history
        assert rec.log_history("obj_000001/ed_s", rows) == 0
    epochs = read_component(path, "train/obj_000001/ed_s/train_loss", "Scalars:scalars", "epoch")
    assert [t for t, _ in epochs] == [0, 1, 2, 3]
    assert "/train/obj_000001/ed_s/val_miou" not in _entities(path)  # None (NaN) is skipped
    with open_recorder(path, "resumed", keep_training=True) as rec:  # epochs read back
        assert rec.log_history("obj_000001/ed_s", rows) == 0


def test_part_files_of_dead_processes_are_removed_on_the_next_start(tmp_path):
    from rcvbench.recording import remove_stale_parts

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    stale = tmp_path / f".recording.rrd.{gone}.0123abcd.part"
    merged = tmp_path / f".recording.rrd.{gone}.4567cdef.part.merged"  # older rcvbench
    alive = tmp_path / f".recording.rrd.{os.getppid()}.89abcdef.part"  # a running process
    other = tmp_path / f".other.rrd.{gone}.0123abcd.part"  # another recording's
    for p in (stale, merged, alive, other):
        p.write_bytes(b"partial")
    assert sorted(remove_stale_parts(tmp_path / "recording.rrd")) == sorted([stale, merged])
    stale.write_bytes(b"partial")
    with open_recorder(tmp_path / "recording.rrd", "next") as rec:
        rec.log_epoch(0, "seg", loss=1.0)
    names = {p.name for p in tmp_path.iterdir()}
    assert names == {"recording.rrd", alive.name, other.name}


def test_two_recorders_in_one_process_keep_their_own_streams(tmp_path):
    a = open_recorder(tmp_path / "a" / "recording.rrd", "run-a")
    b = open_recorder(tmp_path / "b" / "recording.rrd", "run-b")
    with a, b:
        a.log_epoch(0, "seg", loss=1.0)
        b.log_frame_summary(0, add_mm=0.5)
        a.log_epoch(1, "seg", loss=0.5)
    assert recording_ids(tmp_path / "a" / "recording.rrd") == ["run-a"]
    assert set(_entities(tmp_path / "a" / "recording.rrd")) >= {"/train/seg/loss"}
    assert "/metrics/mm/add_mm" not in _entities(tmp_path / "a" / "recording.rrd")
    assert _entities(tmp_path / "b" / "recording.rrd")["/metrics/mm/add_mm"].rows == 1


def test_without_append_a_new_recording_replaces_the_old(tmp_path):
    path = tmp_path / "recording.rrd"
    for run in ("a", "b"):
        with open_recorder(path, run) as rec:
            rec.log_epoch(0, "seg", loss=1.0)
    assert recording_ids(path) == ["b"]
    assert _entities(path)["/train/seg/loss"].rows == 1


def test_select_detail_frames_takes_first_and_worst():
    adds = [0.01, 0.5, 0.02, 0.3, float("nan"), 0.03, 0.3]
    assert select_detail_frames(adds, first=2, worst=2) == {0, 1, 3, 4}  # after the first: NaN, 0.3
    assert select_detail_frames(adds, first=0, worst=3) == {1, 3, 4}  # tie 0.3: lower index
    assert select_detail_frames({10: 0.1, 11: 0.9, 12: 0.2}, first=1, worst=1) == {10, 11}
    assert select_detail_frames([], first=10, worst=5) == set()
    assert select_detail_frames([0.1, None, 0.2], first=0, worst=1) == {1}  # None: no pose
    assert open_recorder(None, "x").select_detail_frames(adds) == set()


def test_select_detail_frames_takes_the_best_by_their_score_after_the_first():
    adds = [0.01, 0.5, 0.02, 0.3, float("nan"), 0.03, 0.3]
    assert select_detail_frames(adds, first=1, worst=0, best=2) == {0, 2, 5}  # 0.01 is first
    scores = [0.9, 0.9, 0.9, 0.001, None, 0.9, 0.002]  # e.g. ADD(S) after ICP
    assert select_detail_frames(adds, first=0, worst=1, best=2, scores=scores) == {3, 4, 6}
    assert select_detail_frames([None, None], first=0, worst=0, best=1) == {0}  # only NaN left


def test_recording_off_returns_null_recorder_and_never_imports_rerun():
    code = (
        "import sys\n"
        "from rcvbench.recording import open_recorder, FrameDetail\n"
        "r = open_recorder(None, 'x', enabled=False)\n"
        "with r:\n"
        "    r.log_epoch(0, 'seg', loss=1.0); r.log_step(0, 'seg', loss=1.0)\n"
        "    r.log_frame_summary(0, add_mm=0.1); r.log_frame_detail(0, None)\n"
        "r.close()\n"
        "import rcvbench.cli\n"
        "assert 'rerun' not in sys.modules, sorted(m for m in sys.modules if 'rerun' in m)\n"
        "print(type(r).__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "NullRecorder"


def test_both_recorders_are_what_the_stages_call(tmp_path):
    from rcvbench.devicecheck import StepTimer
    from rcvbench.recording import RunRecorder, TrainingRecorder

    with open_recorder(tmp_path / "r.rrd", "x") as on:
        assert isinstance(on, RunRecorder) and on.enabled
    off = open_recorder(None, "x")
    assert isinstance(off, RunRecorder) and not off.enabled
    assert isinstance(StepTimer(), TrainingRecorder) and not isinstance(object(), TrainingRecorder)


def test_open_recorder_is_off_by_config_or_missing_path(tmp_path):
    assert isinstance(open_recorder(None, "x"), NullRecorder)
    off = RecordConfig(enabled=False)
    assert isinstance(open_recorder(tmp_path / "r.rrd", "x", config=off), NullRecorder)
    assert not (tmp_path / "r.rrd").exists()


def test_rrd_summary_cli_prints_entities_and_rows(tmp_path, rng, capsys):
    from rcvbench.cli import main

    write_run(tmp_path / "recording.rrd", rng)
    assert main(["rrd-summary", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "recording run-0001" in out
    line = next(x for x in out.splitlines() if x.split()[0] == "/" + PATHS.keypoints_est)
    assert "rows=2" in line and "Points3D:positions (Position3D)" in line
    assert any(x.split()[0] == "/metrics/mm/add_mm" and "rows=3" in x for x in out.splitlines())
    assert main(["rrd-summary", str(tmp_path / "missing.rrd")]) == 2
    assert "no such recording" in capsys.readouterr().err


def test_unreadable_file_is_a_recording_error(tmp_path):
    bad = tmp_path / "recording.rrd"
    bad.write_bytes(b"not an rrd file")
    with pytest.raises(RecordingError, match="recording.rrd"):
        rrd_summary(bad)


def test_view_refuses_without_a_display(tmp_path, rng, monkeypatch):
    from rcvbench import recording

    write_run(tmp_path / "recording.rrd", rng)
    cmd = recording.viewer_command(tmp_path, web=True)
    assert cmd[1] == str(tmp_path / "recording.rrd") and cmd[-1] == "--web-viewer"
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if sys.platform.startswith("linux"):
        with pytest.raises(RecordingError, match="no display"):
            recording.view(tmp_path)


def _png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    return struct.unpack(">II", data[16:24])


def require_vulkan() -> None:
    """Skip (saying why) where no Vulkan driver is installed, e.g. a fresh machine without
    Mesa; with RCVBENCH_REQUIRE_VULKAN=1 (set by .ci/run, which installs Mesa) fail instead,
    so CI never skips the snapshot silently."""
    from rcvbench.recording import vulkan_missing

    missing = vulkan_missing()
    if missing is None:
        return
    if os.environ.get("RCVBENCH_REQUIRE_VULKAN") == "1":
        pytest.fail(f"RCVBENCH_REQUIRE_VULKAN=1 but {missing}")
    pytest.skip(f"the headless snapshot needs Vulkan: {missing}")


@pytest.mark.slow
def test_snapshot_renders_the_frame_headless(tmp_path, rng):
    """Needs a Vulkan driver; on a CPU-only Debian machine: apt install mesa-vulkan-drivers."""
    from rcvbench.cli import main

    require_vulkan()
    write_run(tmp_path / "recording.rrd", rng)
    out = tmp_path / "shots" / "frame2.png"
    assert main(["snapshot", str(tmp_path), "--frame", "2", "--out", str(out),
                 "--size", "640x360"]) == 0  # fmt: skip
    width, height = _png_size(out.read_bytes())
    assert width >= 640 and height >= 360 and out.stat().st_size > 10_000
    with pytest.raises(RecordingError, match="is not recorded"):
        from rcvbench.recording import snapshot

        snapshot(tmp_path, 7, tmp_path / "x.png", width=320, height=180)


def _icd(folder, library: str):
    folder.mkdir(parents=True, exist_ok=True)
    manifest = folder / "test_icd.json"
    icd = {"library_path": library, "api_version": "1.3"}
    manifest.write_text(json.dumps({"file_format_version": "1.0.0", "ICD": icd}))
    return manifest


def test_vulkan_drivers_are_the_manifests_whose_library_exists(tmp_path, monkeypatch):
    from rcvbench.recording import vulkan_drivers

    library = tmp_path / "libvulkan_test.so"
    library.write_bytes(b"")
    good = _icd(tmp_path / "good", str(library))
    _icd(tmp_path / "broken", str(tmp_path / "gone.so"))
    monkeypatch.setenv("VK_ICD_FILENAMES", f"{tmp_path / 'good'}:{tmp_path / 'broken'}")
    assert vulkan_drivers() == [good]
    monkeypatch.setenv("VK_ICD_FILENAMES", "/nonexistent")
    assert vulkan_drivers() == []
    monkeypatch.delenv("VK_ICD_FILENAMES")
    monkeypatch.delenv("VK_DRIVER_FILES", raising=False)
    for var in ("XDG_CONFIG_DIRS", "XDG_DATA_DIRS"):
        monkeypatch.setenv(var, str(tmp_path / "nowhere"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "share"))
    _icd(tmp_path / "share" / "vulkan" / "icd.d", str(library))  # the loader's search path
    assert str(tmp_path / "share") in str(vulkan_drivers())


def test_the_snapshot_test_skips_without_vulkan_unless_ci_requires_it(monkeypatch):
    monkeypatch.setenv("VK_ICD_FILENAMES", "/nonexistent")  # Mesa absent, as on a fresh machine
    monkeypatch.delenv("RCVBENCH_REQUIRE_VULKAN", raising=False)
    with pytest.raises(pytest.skip.Exception, match="no Vulkan (driver|loader).*mesa-vulkan"):
        require_vulkan()
    monkeypatch.setenv("RCVBENCH_REQUIRE_VULKAN", "1")  # .ci/run installs Mesa: never skip
    with pytest.raises(pytest.fail.Exception, match="RCVBENCH_REQUIRE_VULKAN=1 but no Vulkan"):
        require_vulkan()


def test_snapshot_onto_a_directory_is_one_line_naming_it(tmp_path, rng, capsys):
    from rcvbench.cli import main

    write_run(tmp_path / "recording.rrd", rng)
    shots = tmp_path / "shots"
    shots.mkdir()
    assert main(["snapshot", str(tmp_path), "--frame", "2", "--out", str(shots)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line == (
        f"rcvbench snapshot: error: {shots}: is a directory (expected the PNG file to write, "
        f"e.g. {shots / 'frame_2.png'})"
    )
    assert not list(shots.iterdir())


def test_the_viewer_listens_on_this_machine_unless_asked(tmp_path, rng):
    from rcvbench import recording

    write_run(tmp_path / "recording.rrd", rng)
    for web in (False, True):
        cmd = recording.viewer_command(tmp_path, web=web)
        assert cmd[cmd.index("--bind") + 1] == "127.0.0.1"
    cmd = recording.viewer_command(tmp_path, web=True, host="0.0.0.0")
    assert cmd[cmd.index("--bind") + 1] == "0.0.0.0"
    from rcvbench.cli import build_parser

    assert build_parser().parse_args(["view", str(tmp_path), "--web"]).host == "127.0.0.1"


def test_the_recording_says_what_its_colours_mean(tmp_path, rng):
    from rcvbench.recording import COLOR_NAMES, legend_markdown

    path = tmp_path / "recording.rrd"
    write_run(path, rng)
    legend = _entities(path)["/" + PATHS.legend]
    assert legend.static and ("TextDocument:text", "rerun.components.Text") in legend.components
    ((_, text),) = read_component(path, PATHS.legend, "TextDocument:text")
    assert str(text[0] if text.ndim else text) == legend_markdown()
    for name in ("voters", "accumulator", "keypoints", "GT", "estimate", "ICP"):
        assert name in legend_markdown()
    assert all(re.search(rf"\b{c}\b", legend_markdown()) for c in COLOR_NAMES.values())


def test_per_frame_metrics_of_each_unit_get_their_own_plot():
    from rcvbench.recording import METRIC_UNITS, metric_unit

    assert {n: metric_unit(n) for n in ("add_mm", "kp_err_mm", "miou", "correct", "n_voters",
                                        "t_total_s")} == {  # fmt: skip
        "add_mm": "mm", "kp_err_mm": "mm", "miou": "ratio", "correct": "ratio",
        "n_voters": "count", "t_total_s": "seconds"}  # fmt: skip
    assert PATHS.metric("add_mm") == "metrics/mm/add_mm"
    assert set(METRIC_UNITS) == {"mm", "ratio", "count", "seconds"}
