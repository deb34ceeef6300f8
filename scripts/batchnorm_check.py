"""How much a trained network's BatchNorm statistics cost it (an experiment).

Loads one network's checkpoint from a probe (``scripts/probe_network.py``) and validates it
twice on the same held-out frames: with the running averages it was saved with, and after
:func:`rcvbench.train.recompute_batch_norm` re-estimated them at its weights from seeded
training batches. The weights are the same, so any difference is the statistics'. This is
the measurement behind ``train.bn_batches`` (docs/decisions.md). Example::

    python scripts/batchnorm_check.py runs/probes/eds_radius05 --batches 16 --val 64
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Subset

from rcvbench import config, losses, runs, train
from rcvbench.data.bop import BopDataset
from rcvbench.data.open import sample_source
from rcvbench.models import build_model


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("probe", type=Path, help="a probe run directory (probe.json, checkpoints/)")
    p.add_argument("--which", default="last", choices=config.CHECKPOINTS)
    p.add_argument("--obj", type=int, default=1)
    p.add_argument("--batches", type=int, default=16, help="training batches for the statistics")
    p.add_argument("--val", type=int, default=64, help="held-out frames to validate on")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()

    torch.set_num_threads(args.threads)
    probe = json.loads((args.probe / "probe.json").read_text())
    cfg = config.from_dict(probe["config"], "probe.json")
    network = probe["network"]
    source = sample_source(cfg, args.probe, BopDataset(cfg.data.root), progress=False)
    samples = source(cfg.data.train_split, args.obj)
    train_set, val_set = train.split_train_val(samples, cfg, args.obj)
    pick = np.random.default_rng([cfg.seed, args.obj, 2]).choice(len(val_set), args.val, False)
    val_set = Subset(val_set, sorted(pick.tolist()))

    device = torch.device("cpu")
    model = build_model(cfg, object_diameter=samples.model.diameter)
    path = runs.checkpoint_path(args.probe, args.obj, network, args.which)
    runs.load_network(model, network, runs.load_checkpoint(path, cfg, network, device))
    variant = losses.loss_variant(cfg.loss.name)
    alpha, beta = losses.alpha_beta(cfg.train.epochs - 1, cfg.loss)
    batch = train.Budget.of(cfg, network).batch
    step_loss = train.STEP_LOSSES[network]

    def report(label: str) -> None:
        r = train.validate(model, network, val_set, cfg, device, variant, alpha, beta, batch)
        print(f"{label:>34}: val_loss {r['val_loss']:.4f}  score {r['score']:.3f}", flush=True)

    report("running averages (as saved)")
    batches = train._loader(
        train_set, batch, args.batches * batch, cfg, args.obj, network, "batchnorm_check"
    )
    forward = lambda b: step_loss(model, b, variant, alpha, beta)  # noqa: E731
    train.recompute_batch_norm(model.networks()[network], forward, batches)
    report(f"re-estimated from {args.batches} batches")
    print(f"{network} of {args.probe} ({args.which}), {len(val_set)} held-out frames")


if __name__ == "__main__":
    main()
