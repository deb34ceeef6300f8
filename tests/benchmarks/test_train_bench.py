"""One training step (forward, backward, Adam) of ED_S and of ED_M with the pointnet2
backend, at the ``ci`` and ``smoke`` presets' sizes: batch train.batch_seg of N scene points
for ED_S, batch train.batch_reg of M voters for ED_M. Random clouds; CPU unless CUDA."""

from __future__ import annotations

import pytest
import torch

from rcvbench import losses, models, runs, train
from rcvbench.config import preset


def _batch(b: int, n: int, m: int, k: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    points = torch.rand(b, n, 3, generator=g) * 2 - 1
    fg_points = torch.rand(b, m, 3, generator=g) * 0.1 + torch.tensor([0.0, 0.0, 0.8])
    keypoints = torch.rand(b, k, 3, generator=g) * 0.3 + torch.tensor([0.0, 0.0, 0.8])
    return {
        "points": points,
        "point_valid": torch.ones(b, n, dtype=torch.bool),
        "labels": (torch.rand(b, n, generator=g) < 0.1).float(),
        "fg_points": fg_points,
        "fg_valid": torch.ones(b, m, dtype=torch.bool),
        "radii": torch.cdist(fg_points, keypoints),
    }


@pytest.mark.parametrize("size", ["ci", "smoke"])
@pytest.mark.parametrize("network", ["ed_s", "ed_m"])
def test_bench_training_step(benchmark, size, network):
    cfg = preset(size)
    device = runs.resolve_device("auto")
    torch.manual_seed(0)
    model = models.build_model(cfg).to(device)
    module = model.networks()[network]
    module.train()
    b = cfg.train.batch_reg if network == "ed_m" else cfg.train.batch_seg
    batch = runs.to_device(
        _batch(b, cfg.data.n_points, cfg.data.n_foreground, cfg.data.n_keypoints), device
    )
    optimizer = torch.optim.Adam(module.parameters(), lr=cfg.train.lr)
    variant = losses.loss_variant(cfg.loss.name)

    def step():
        loss, _ = train.STEP_LOSSES[network](model, batch, variant, 0.8, 0.2)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if device.type == "cuda":
            torch.cuda.synchronize()
        return loss.item()

    loss = benchmark.pedantic(step, rounds=3, warmup_rounds=1)
    assert torch.isfinite(torch.tensor(loss))
    benchmark.extra_info.update(
        batch=b, n_points=cfg.data.n_points, n_foreground=cfg.data.n_foreground, device=str(device)
    )
