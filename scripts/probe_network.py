"""Train one network of one object alone and print its validation curve (an experiment).

ED_M trains on the GT voters and ED_S on the GT labels, so either can be studied without
the other: this is how the measurements behind docs/decisions.md and reports/README.md
("what limits ED_M", the level and budget choices) were made. Example::

    python scripts/probe_network.py --preset easy --network ed_m \\
        --set train.reg_steps=3000 --set data.n_points=4096 --out runs/probes/edm_n4096

The dataset is generated once into ``runs/datasets/<dataset id>/`` (shared with the
ablation stores); the run directory holds the network's checkpoints and ``probe.json``
(config, history with seconds per epoch, wall time).
"""

from __future__ import annotations

import argparse
import json
import math
import time
import tomllib
from dataclasses import replace
from pathlib import Path

import torch

from rcvbench import atomic, config, runs, train
from rcvbench.data import synth
from rcvbench.data.bop import BopDataset
from rcvbench.data.open import sample_source
from rcvbench.models import build_model


def parse_set(items: list[str]) -> dict:
    """``["a.b=1", "c=[1, 2]"]`` -> nested dict, values read as TOML."""
    out: dict = {}
    for item in items:
        key, _, value = item.partition("=")
        node = out
        *parents, leaf = key.strip().split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = tomllib.loads(f"v = {value}")["v"]
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="easy")
    p.add_argument("--network", default="ed_m", choices=("ed_s", "ed_m", "ed_sm"))
    p.add_argument("--obj", type=int, default=1)
    p.add_argument("--set", action="append", default=[], help="dotted.key=TOML value")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--runs", type=Path, default=Path("runs"))
    p.add_argument("--out", type=Path, required=True, help="run directory of this probe")
    args = p.parse_args()

    cfg = config.from_dict(parse_set(args.set), "--set", base=config.preset(args.preset))
    if args.network == "ed_sm":
        cfg = replace(cfg, model=replace(cfg.model, architecture="parallel"))
    cfg = replace(cfg, train=replace(cfg.train, threads=args.threads, device="cpu"))
    torch.set_num_threads(args.threads)
    root = args.runs / "datasets" / synth.dataset_id(cfg.synth, cfg.seed)
    synth.ensure(root, cfg.synth, cfg.seed)
    cfg = replace(cfg, data=replace(cfg.data, root=str(root.resolve())))
    source = sample_source(cfg, args.out, BopDataset(root), progress=False)
    samples = source(cfg.data.train_split, args.obj)
    train_set, val_set = train.split_train_val(samples, cfg, args.obj)
    runs.seed_everything(runs.derive_seed(cfg.seed, args.obj, "init"))
    model = build_model(cfg, object_diameter=samples.model.diameter)
    t0 = time.perf_counter()
    rows = train.fit(
        model, args.network, args.obj, train_set, val_set, cfg, args.out, torch.device("cpu")
    )
    wall = time.perf_counter() - t0
    out = {"config": config.to_dict(cfg), "network": args.network, "wall_s": wall, "rows": rows}
    clean = json.loads(json.dumps(out, default=float).replace("NaN", "null"))
    atomic.atomic_write_text(args.out / "probe.json", json.dumps(clean, indent=1))
    keys = [
        k
        for k in ("val_miou", "val_vcs", "val_radius_err_mm", "val_vcs_frame_mean")
        if k in rows[0]
    ]
    print("epoch  step  train_loss  " + "  ".join(keys) + "  seconds")
    for r in rows:
        vals = "  ".join(f"{r[k]:.4f}" if not math.isnan(r[k]) else "nan" for k in keys)
        print(f"{r['epoch']:5d} {r['step']:5d}  {r['train_loss']:.4f}  {vals}  {r['seconds']:.1f}")
    print(f"wall {wall:.0f} s, train frames {len(train_set)}, val frames {len(val_set)}")


if __name__ == "__main__":
    main()
