"""One training step (forward, backward, Adam) of ED_S and ED_M with the pointnet2 backend, on
real samples of the synthetic dataset (normalised scene points, GT labels and voters), CPU
unless CUDA.

- ``test_bench_training_step``: the ``ci`` and ``smoke`` presets' sizes, as training runs
  them (batch train.batch_seg of N scene points for ED_S, train.batch_reg of M voters for
  ED_M), coordinate cache on and warm (every sample seen once, as from the second epoch on).
- ``test_bench_ed_s_throughput``: the smoke ED_S step six ways (``VARIANTS``), interleaved in
  one run, at 1 and 2 torch threads: PointNet++'s layers as written (``forward_reference``)
  with NumPy's FPS, the KD-tree and MKL's products, or restructured, compiled and by
  oneDNN; with the coordinate cache (``rcvbench.ops.cache``) off or on. The ratios of
  ``written-nocache`` to the others are in ``extra_info`` (``--benchmark-json``); that of
  ``fast-cache`` is the speed-up of issue 19 over the code before it, whose ``ops.gather``
  was slower still (see docs/profile.md).
- ``test_bench_ed_s_bfloat16``: the easy preset's ED_S step with the dense layers in
  bfloat16 (``model.seg_precision``) against float32, interleaved; ``fast-cache-bf16`` in the
  throughput benchmark is the same against the code before issue 19.
- ``test_bench_ed_s_cold_step``: the easy preset's ED_S step with the cache off (what a short
  budget's mostly unseen samples cost), coordinate ops compiled or by NumPy and the KD-tree.
- ``test_bench_point_transformer_attention``: the same for Point Transformer's ED_S at the
  medium preset's N = 4096, its attention layers as written or with their linear maps moved
  before the gathers (``PointTransformerLayer.forward``), cache on for both.

- ``test_bench_batch_norm_reestimate``: ED_S's BatchNorm re-estimate before a validation at
  the easy preset (``train.bn_source = "epoch"``, 2 of the epoch's own batches, whose
  neighbour structure the cache holds) against the preset before it (8 fresh batches).

Every round steps a different batch of the sample pool (re-collated, as every epoch is).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import replace
from typing import NamedTuple

import pytest
import torch

from rcvbench import losses, models, runs, steps, validation
from rcvbench.backends.point_transformer import PointTransformerLayer
from rcvbench.backends.pointnet2 import FeaturePropagation, SetAbstractionMSG, SharedMLP
from rcvbench.config import preset as named_preset
from rcvbench.data.samples import ObjectSamples, collate
from rcvbench.ops import cache, dense, dispatch


def preset(name: str):
    """The named preset, or ``smoke``: the sizes issue 19 measured its baseline at (the
    CPU presets' widths and batches at N = 2048), kept so that ratios stay comparable."""
    if name != "smoke":
        return named_preset(name)
    cfg = named_preset("medium")
    return replace(cfg, data=replace(cfg.data, n_points=2048))


@pytest.fixture(scope="module")
def synth_dataset(tmp_path_factory):
    from rcvbench.data import synth
    from rcvbench.data.bop import BopDataset

    root = tmp_path_factory.mktemp("train_bench") / "dataset"
    synth.generate(root, preset("ci").synth, seed=0, progress=False)
    return BopDataset(root)


def _samples(dataset, size: str, n_points: int = 0) -> list[dict[str, torch.Tensor]]:
    """Every (frame, object) sample of the training split at preset ``size``'s N (or
    ``n_points``) and M."""
    cfg = preset(size).data
    cfg = replace(cfg, n_points=n_points or cfg.n_points)
    out = []
    for obj_id in dataset.object_ids():
        if dataset.frame_keys("train", [obj_id]):
            samples = ObjectSamples(dataset, "train", obj_id, cfg, seed=0)
            out += [samples[i] for i in range(len(samples))]
    return out


class Batches:
    """Batches of ``size`` samples drawn afresh from the pool for every call."""

    def __init__(self, pool: list[dict[str, torch.Tensor]], size: int, device: torch.device):
        self.pool, self.size, self.device = pool, size, device
        self.gen = torch.Generator().manual_seed(0)

    def warm(self) -> list[dict[str, torch.Tensor]]:
        """Batches covering the whole pool once (what the first epoch leaves in the cache)."""
        order = torch.randperm(len(self.pool), generator=self.gen).tolist()
        return [self._collate(order[i : i + self.size]) for i in range(0, len(order), self.size)]

    def __call__(self):
        pick = torch.randperm(len(self.pool), generator=self.gen)[: self.size].tolist()
        return (self._collate(pick),), {}

    def _collate(self, rows: list[int]) -> dict[str, torch.Tensor]:
        return runs.to_device(collate([self.pool[i] for i in rows]), self.device)


def _stepper(
    cfg, network: str, device: torch.device, as_written: bool = False, precision: str = ""
):
    """One training step of ``network`` (seeded init), its layers as written or not, ED_S's
    dense layers in ``precision`` (``model.seg_precision``; default: the config's)."""
    if precision:
        cfg = replace(cfg, model=replace(cfg.model, seg_precision=precision))
    torch.manual_seed(0)
    model = models.build_model(cfg).to(device)
    module = model.networks()[network]
    module.train()
    if as_written:  # the backend's layers exactly as their papers write them
        for layer in module.modules():
            if isinstance(layer, (SetAbstractionMSG, FeaturePropagation, PointTransformerLayer)):
                layer.forward = layer.forward_reference
            elif isinstance(layer, SharedMLP):
                layer.forward = layer.reference
    optimizer = torch.optim.Adam(module.parameters(), lr=cfg.train.lr)
    variant = losses.variant_of(cfg.loss)

    def step(batch):
        loss, _ = steps.STEP_LOSSES[network](model, batch, variant, 0.8, 0.2)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if device.type == "cuda":
            torch.cuda.synchronize()
        return loss.item()

    return step


@pytest.mark.parametrize("size", ["ci", "smoke"])
@pytest.mark.parametrize("network", ["ed_s", "ed_m"])
def test_bench_training_step(benchmark, synth_dataset, size, network):
    cfg = preset(size)
    device = runs.resolve_device("auto")
    b = cfg.train.batch_reg if network == "ed_m" else cfg.train.batch_seg
    batches = Batches(_samples(synth_dataset, size), b, device)
    step = _stepper(cfg, network, device)
    cache.clear()
    for batch in batches.warm():
        step(batch)
    loss = benchmark.pedantic(step, setup=batches, rounds=5, warmup_rounds=1)
    assert torch.isfinite(torch.tensor(loss))
    benchmark.extra_info.update(
        batch=b,
        n_points=cfg.data.n_points,
        n_foreground=cfg.data.n_foreground,
        device=str(device),
        threads=torch.get_num_threads(),
        cache_mib=round(cache.stats()["bytes"] / 2**20, 2),
    )


class Variant(NamedTuple):
    """How one interleaved ED_S step runs."""

    as_written: bool = False  # the backend's layers as their papers write them
    cache: bool = True  # rcvbench.ops.cache on
    compiled: bool = True  # the compiled FPS and ball query (rcvbench.ops.compiled)
    precision: str = "float32"  # model.seg_precision
    onednn: bool = True  # float32 products by oneDNN (rcvbench.ops.dense), else MKL


VARIANTS = {
    # the code before issue 19 (cd58aab) but for its slower ops.gather: the layers as
    # written, NumPy's FPS and the KD-tree ball query, MKL's products
    "written-nocache": Variant(as_written=True, cache=False, compiled=False, onednn=False),
    "written-cache": Variant(as_written=True, compiled=False, onednn=False),
    "fast-nocache": Variant(cache=False),
    "fast-cache-mkl": Variant(onednn=False),  # the float32 products by MKL, as F.linear does
    "fast-cache": Variant(),  # what training runs now
    "fast-cache-bf16": Variant(precision="bfloat16"),  # with model.seg_precision = "bfloat16"
}


@pytest.mark.parametrize("threads", [1, 2])
def test_bench_ed_s_throughput(benchmark, synth_dataset, threads):
    """The benchmark times ``fast-cache``; every round first steps the other variants on the
    same batch, so all of them see the same load (the development machine is shared), and
    their medians and ratios to ``written-nocache`` land in ``extra_info``: wall clock, and
    process CPU time (steadier on a loaded machine; at 2 threads it sums both threads)."""
    benchmark.group = f"ED_S smoke step, pointnet2, batch 8, N=2048, {threads} thread(s)"
    cfg = replace(preset("smoke"), model=replace(preset("smoke").model, backend="pointnet2"))
    pool = _samples(synth_dataset, "smoke")
    _interleaved(benchmark, cfg, pool, VARIANTS, "written-nocache", "fast-cache", threads)


def test_bench_point_transformer_attention(benchmark, synth_dataset):
    """Times ``fast``; ``written`` steps the same batch first, its ratio in ``extra_info``."""
    benchmark.group = "ED_S step, point_transformer, batch 8, N=4096, 1 thread"
    cfg = named_preset("medium")
    cfg = replace(cfg, model=replace(cfg.model, backend="point_transformer"))
    pool = _samples(synth_dataset, "smoke", n_points=cfg.data.n_points)
    variants = {"written": Variant(as_written=True), "fast": Variant()}
    _interleaved(benchmark, cfg, pool, variants, "written", "fast", threads=1)


def test_bench_ed_s_cold_step(benchmark, synth_dataset):
    """The easy preset's ED_S step (N = 4096, batch 8, 1 thread) with the coordinate cache
    off, as in a short budget's steps, whose samples are mostly new: FPS and the first
    level's ball queries by the compiled kernels (``rcvbench.ops.compiled``, timed) against
    NumPy's FPS and the KD-tree (``numpy-kdtree``), which return the same, stepped first on
    every batch."""
    benchmark.group = "ED_S cold step (cache off), pointnet2, easy preset, 1 thread"
    cfg = named_preset("easy")
    pool = _samples(synth_dataset, "smoke", n_points=cfg.data.n_points)
    variants = {
        "numpy-kdtree": Variant(cache=False, compiled=False),
        "compiled": Variant(cache=False),
    }
    _interleaved(benchmark, cfg, pool, variants, "numpy-kdtree", "compiled", threads=1)


@pytest.mark.parametrize("cache_on", [True, False], ids=["cache", "nocache"])
def test_bench_ed_s_bfloat16(benchmark, synth_dataset, cache_on):
    """The easy preset's ED_S step (N = 4096, batch 8, 1 thread) with its dense layers in
    bfloat16 (timed) and in float32 (stepped first on every batch). Where the CPU has no
    native bfloat16 (AVX512-BF16 or AMX) oneDNN emulates it and the ratio falls below 1."""
    benchmark.group = f"ED_S step, pointnet2, easy preset, 1 thread, cache {cache_on}"
    cfg = named_preset("easy")
    pool = _samples(synth_dataset, "smoke", n_points=cfg.data.n_points)
    variants = {
        "float32": Variant(cache=cache_on),
        "bfloat16": Variant(cache=cache_on, precision="bfloat16"),
    }
    _interleaved(benchmark, cfg, pool, variants, "float32", "bfloat16", threads=1)
    benchmark.extra_info["native_bf16"] = models.native_bfloat16(torch.device("cpu"))


def _interleaved(benchmark, cfg, pool, variants, base: str, timed_variant: str, threads: int):
    """Benchmark ``timed_variant``'s ED_S step; every round first steps the other variants
    ({name: :class:`Variant`}) on the same batch, and their median wall and process CPU
    times and speed-ups over ``base`` go to ``extra_info``."""
    device = torch.device("cpu")
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    cache.clear()
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in variants}
    losses_of: dict[str, list[float]] = {name: [] for name in variants}
    try:
        batches = Batches(pool, cfg.train.batch_seg, device)
        steps = {
            name: _stepper(cfg, "ed_s", device, v.as_written, v.precision)
            for name, v in variants.items()
        }

        def timed(name: str, batch) -> float:
            previous_compiled = dispatch.set_compiled(variants[name].compiled)
            previous_onednn = dense.set_onednn(variants[name].onednn)
            try:
                with cache.switch(variants[name].cache):
                    # the i-th step of every variant draws the same dropout masks
                    torch.manual_seed(len(losses_of[name]))
                    wall, cpu = time.perf_counter(), time.process_time()
                    loss = steps[name](batch)
                    times[name].append((time.perf_counter() - wall, time.process_time() - cpu))
                    losses_of[name].append(loss)
            finally:
                dispatch.set_compiled(previous_compiled)
                dense.set_onednn(previous_onednn)
            return loss

        for batch in batches.warm():  # the first epoch: fills the cache
            for name in variants:
                timed(name, batch)
        for name in variants:
            times[name].clear()

        def setup():
            args, kwargs = batches()
            for name in variants:
                if name != timed_variant:
                    timed(name, args[0])
            return args, kwargs

        loss = benchmark.pedantic(
            lambda batch: timed(timed_variant, batch), setup=setup, rounds=6, warmup_rounds=1
        )
        stats = cache.stats()
    finally:
        torch.set_num_threads(previous)
    cached = any(v.cache for v in variants.values())
    assert torch.isfinite(torch.tensor(loss)) and (stats["hits"] > 0 or not cached)
    info = {"threads": threads, "cache_mib": round(stats["bytes"] / 2**20, 2)}
    base_medians = [statistics.median(r[j] for r in times[base]) for j in (0, 1)]
    for name, rows in times.items():
        for j, clock in enumerate(("wall", "cpu")):
            med = statistics.median(r[j] for r in rows)
            info[f"{name}_{clock}_s"] = round(med, 3)
            info[f"{name}_{clock}_speedup"] = round(base_medians[j] / med, 2)
        # every variant starts from the same weights and steps the same batches with the
        # same dropout masks: its first loss differs from the base's by arithmetic alone,
        # the later ones by the drift of the weights too (warm-up epoch and rounds)
        rel = [abs(a - b) / abs(b) for a, b in zip(losses_of[name], losses_of[base])]
        info[f"{name}_first_loss_rel_diff"] = rel[0]
        info[f"{name}_loss_max_rel_diff"] = max(rel)
        info[f"{name}_steps_compared"] = len(rel)
    benchmark.extra_info.update(info)


