"""Cost of recording: per detailed frame, per summary frame, and bytes per detailed frame.

Sizes as at evaluation: N = 4096 scene points, M = 256 voters, K = 3 accumulators of 64^3
voxels, a 640x480 depth image, 2048 model points under three poses.
"""

from __future__ import annotations

import time

import numpy as np

from rcvbench.recording import AccumulatorGrid, FrameDetail, open_recorder

N_POINTS, N_VOTERS, N_KEYPOINTS, GRID = 4096, 256, 3, 64


def _detail(rng: np.random.Generator) -> FrameDetail:
    points = np.c_[rng.uniform(-0.3, 0.3, (N_POINTS, 2)), rng.uniform(0.5, 0.9, N_POINTS)]
    kps = rng.uniform(-0.1, 0.1, (N_KEYPOINTS, 3)) + [0, 0, 0.7]
    rho = 0.005
    ijk = np.stack(np.meshgrid(*[np.arange(GRID)] * 3, indexing="ij"), -1)
    accumulators = []
    for kp in kps:
        origin = kp - rho * GRID / 2
        d = np.linalg.norm(origin + rho * ijk - kp, axis=-1)
        counts = N_VOTERS * np.exp(-((d / 0.03) ** 2)) + rng.poisson(2.0, d.shape)
        accumulators.append(AccumulatorGrid(counts.astype(np.int32), origin, rho))
    depth = 0.7 + rng.normal(0, 0.002, (480, 640))  # noisy plane: compresses like a sensor
    return FrameDetail(
        K=np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]]),
        points=points.astype(np.float32),
        probs=rng.uniform(0, 1, N_POINTS).astype(np.float32),
        gt_labels=rng.integers(0, 2, N_POINTS),
        voters=points[:N_VOTERS].astype(np.float32),
        accumulators=accumulators,
        keypoints_gt=kps,
        keypoints_est=kps + 0.002,
        model_points=rng.uniform(-0.05, 0.05, (2048, 3)),
        pose_gt=(np.eye(3), np.array([0, 0, 0.7])),
        pose_est=(np.eye(3), np.array([0.003, 0, 0.7])),
        pose_icp=(np.eye(3), np.array([0.001, 0, 0.7])),
        depth=depth.astype(np.float32),
        label="scene 1 frame 0 obj 1",
    )


SUMMARY = dict(add=0.012, adds=0.009, add_pass=1.0, t_seg=0.02, t_vote=0.05, t_pose=0.001)


def _recording_bytes(path, n_detail: int, detail: FrameDetail) -> tuple[int, float]:
    """File size and wall time (logging + encoding + writing) of n_detail detailed frames."""
    t0 = time.perf_counter()
    with open_recorder(path, "bench") as rec:
        for i in range(n_detail):
            rec.log_frame_summary(i, **SUMMARY)
            rec.log_frame_detail(i, detail)
    return path.stat().st_size, time.perf_counter() - t0


def test_bench_detail_frame(benchmark, tmp_path):
    detail = _detail(np.random.default_rng(0))
    frame = iter(range(10**6))
    with open_recorder(tmp_path / "recording.rrd", "bench") as rec:
        benchmark.pedantic(lambda: rec.log_frame_detail(next(frame), detail), rounds=20,
                           warmup_rounds=2)  # fmt: skip
    empty, _ = _recording_bytes(tmp_path / "empty.rrd", 0, detail)
    ten, wall = _recording_bytes(tmp_path / "ten.rrd", 10, detail)
    per_frame = (ten - empty) / 10
    benchmark.extra_info["bytes_per_detail_frame"] = int(per_frame)
    benchmark.extra_info["wall_s_per_detail_frame_incl_write"] = wall / 10
    print(f"\nbytes per detailed frame: {per_frame / 1e6:.3f} MB; "
          f"wall incl. encoding and write: {wall / 10 * 1e3:.1f} ms/frame")  # fmt: skip
    assert per_frame > 0


def test_bench_summary_frame(benchmark, tmp_path):
    frame = iter(range(10**7))
    with open_recorder(tmp_path / "recording.rrd", "bench") as rec:
        benchmark(lambda: rec.log_frame_summary(next(frame), text="scene 1 frame 0", **SUMMARY))
    benchmark.extra_info["scalars_per_frame"] = len(SUMMARY)


def test_bench_recording_off(benchmark):
    detail = _detail(np.random.default_rng(0))
    rec = open_recorder(None, "off")

    def both():
        rec.log_frame_summary(0, **SUMMARY)
        rec.log_frame_detail(0, detail)

    benchmark(both)
