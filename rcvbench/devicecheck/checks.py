"""Phase 1, CUDA against CPU: each op, voting, the losses and the six backends on the same
inputs and weights (:data:`CHECKS`), then the repository's own CUDA tests (``pytest -k
cuda`` on :data:`PYTEST_FILES`)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch

from rcvbench.config import BACKENDS
from rcvbench.devicecheck.device import NoTF32, free_memory
from rcvbench.devicecheck.settings import GPU, Deadline, Mode

PYTEST_FILES = ("tests/test_voting.py",)  # test files whose CUDA tests import without open3d


@dataclass
class Check:
    """One comparison of the target device against the CPU."""

    name: str
    passed: bool
    detail: str
    error: float | None = None  # the largest disagreement (its unit is in ``detail``)
    seconds: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "passed": self.passed,
            "detail": self.detail,
            "error": self.error,
            "seconds": self.seconds,
        }


def compare_close(
    name: str, got: torch.Tensor, want: torch.Tensor, rtol: float, atol: float, frac: float = 1.0
) -> Check:
    """``got`` (any device) against the CPU's ``want``: elementwise |got - want| <= atol +
    rtol * max|want|, for at least ``frac`` of the elements (1.0: all of them)."""
    got, want = got.detach().cpu().double(), want.detach().cpu().double()
    if got.shape != want.shape:
        return Check(name, False, f"shape {tuple(got.shape)} vs CPU {tuple(want.shape)}", math.inf)
    if got.numel() == 0:
        return Check(name, True, "empty on both", 0.0)
    both_nan = torch.isnan(got) & torch.isnan(want)
    diff = torch.where(both_nan, torch.zeros_like(got), (got - want).abs())
    diff = torch.nan_to_num(diff, nan=math.inf)
    finite = want[torch.isfinite(want)].abs()
    tol = atol + rtol * (float(finite.max()) if finite.numel() else 0.0)
    within = float((diff <= tol).double().mean())
    err = float(diff.max())
    ok = within >= frac
    return Check(
        name,
        ok,
        f"max abs diff {err:.3g} (tol {tol:.3g}), {100 * within:.3f} % within"
        + ("" if frac >= 1.0 else f" (need {100 * frac:g} %)"),
        err,
    )


def compare_equal(name: str, got: torch.Tensor, want: torch.Tensor, frac: float = 1.0) -> Check:
    """Integer results (indices, counts): equal in at least ``frac`` of the elements."""
    got, want = got.detach().cpu(), want.detach().cpu()
    if got.shape != want.shape:
        return Check(name, False, f"shape {tuple(got.shape)} vs CPU {tuple(want.shape)}", math.inf)
    same = float((got == want).double().mean()) if got.numel() else 1.0
    return Check(
        name,
        same >= frac,
        f"{100 * same:.3f} % equal" + ("" if frac >= 1.0 else f" (need {100 * frac:g} %)"),
        1.0 - same,
    )


def _merge(name: str, parts: list[Check]) -> Check:
    """One check of several parts: passed if all passed, detail of each."""
    return Check(
        name,
        all(p.passed for p in parts),
        "; ".join(f"{p.name}: {p.detail}" for p in parts),
        max((p.error for p in parts if p.error is not None), default=None),
    )


def _cloud(b: int, n: int, seed: int) -> torch.Tensor:
    """Points in a 20 cm cube 1 m away (an object in a depth frame), (B, N, 3)."""
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, n, 3, generator=g) * 0.2 + torch.tensor([0.0, 0.0, 1.0])


def check_fps(dev: torch.device, n: int) -> Check:
    from rcvbench.ops import fps

    xyz = _cloud(2, n, 1)
    return compare_equal("fps", fps(xyz.to(dev), n // 4), fps(xyz, n // 4))


def check_knn(dev: torch.device, n: int) -> Check:
    from rcvbench.ops import knn

    ref, query = _cloud(2, n, 2), _cloud(2, n // 4, 3)
    d_dev, i_dev = knn(query.to(dev), ref.to(dev), 16)
    d_cpu, i_cpu = knn(query, ref, 16)
    return _merge(
        "knn",
        [
            compare_equal("idx", i_dev, i_cpu, frac=0.999),
            compare_close("dist2", d_dev, d_cpu, rtol=1e-5, atol=1e-9),
        ],
    )


def check_ball_query(dev: torch.device, n: int) -> Check:
    from rcvbench.ops import ball_query

    ref, query = _cloud(2, n, 4), _cloud(2, n // 4, 5)
    got = ball_query(query.to(dev), ref.to(dev), 0.02, 32)
    return compare_equal("ball_query", got, ball_query(query, ref, 0.02, 32), frac=0.999)


def check_group_interpolate(dev: torch.device, n: int) -> Check:
    from rcvbench.ops import group, interpolate, knn

    xyz, coarse = _cloud(2, n, 6), _cloud(2, n // 4, 7)
    feats = torch.randn(2, n // 4, 8, generator=torch.Generator().manual_seed(8))
    _, idx = knn(coarse, xyz, 8)
    f_all = torch.randn(2, n, 4, generator=torch.Generator().manual_seed(9))
    rel_cpu, grp_cpu = group(xyz, f_all, idx[..., 0], idx)
    rel_dev, grp_dev = group(xyz.to(dev), f_all.to(dev), idx[..., 0].to(dev), idx.to(dev))
    return _merge(
        "group+interpolate",
        [
            compare_close("group xyz", rel_dev, rel_cpu, rtol=0, atol=0),
            compare_close("group features", grp_dev, grp_cpu, rtol=0, atol=0),
            compare_close(
                "interpolate",
                interpolate(xyz.to(dev), coarse.to(dev), feats.to(dev)),
                interpolate(xyz, coarse, feats),
                rtol=1e-5,
                atol=1e-7,
            ),
        ],
    )


def check_normals_ppf_fpfh(dev: torch.device, n: int) -> Check:
    from rcvbench.ops import estimate_normals, fpfh, ppf

    xyz = _cloud(1, n, 10)
    n_cpu = estimate_normals(xyz, k=16, impl="kdtree")
    n_dev = estimate_normals(xyz.to(dev), k=16)
    # Normals agree up to round-off where the neighbourhood's smallest eigenvalue is
    # separated; compare |cos| of the angle between them (1 = same line, orientation rule
    # identical on both sides).
    cos = (n_dev.cpu() * n_cpu).sum(-1).abs()
    parts = [compare_close("normals |cos|", cos, torch.ones_like(cos), 0, 1e-4, frac=0.999)]
    p2 = xyz.roll(1, dims=1)
    n2 = n_cpu.roll(1, dims=1)
    parts.append(
        compare_close(
            "ppf",
            ppf(xyz.to(dev), n_cpu.to(dev), p2.to(dev), n2.to(dev)),
            ppf(xyz, n_cpu, p2, n2),
            rtol=1e-5,
            atol=1e-5,
        )
    )
    parts.append(
        compare_close(
            "fpfh",
            fpfh(xyz.to(dev), n_cpu.to(dev), 0.03, 32),
            fpfh(xyz, n_cpu, 0.03, 32, impl="kdtree"),
            rtol=1e-4,
            atol=1e-3,
            frac=0.999,
        )
    )
    return _merge("normals+ppf+fpfh", parts)


def check_mesh(dev: torch.device, n: int) -> Check:
    from rcvbench.ops import face_adjacency, faces_to_points, triangulate_delaunay

    uv = _cloud(1, n, 11)[0, :, :2]
    faces_cpu = triangulate_delaunay(uv)
    faces_dev = triangulate_delaunay(uv.to(dev))
    feats = torch.randn(len(faces_cpu), 6, generator=torch.Generator().manual_seed(12))
    return _merge(
        "mesh",
        [
            compare_equal("delaunay faces", faces_dev, faces_cpu),
            compare_equal("adjacency", face_adjacency(faces_dev), face_adjacency(faces_cpu)),
            compare_close(
                "faces_to_points",
                faces_to_points(feats.to(dev), faces_dev, n),
                faces_to_points(feats, faces_cpu, n),
                rtol=1e-6,
                atol=1e-7,
            ),
        ],
    )


def _voting_case(m: int, seed: int, noise: float = 0.003):
    """Voters on a 3 cm sphere, radii to 3 keypoints 6-10 cm away, metres, noisy."""
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(m, 3, generator=g)
    voters = torch.tensor([0.0, 0.0, 0.8]) + 0.03 * d / d.norm(dim=1, keepdim=True)
    kps = torch.tensor([0.0, 0.0, 0.8]) + torch.tensor(
        [[0.06, 0.01, -0.02], [-0.02, 0.08, 0.0], [0.0, -0.03, 0.1]]
    )
    radii = torch.cdist(voters, kps) + noise * torch.randn(m, 3, generator=g)
    return voters, radii.clamp_min(0)


def check_voting(dev: torch.device, n: int) -> Check:
    from rcvbench import voting

    voters, radii = _voting_case(max(64, n // 4), 13)
    cpu = voting.vote(voters, radii, 0.005)
    got = voting.vote(voters.to(dev), radii.to(dev), 0.005)
    return _merge(
        "voting",
        [
            compare_equal("counts", got.counts, cpu.counts),
            compare_equal("peaks", got.peaks, cpu.peaks),
            compare_close("keypoints", got.keypoints, cpu.keypoints, rtol=0, atol=1e-6),
        ],
    )


def check_losses(dev: torch.device, n: int) -> Check:
    from rcvbench import losses

    g = torch.Generator().manual_seed(14)
    logits = torch.randn(2, n, generator=g)
    labels = (torch.rand(2, n, generator=g) < 0.2).float()
    valid = torch.rand(2, n, generator=g) < 0.9
    pred = torch.rand(2, n // 4, 3, generator=g)
    target = torch.rand(2, n // 4, 3, generator=g)
    fg_valid = torch.rand(2, n // 4, generator=g) < 0.9
    parts = []
    for fname, fn, x, args in (
        ("bce", losses.bce, logits, (labels, valid)),
        ("seg_smooth_l1", losses.seg_smooth_l1, logits, (labels, valid)),
        ("residual", losses.residual_loss, pred, (target, fg_valid)),
        ("radial_pair", losses.radial_pair_loss, pred, (target, fg_valid)),
    ):
        values, grads = [], []
        for d in (torch.device("cpu"), dev):
            xd = x.to(d).requires_grad_(True)
            value = fn(xd, *(a.to(d) for a in args))
            value.backward()
            values.append(value.detach())
            grads.append(xd.grad)
        parts.append(compare_close(f"{fname} value", values[1], values[0], 1e-5, 1e-8))
        parts.append(compare_close(f"{fname} grad", grads[1], grads[0], 1e-5, 1e-10))
    return _merge("losses", parts)


def check_backend(name: str, width: str) -> Callable[[torch.device, int], Check]:
    """The backend ``name`` on the device against the CPU: the same weights (eval mode: no
    dropout, BatchNorm's running statistics), output and every parameter's gradient."""

    def run(dev: torch.device, n: int) -> Check:
        from rcvbench.backends import build_backend

        torch.manual_seed(15)
        net = build_backend(name, 0, 4, width).eval()
        net_dev = build_backend(name, 0, 4, width).eval()
        net_dev.load_state_dict(net.state_dict())
        net_dev.to(dev)
        g = torch.Generator().manual_seed(16)
        xyz = torch.rand(2, n, 3, generator=g) * 2 - 1
        w = torch.randn(2, n, 4, generator=g)
        out_cpu, out_dev = net(xyz), net_dev(xyz.to(dev))
        (out_cpu * w).sum().backward()
        (out_dev * w.to(dev)).sum().backward()
        parts = [compare_close("output", out_dev, out_cpu, 1e-3, 1e-6, frac=0.999)]
        worst = None
        for (pname, p_cpu), p_dev in zip(net.named_parameters(), net_dev.parameters()):
            if p_cpu.grad is None:
                continue
            c = compare_close(pname, p_dev.grad, p_cpu.grad, 1e-3, 1e-7, frac=0.999)
            if worst is None or (not c.passed, c.error) > (not worst.passed, worst.error):
                worst = c
        if worst is not None:
            parts.append(replace(worst, name=f"worst gradient ({worst.name})"))
        return _merge(f"backend {name}", parts)

    return run


def checks_for(mode: Mode) -> dict[str, Callable[[torch.device, int], Check]]:
    """Every comparison, by name: ops, voting, losses, then the six backends."""
    checks = {
        "fps": check_fps,
        "knn": check_knn,
        "ball_query": check_ball_query,
        "group_interpolate": check_group_interpolate,
        "normals_ppf_fpfh": check_normals_ppf_fpfh,
        "mesh": check_mesh,
        "voting": check_voting,
        "losses": check_losses,
    }
    for b in BACKENDS:
        checks[f"backend_{b}"] = check_backend(b, mode.check_width)
    return checks


CHECKS = checks_for(GPU)


def run_checks(device: torch.device, mode: Mode, deadline: Deadline, log) -> list[dict]:
    """Every comparison on ``device`` (the CPU in a dry run: the code runs, nothing is
    compared that could differ). A check that raises counts as failed."""
    rows = []
    with NoTF32():
        for name, fn in checks_for(mode).items():
            t0 = time.perf_counter()
            try:
                c = fn(device, mode.check_points)
            except Exception as e:  # a crash on the device is the finding: record, go on
                c = Check(name, False, f"raised {type(e).__name__}: {e}")
            c.name, c.seconds = name, time.perf_counter() - t0
            log(f"  check {name}: {'ok' if c.passed else 'FAILED'} ({c.seconds:.1f} s) {c.detail}")
            rows.append(c.as_dict())
            free_memory(device)
    return rows


def run_pytest(files: tuple[str, ...] = PYTEST_FILES, timeout_s: float = 180) -> dict[str, Any]:
    """``pytest -q -k cuda`` on ``files`` in a subprocess; counts from its summary line."""
    root = Path(__file__).resolve().parents[2]  # the repository (rcvbench/devicecheck/..)
    paths = [str(root / f) for f in files if (root / f).exists()]
    if not paths:
        return {"status": "skipped", "detail": f"none of {', '.join(files)} found under {root}"}
    cmd = [sys.executable, "-m", "pytest", "-q", "-rs", "-k", "cuda", "-p", "no:cacheprovider"]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]),
    }
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(
            cmd + paths, cwd=root, env=env, capture_output=True, text=True, timeout=timeout_s
        )
    except subprocess.TimeoutExpired:
        return {"status": "failed", "detail": f"timed out after {timeout_s:.0f} s", "rc": None}
    out = (proc.stdout + proc.stderr).strip().splitlines()
    counts = {}
    for word in ("passed", "failed", "skipped", "error", "errors", "deselected"):
        for line in out[-3:]:
            for chunk in line.replace(",", " ,").split(","):
                bits = chunk.split()
                if len(bits) >= 2 and bits[1] == word and bits[0].isdigit():
                    counts[word.rstrip("s") if word == "errors" else word] = int(bits[0])
    ok = proc.returncode in (0, 5) and not counts.get("failed") and not counts.get("error")
    return {
        "status": "passed" if ok else "failed",
        "rc": proc.returncode,
        "files": list(files),
        "counts": counts,
        "seconds": time.perf_counter() - t0,
        "tail": "\n".join(out[-15:]),
    }