def test_bench_batch_norm_reestimate(benchmark, synth_dataset):
    """Times the easy preset's re-estimate: ``train.seg_bn_batches`` (2) batches that the
    epoch's last steps ran, so their FPS, ball queries and kNN are cache hits. Every round
    first re-estimates from ``train.bn_batches`` (8) fresh batches with the cache off (a
    fresh draw is computed anew; a miss would add its digests, ~1-2 %), the preset before;
    its median and the ratio go to ``extra_info``. N = 4096, batch 8, 1 thread."""
    benchmark.group = "ED_S BatchNorm re-estimate, pointnet2, easy preset, 1 thread"
    cfg = named_preset("easy")
    assert cfg.train.bn_source == "epoch" and cfg.train.seg_bn_batches < cfg.train.bn_batches
    pool = _samples(synth_dataset, "smoke", n_points=cfg.data.n_points)
    device = torch.device("cpu")
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        batches = Batches(pool, cfg.train.batch_seg, device)
        torch.manual_seed(0)
        model = models.build_model(cfg)
        module = model.networks()["ed_s"]
        variant = losses.variant_of(cfg.loss)

        def forward(batch):
            return steps.STEP_LOSSES["ed_s"](model, batch, variant, 0.8, 0.2)

        cache.clear()
        recent = [batches()[0][0] for _ in range(cfg.train.seg_bn_batches)]
        for batch in recent:  # the epoch's last steps: their coordinates enter the cache
            forward(batch)
        fresh_s: list[float] = []

        def fresh_first():
            fresh = [batches()[0][0] for _ in range(cfg.train.bn_batches)]
            with cache.switch(False):
                start = time.perf_counter()
                validation.recompute_batch_norm(module, forward, fresh)
                fresh_s.append(time.perf_counter() - start)
            return (), {}

        epoch_s: list[float] = []

        def from_the_epoch():
            start = time.perf_counter()
            validation.recompute_batch_norm(module, forward, recent)
            epoch_s.append(time.perf_counter() - start)

        benchmark.pedantic(
            from_the_epoch,
            setup=fresh_first,
            rounds=3,
            warmup_rounds=1,
        )
    finally:
        torch.set_num_threads(previous)
    assert all(
        torch.isfinite(m.running_var).all() for m in module.modules() if hasattr(m, "running_var")
    )
    fresh, epoch = statistics.median(fresh_s), statistics.median(epoch_s)
    benchmark.extra_info.update(
        fresh_batches=cfg.train.bn_batches,
        epoch_batches=cfg.train.seg_bn_batches,
        fresh_s=round(fresh, 3),
        epoch_s=round(epoch, 3),
        speedup=round(fresh / epoch, 2),
    )
