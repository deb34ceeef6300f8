"""How far ED_S's training losses drift apart when only float32 rounding differs
(docs/profile.md, item 12): the oneDNN products (``rcvbench.ops.dense``) against MKL's, and
for scale MKL at two threads against one, over the same batches, dropout masks and init.

    PYTHONPATH=<checkout> OMP_WAIT_POLICY=PASSIVE python scripts/float_drift.py [--steps 20]

PointNet++ at the smoke width, batch 8 of the ``ci`` scenes' samples at N = 2048 (what
``scripts/profile_step.py`` steps), Adam at the CPU presets' 3e-3. Prints the first step's
relative loss difference (arithmetic alone, the same weights and batch) and the largest over
all steps (rounding grown through the updates), and the compiled max pool's against torch's
(bit for bit: 0).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
import torch.nn.functional as F

from rcvbench.backends import build_backend
from rcvbench.ops import dense, dispatch

sys.path.insert(0, str(Path(__file__).parent))
from profile_step import load_samples  # noqa: E402


def losses(points, labels, steps: int, onednn: bool, compiled: bool, threads: int) -> list[float]:
    """The ED_S losses of ``steps`` seeded training steps with the given switches."""
    torch.set_num_threads(threads)
    previous = dense.set_onednn(onednn), dispatch.set_compiled(compiled)
    try:
        torch.manual_seed(0)
        model = build_backend("pointnet2", 0, 1, "smoke").train()
        optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
        gen = torch.Generator().manual_seed(0)
        out = []
        for i in range(steps):
            rows = torch.randperm(len(points), generator=gen)[:8]
            torch.manual_seed(100 + i)  # the i-th step's dropout mask, the same every run
            logits = model(points[rows], None).squeeze(-1)
            loss = F.binary_cross_entropy_with_logits(logits, labels[rows])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            out.append(loss.item())
        return out
    finally:
        dense.set_onednn(previous[0])
        dispatch.set_compiled(previous[1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--n-points", type=int, default=2048)
    args = parser.parse_args()
    points, labels = load_samples(args.n_points)
    base = losses(points, labels, args.steps, onednn=False, compiled=True, threads=1)
    runs = {
        "oneDNN against MKL, 1 thread": losses(points, labels, args.steps, True, True, 1),
        "MKL, 2 threads against 1": losses(points, labels, args.steps, False, True, 2),
        "torch's max pool against the compiled one": losses(
            points, labels, args.steps, False, False, 1
        ),
    }
    for name, other in runs.items():
        rel = [abs(a - b) / abs(b) for a, b in zip(other, base)]
        print(f"{name}: first step {rel[0]:.1e}, largest over {args.steps} steps {max(rel):.3f}")


if __name__ == "__main__":
    main()
