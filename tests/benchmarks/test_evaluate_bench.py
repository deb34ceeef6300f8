"""Per-stage inference time on CPU at the CPU presets' size (medium) and the paper's.

The networks' stages (segment, sample, regress) run the cascade with untrained weights,
which costs the same as trained ones. The geometric stages (vote, fit, ICP) run on the
sample's GT voters with 2 mm of noise on their radii, as a trained ED_M gives them, because
voting time depends on how sharp the peaks are.
"""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from rcvbench import config, evaluate
from rcvbench.data import synth
from rcvbench.data.bop import BopDataset
from rcvbench.data.samples import ObjectSamples
from rcvbench.models import build_model


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    cfg = replace(
        config.preset("ci").synth,
        train_scenes=1,
        train_frames_per_scene=1,
        test_scenes=1,
        test_frames_per_scene=1,
    )
    root = tmp_path_factory.mktemp("bench") / "dataset"
    synth.generate(root, cfg, seed=0, progress=False)
    return BopDataset(root)


def _sample(dataset, cfg):
    samples = ObjectSamples(dataset, "test", 1, cfg.data, seed=0)
    return samples[0], samples.model


@pytest.mark.parametrize("size", ["medium", "paper"])
def test_bench_network_stages(benchmark, dataset, size):
    torch.set_num_threads(2)
    cfg = config.preset(size)
    cfg = replace(cfg, eval=replace(cfg.eval, seg_threshold=0.0))  # M voters every time
    sample, _ = _sample(dataset, cfg)
    model = build_model(cfg).eval()
    batch = {k: v.unsqueeze(0) if isinstance(v, torch.Tensor) else v for k, v in sample.items()}
    gen = torch.Generator().manual_seed(0)

    pred = benchmark.pedantic(
        model.predict, args=(batch,), kwargs={"generator": gen}, rounds=3, warmup_rounds=1
    )
    benchmark.extra_info.update(
        n_points=cfg.data.n_points,
        n_voters=cfg.data.n_foreground,
        **{f"{k}_ms": 1000 * v for k, v in pred.timings.items()},
    )


@pytest.mark.parametrize("size", ["medium", "paper"])
def test_bench_geometric_stages(benchmark, dataset, size):
    cfg = config.preset(size)
    sample, obj = _sample(dataset, cfg)
    gen = torch.Generator().manual_seed(0)
    noisy = dict(sample)
    noisy["radii"] = sample["radii"] + 0.002 * torch.randn(sample["radii"].shape, generator=gen)

    result = benchmark.pedantic(
        evaluate.evaluate_sample,
        args=(noisy, None, obj, cfg, None),
        kwargs={"oracle": True},
        rounds=3,
        warmup_rounds=1,
    )
    row = result.row
    benchmark.extra_info.update(
        n_voters=row["n_voters"],
        **{f"t_{s}_ms": 1000 * row[f"t_{s}"] for s in ("vote", "fit", "icp")},
    )


@pytest.mark.parametrize("n_candidates", [500, 4096])
def test_bench_foreground_gate(benchmark, n_candidates):
    """models.gate_foreground on one cloud as ED_S's threshold leaves it: 60 % of the
    candidates on the target (a 23 cm object), 30 % on a neighbour 15 cm away, 10 %
    scattered over the scene; 4096 is every point of a medium-preset cloud."""
    from rcvbench.models import gate_foreground

    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    n_t, n_o = int(0.6 * n_candidates), int(0.3 * n_candidates)
    target = torch.rand(n_t, 3, generator=g) * 0.12
    other = torch.rand(n_o, 3, generator=g) * 0.12 + torch.tensor([0.27, 0.0, 0.0])
    scatter = torch.rand(n_candidates - n_t - n_o, 3, generator=g) * 1.0 - 0.5
    points = (torch.cat([target, other, scatter]) + torch.tensor([0.0, 0.0, 0.8]))[None]
    cand = torch.ones(1, n_candidates, dtype=torch.bool)
    weights = torch.rand(1, n_candidates, generator=g) * 0.7 + 0.3
    keep = benchmark(gate_foreground, points, cand, weights, 0.5 * 0.23)
    assert keep[0, :n_t].float().mean() > 0.9 and not keep[0, n_t : n_t + n_o].any()
