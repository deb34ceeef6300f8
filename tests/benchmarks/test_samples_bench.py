"""Preprocessing one sample at the paper's sizes: N = 2^15 points, M = 1024 voters, K = 3,
from a 640x480 LINEMOD-camera depth map (a sphere of 10 cm radius before a tilted plane)."""

from __future__ import annotations

import numpy as np
import pytest

from rcvbench.data.cloud import backproject
from rcvbench.data.samples import build_sample, sample_generator
from rcvbench.data.types import Frame, Instance

K_LM = np.array(
    [[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]], np.float32
)
CENTRE, RADIUS = np.array([0.02, -0.01, 0.8]), 0.1


@pytest.fixture(scope="module")
def frame_and_mask():
    v, u = np.mgrid[0:480, 0:640]
    rays = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3) @ np.linalg.inv(K_LM).T
    plane = 1.2 + 0.3 * rays[:, 1]  # depth of a plane tilted about the x axis
    b = rays @ CENTRE
    a = (rays**2).sum(1)
    disc = b**2 - a * (CENTRE @ CENTRE - RADIUS**2)
    hit = disc > 0
    sphere = np.where(hit, (b - np.sqrt(np.where(hit, disc, 0))) / a, np.inf)
    depth = np.minimum(plane, sphere).reshape(480, 640).astype(np.float32)
    mask = (sphere < plane).reshape(480, 640)
    depth[::9, ::11] = 0.0  # dropouts
    mask &= depth > 0
    inst = Instance(
        obj_id=1,
        gt_index=0,
        R=np.eye(3, dtype=np.float32),
        t=CENTRE.astype(np.float32),
        visib_fract=1.0,
        px_count_visib=int(mask.sum()),
        bbox_visib=(0, 0, 640, 480),
        mask_path="",
    )
    return Frame("test", 1, 0, depth, K_LM, (inst,)), mask


def test_bench_build_sample_paper_sizes(benchmark, frame_and_mask):
    frame, mask = frame_and_mask
    kp = np.array([[0.2, 0.2, 0.2], [-0.2, -0.2, 0.2], [0.2, -0.2, -0.2]], np.float32)

    def run():
        gen = sample_generator(0, "test", 1, 0, 1)
        return build_sample(frame, frame.instances[0], mask, mask, kp, 2**15, 1024, gen)

    s = benchmark(run)
    assert s["points"].shape == (2**15, 3) and s["fg_valid"].all()


def test_bench_backproject_640x480(benchmark, frame_and_mask):
    frame, _ = frame_and_mask
    points, _ = benchmark(backproject, frame.depth, frame.K)
    assert len(points) == int((frame.depth > 0).sum())


@pytest.mark.parametrize("n_points,n_voters", [(4096, 128), (2**15, 1024)])
@pytest.mark.parametrize("fmt", ["samplefile", "npz"])
def test_bench_cached_sample_read(benchmark, frame_and_mask, tmp_path, fmt, n_points, n_voters):
    """Reading one cached sample (what every training draw costs once the cache holds it):
    the cache's flat file against the ``np.savez`` file it replaced, at the easy preset's and
    the paper's sizes."""
    import io

    from rcvbench.data import samplefile

    benchmark.group = f"cached sample read, N={n_points}, M={n_voters}"
    frame, mask = frame_and_mask
    kp = np.array([[0.2, 0.2, 0.2], [-0.2, -0.2, 0.2], [0.2, -0.2, -0.2]], np.float32)
    gen = sample_generator(0, "test", 1, 0, 1)
    sample = build_sample(frame, frame.instances[0], mask, mask, kp, n_points, n_voters, gen)
    path = tmp_path / "sample"
    if fmt == "samplefile":
        samplefile.write(path, "key", sample)
        read = lambda: samplefile.read(path, "key")  # noqa: E731
    else:
        buf = io.BytesIO()
        np.savez(buf, cache_key=np.array("key"), **sample)
        path.write_bytes(buf.getvalue())

        def read():
            with np.load(path, allow_pickle=False) as f:
                return {k: f[k] for k in sample}

    got = benchmark(read)
    assert all(np.array_equal(got[k], sample[k]) for k in sample)
