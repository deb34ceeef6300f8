"""How much a trained network's BatchNorm statistics cost it (an experiment).

Loads one network's checkpoint from a probe (``scripts/probe_network.py``) or a run
directory (``rcvbench train``, ``--network``) and validates it on the same held-out frames:
with the running averages it was saved with, and after
:func:`rcvbench.validation.recompute_batch_norm` re-estimated them at its weights from each
number of seeded training batches given. The weights are the same, so any difference is the
statistics'; the seconds of each re-estimate and validation are printed beside them (what
``train.bn_batches`` costs an epoch). This is the measurement behind ``train.bn_batches``
(docs/decisions.md). Examples::

    python scripts/batchnorm_check.py runs/probes/eds_radius05 --batches 16 --val 64
    python scripts/batchnorm_check.py demo/run --network ed_s --which best --batches 2 4 8
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Subset

from rcvbench import config, losses, runs, steps, train, validation
from rcvbench.data.bop import BopDataset
from rcvbench.data.open import sample_source
from rcvbench.models import build_model


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "probe", type=Path, help="a probe (probe.json) or run directory (config.toml), checkpoints/"
    )
    p.add_argument("--network", default="ed_s", help="a run directory's network (probe: its own)")
    p.add_argument("--which", default="last", choices=config.CHECKPOINTS)
    p.add_argument("--obj", type=int, default=1)
    p.add_argument(
        "--batches", type=int, nargs="+", default=[16], help="training batches for the statistics"
    )
    p.add_argument("--val", type=int, default=64, help="held-out frames to validate on")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()

    torch.set_num_threads(args.threads)
    if (args.probe / "probe.json").is_file():
        probe = json.loads((args.probe / "probe.json").read_text())
        cfg, network = config.from_dict(probe["config"], "probe.json"), probe["network"]
    else:
        cfg, network = config.load(args.probe / "config.toml"), args.network
    source = sample_source(cfg, args.probe, BopDataset(cfg.data.root), progress=False)
    samples = source(cfg.data.train_split, args.obj)
    train_set, val_set = train.split_train_val(samples, cfg, args.obj)
    pick = np.random.default_rng([cfg.seed, args.obj, 2]).choice(len(val_set), args.val, False)
    val_set = Subset(val_set, sorted(pick.tolist()))

    device = torch.device("cpu")
    model = build_model(cfg, object_diameter=samples.model.diameter)
    path = runs.checkpoint_path(args.probe, args.obj, network, args.which)
    runs.load_network(model, network, runs.load_checkpoint(path, cfg, network, device))
    variant = losses.variant_of(cfg.loss)
    alpha, beta = losses.alpha_beta(cfg.train.epochs - 1, cfg.loss)
    batch = train.Budget.of(cfg, network).batch
    step_loss = steps.STEP_LOSSES[network]

    def report(label: str, seconds: float | None = None) -> None:
        t0 = time.perf_counter()
        r = validation.validate(model, network, val_set, cfg, device, variant, alpha, beta, batch)
        took = (
            f"  ({seconds:.1f} s; validation {time.perf_counter() - t0:.1f} s)" if seconds else ""
        )
        print(
            f"{label:>34}: val_loss {r['val_loss']:.4f}  score {r['score']:.3f}{took}", flush=True
        )

    report("running averages (as saved)")
    forward = lambda b: step_loss(model, b, variant, alpha, beta)  # noqa: E731
    for n in args.batches:
        t0 = time.perf_counter()
        batches = train._loader(
            train_set, batch, n * batch, cfg, args.obj, network, "batchnorm_check"
        )
        validation.recompute_batch_norm(model.networks()[network], forward, batches)
        report(f"re-estimated from {n} batches", time.perf_counter() - t0)
    print(f"{network} of {args.probe} ({args.which}), {len(val_set)} held-out frames")


if __name__ == "__main__":
    main()
