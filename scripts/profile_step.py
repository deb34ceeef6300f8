"""Profile one ED_S training step per backend: where the time goes (docs/profile.md).

    PYTHONPATH=<checkout> OMP_WAIT_POLICY=PASSIVE python scripts/profile_step.py --threads 1 2 \
        [--backends pointnet2 lppf] [--no-cache] [--no-compiled] [--as-written] [--steps 6] \
        [--table 20] [--n-points 4096] [--precision bfloat16] [--no-onednn]

Inputs are real samples of the synthetic dataset (the ``ci`` scenes at the CPU presets'
N = 2048), batch 8, each step a new batch of the pool (re-collated as every epoch is), after
one pass over the pool (what the first epoch leaves in the coordinate cache). Per backend and
thread count it prints the median step time (wall and process CPU), its forward / backward /
optimizer split, and inside the forward the time of the coordinate-only ops (FPS, kNN, ball
query, normals, FPFH, triangulation: what ``rcvbench.ops.cache`` memoises), of the gathers,
and of the rest (the dense layers). ``--table N`` adds torch.profiler's top N operators.
``--precision bfloat16`` runs the forward as ``model.seg_precision = "bfloat16"`` does
(``rcvbench.models.run_network``; a checkout from before it has no such option).
"""

from __future__ import annotations

import argparse
import collections
import functools
import importlib
import statistics
import tempfile
import time
from pathlib import Path

import torch
import torch.nn.functional as F

from rcvbench.backends import REGISTRY, build_backend
from rcvbench.config import preset
from rcvbench.errors import ConfigError

try:
    from rcvbench.ops import cache
except ImportError:  # a checkout from before the cache (PYTHONPATH=<it> profiles it)
    cache = None

try:
    from rcvbench.models import run_network
except ImportError:  # a checkout from before model.seg_precision: float32 only

    def run_network(net, points, precision="float32"):
        if precision != "float32":
            raise SystemExit("--precision needs a checkout with rcvbench.models.run_network")
        return net(points, None)


COORDINATE_OPS = (
    "fps",
    "knn",
    "ball_query",
    "estimate_normals",
    "fpfh",
    "triangulate_delaunay",
    "face_adjacency",
    "canonical_order",
    "build_hierarchy",
    "point_normals",
    "_farthest_from_centroid_fps",
)
FEATURE_OPS = ("gather", "interpolate", "knn_features", "rows")  # interpolate: its kNN + gathers


