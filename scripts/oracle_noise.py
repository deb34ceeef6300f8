"""How precise must ED_M's radii be? GT voters with noisy GT radii through voting, the fit
and ICP, on a level's test split (an experiment, no network).

    python scripts/oracle_noise.py --preset easy --sigma-mm 0 5 10 20 40

Prints ADD(S) before/after ICP, the keypoint error and VCS per sigma, and writes them to
``<out>/oracle_noise.json``. The dataset is ``runs/datasets/<dataset id>/``.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

from probe_network import parse_set  # noqa: E402  (scripts/ is on sys.path when run)

from rcvbench import atomic, config, evaluate
from rcvbench.data import synth
from rcvbench.data.bop import BopDataset


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="easy")
    p.add_argument("--sigma-mm", type=float, nargs="+", default=[0, 5, 10, 20, 40])
    p.add_argument("--set", action="append", default=[], help="dotted.key=TOML value")
    p.add_argument("--runs", type=Path, default=Path("runs"))
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()

    cfg = config.from_dict(parse_set(args.set), "--set", base=config.preset(args.preset))
    root = args.runs / "datasets" / synth.dataset_id(cfg.synth, cfg.seed)
    synth.ensure(root, cfg.synth, cfg.seed)
    cfg = replace(cfg, data=replace(cfg.data, root=str(root.resolve())))
    cfg = replace(cfg, train=replace(cfg.train, device="cpu"))
    out = args.out or args.runs / "probes" / f"oracle_{args.preset}"
    dataset = BopDataset(root)
    table = []
    print("sigma_mm  ADD(S)  ADD(S)+ICP  kp_err_mm  VCS")
    for sigma in args.sigma_mm:
        s = evaluate.evaluate(
            out,
            cfg,
            dataset=dataset,
            oracle=True,
            progress=False,
            out_dir=out / f"sigma_{sigma:g}",
            cache_dir=args.runs / "samples",
            oracle_noise=sigma / 1000.0,
        )
        m = s["mean"]
        row = {"sigma_mm": sigma, **{k: m.get(k) for k in sorted(m)}}
        table.append(row)
        print(
            f"{sigma:8g}  {m['acc_add_or_adds']:.3f}  {m['acc_add_or_adds_icp']:.3f}  "
            f"{m['kp_err_mm']:9.1f}  {m['vcs']:.3f}"
        )
    atomic.atomic_write_text(out / "oracle_noise.json", json.dumps(table, indent=1))


if __name__ == "__main__":
    main()