def load_samples(n_points: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(S, N, 3) normalised scene points and (S, N) labels of every training sample."""
    from rcvbench.data import synth
    from rcvbench.data.bop import BopDataset
    from rcvbench.data.samples import ObjectSamples, collate

    root = Path(tempfile.mkdtemp(prefix="profile_step_")) / "dataset"
    synth.generate(root, preset("ci").synth, seed=0, progress=False)
    dataset = BopDataset(root)
    try:  # N is set below: the CPU presets at the given n_points
        cfg = preset("medium").data
    except ConfigError:  # a checkout from before the levels: its smoke preset, the same M, K
        cfg = preset("smoke").data
    cfg = type(cfg)(**{**cfg.__dict__, "n_points": n_points})
    rows = []
    for obj_id in dataset.object_ids():
        if dataset.frame_keys("train", [obj_id]):
            samples = ObjectSamples(dataset, "train", obj_id, cfg, seed=0)
            rows += [samples[i] for i in range(len(samples))]
    batch = collate(rows)
    return batch["points"], batch["labels"]


class Timers:
    """Process-CPU seconds spent in wrapped functions (outermost call only)."""

    def __init__(self):
        self.seconds: dict[str, float] = collections.defaultdict(float)
        self.depth = 0

    def wrap(self, label: str, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            self.depth += 1
            start = time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                if self.depth == 1:
                    self.seconds[label] += time.process_time() - start
                self.depth -= 1

        return timed


TIMERS = Timers()


def instrument(name: str) -> None:
    """Time the ops the backend module ``name`` calls (once per module)."""
    module = importlib.import_module(f"rcvbench.backends.{REGISTRY[name]}")
    for attr in COORDINATE_OPS + FEATURE_OPS:
        if hasattr(module, attr) and not getattr(getattr(module, attr), "_timed", False):
            label = "coordinate" if attr in COORDINATE_OPS else attr
            wrapped = TIMERS.wrap(label, getattr(module, attr))
            wrapped._timed = True
            setattr(module, attr, wrapped)


def as_written(model: torch.nn.Module) -> None:
    from rcvbench.backends.pointnet2 import FeaturePropagation, SetAbstractionMSG, SharedMLP

    for layer in model.modules():
        if isinstance(layer, (SetAbstractionMSG, FeaturePropagation)):
            layer.forward = layer.forward_reference
        elif isinstance(layer, SharedMLP):
            layer.forward = layer.reference


def profile(name: str, threads: int, points, labels, args) -> dict[str, float]:
    torch.set_num_threads(threads)
    timers = TIMERS
    instrument(name)
    torch.manual_seed(0)
    model = build_backend(name, 0, 1, "smoke").train()
    if args.as_written and name == "pointnet2":
        as_written(model)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(0)
    if cache is not None:
        cache.clear()

    def step(rows):
        t0, c0 = time.perf_counter(), time.process_time()
        logits = run_network(model, points[rows], args.precision).squeeze(-1)
        loss = F.binary_cross_entropy_with_logits(logits, labels[rows])
        c1 = time.process_time()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        c2 = time.process_time()
        optimizer.step()
        c3 = time.process_time()
        return time.perf_counter() - t0, c3 - c0, c1 - c0, c2 - c1, c3 - c2

    order = torch.randperm(len(points), generator=gen)
    for i in range(0, len(points), 8):  # the first epoch: every sample once
        step(order[i : i + 8])
    timers.seconds.clear()
    rows = []
    for _ in range(args.steps):
        rows.append(step(torch.randperm(len(points), generator=gen)[:8]))
    med = [statistics.median(col) for col in zip(*rows)]
    out = dict(zip(("wall", "cpu", "forward", "backward", "optimizer"), med))
    for label, seconds in timers.seconds.items():
        out[label] = seconds / args.steps
    out["dense_forward"] = out["forward"] - sum(timers.seconds.values()) / args.steps
    if args.table:
        from torch.profiler import ProfilerActivity
        from torch.profiler import profile as torch_profile

        with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
            step(torch.randperm(len(points), generator=gen)[:8])
        table = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=args.table)
        print(f"\n{name}, {threads} thread(s):\n{table}")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backends", nargs="+", default=list(REGISTRY))
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument("--n-points", type=int, default=2048)
    parser.add_argument("--no-cache", action="store_true", help="turn rcvbench.ops.cache off")
    parser.add_argument("--as-written", action="store_true", help="pointnet2: reference layers")
    parser.add_argument(
        "--no-compiled",
        action="store_true",
        help="NumPy FPS and KD-tree searches, torch's max pool (no numba)",
    )
    parser.add_argument(
        "--no-onednn", action="store_true", help="float32 products by MKL (F.linear), not oneDNN"
    )
    parser.add_argument("--table", type=int, default=0, help="torch.profiler top-N operators")
    parser.add_argument(
        "--precision", default="float32", help="float32 | bfloat16: the dense layers' dtype"
    )
    args = parser.parse_args()
    if cache is not None:
        cache.set_enabled(not args.no_cache)
    if args.no_compiled:
        from rcvbench.ops import dispatch

        dispatch.set_compiled(False)
    if args.no_onednn:
        from rcvbench.ops import dense  # a checkout from before it has MKL only

        dense.set_onednn(False)
    points, labels = load_samples(args.n_points)
    cols = ("wall", "cpu", "forward", "backward", "optimizer", "coordinate", "gather")
    cols += ("interpolate", "knn_features", "rows", "dense_forward")
    using = cache is not None and cache.enabled()
    print(
        f"{len(points)} samples, N = {args.n_points}, batch 8, cache {using}, "
        f"compiled ops {not args.no_compiled}, oneDNN {not args.no_onednn}, "
        f"precision {args.precision}"
    )
    print("| backend | threads | " + " | ".join(cols) + " |")
    print("|" + "---|" * (len(cols) + 2))
    for name in args.backends:
        for threads in args.threads:
            r = profile(name, threads, points, labels, args)
            cells = " | ".join(f"{r.get(c, 0.0):.3f}" for c in cols)
            print(f"| {name} | {threads} | {cells} |", flush=True)


if __name__ == "__main__":
    main()
