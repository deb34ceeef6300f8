"""How far the search's box bounds sit above the counts inside the boxes (an experiment).

Runs :func:`rcvbench.voting.vote` on one of the benchmark's one-sided cases
(tests/voting_cases.py) and takes the boxes of one search level with the voter-box pairs
they hold after the slab bound. For each box it then computes, voxel by voxel:

- ``exact``: the largest count over its voxels (from the pairs' padded shells: an upper
  bound on the true count by at most the 0.01-voxel padding);
- ``pairs``: the pair count (the search's first bound);
- ``dir k``: a directional bound with k x k direction groups per box. A pair's voter can
  vote at voxel c + delta only if t = m_g . delta lies in [lo - D - kappa - eps_g, hi - D +
  eps_g] (the slab bound's interval, ``rcvbench.voting.search._slab_prune``), with m_g its
  group's mean direction and eps_g from the pair's own direction's distance to m_g. Voters
  are grouped by their direction's two components across the box's main direction m, in
  k bins each; a voxel's bound is the sum over groups of the intervals holding its t_g, a
  box's bound the largest over its voxels. k = 1 is the slab bound evaluated per voxel
  (without its bins).

It prints how many boxes each bound keeps at the search's best count (the peak), i.e. how
many boxes the next level would open. Example::

    python scripts/voting_bound_check.py --case sigma20mm+out10 --size 4
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from voting_cases import CASES, one_sided_case  # noqa: E402

from rcvbench import voting  # noqa: E402
from rcvbench.voting import search  # noqa: E402


def capture_level(name: str, size: int):
    """(boxes (B, 3), kp (B,), pairs, peak counts (K,)) at the search's level ``size``."""
    sigma, outliers = CASES[name]
    voters, radii, _ = one_sided_case(sigma=sigma, outliers=outliers)
    seen = {}
    split = search._split

    def spy(grid, boxes, kp, s, pairs):
        if s == size and boxes.shape[0] > seen.get("n", 0):  # the level, not a dive
            seen.update(n=boxes.shape[0], boxes=boxes, kp=kp, pairs=pairs)
        return split(grid, boxes, kp, s, pairs)

    search._split = spy
    try:
        result = voting.vote(voters, radii, 0.005)
    finally:
        search._split = split
    return seen["boxes"], seen["kp"], seen["pairs"], result.counts


def bounds(pairs, n_boxes: int, size: int, groups: list[int], chunk: int = 1 << 15):
    """Per box: exact max count, pair count, and the directional bound for each k."""
    f = pairs.f.double().numpy()
    box = pairs.box.numpy()
    u, lo, hi = f[0:3].T, f[3], f[4]
    a = (size - 1) / 2
    grid1 = np.arange(size) - a
    delta = np.stack(np.meshgrid(grid1, grid1, grid1, indexing="ij"), -1).reshape(-1, 3)
    n_vox = delta.shape[0]
    reach = a * math.sqrt(3.0)
    dist = np.linalg.norm(u, axis=1)
    n = -u / np.maximum(dist, 1e-9)[:, None]  # voter -> box centre
    # each box's main direction: its pairs' mean direction
    m = np.zeros((n_boxes, 3))
    np.add.at(m, box, n)
    m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-9)
    e1 = np.cross(m, [0.0, 0.0, 1.0])
    e1 /= np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-9)
    e2 = np.cross(m, e1)
    exact = np.zeros(n_boxes * n_vox)
    directional = {k: np.zeros(n_boxes * n_vox) for k in groups}
    counts = np.bincount(box, minlength=n_boxes)
    kappa = reach**2 / (2 * np.maximum(dist - reach, 1e-9))
    far = dist > reach
    group_dir = {}
    for k in groups:  # each pair's group and the groups' mean directions
        c1 = np.clip(((np.einsum("pi,pi->p", n, e1[box]) + 1) / 2 * k).astype(int), 0, k - 1)
        c2 = np.clip(((np.einsum("pi,pi->p", n, e2[box]) + 1) / 2 * k).astype(int), 0, k - 1)
        g = (box * k + c1) * k + c2
        mg = np.zeros((n_boxes * k * k, 3))
        np.add.at(mg, g, n)
        mg /= np.maximum(np.linalg.norm(mg, axis=1, keepdims=True), 1e-9)
        group_dir[k] = mg[g]
    for s in range(0, box.shape[0], chunk):
        e = min(s + chunk, box.shape[0])
        d = np.linalg.norm(delta[None] - u[s:e, None], axis=2)  # (P, V)
        hit = (d >= lo[s:e, None]) & (d <= hi[s:e, None])
        flat = (box[s:e, None] * n_vox + np.arange(n_vox)[None]).reshape(-1)
        exact += np.bincount(flat, hit.reshape(-1), minlength=exact.shape[0])
        for k in groups:
            mp = group_dir[k][s:e]
            eps = a * np.abs(n[s:e] - mp).sum(1)
            t = delta @ mp.T  # (V, P)
            first = lo[s:e] - dist[s:e] - kappa[s:e] - eps
            last = hi[s:e] - dist[s:e] + eps
            ok = ((t >= first) & (t <= last)) | ~far[s:e]
            directional[k] += np.bincount(flat, ok.T.reshape(-1), minlength=exact.shape[0])
    out = {"exact": exact.reshape(n_boxes, n_vox).max(1), "pairs": counts}
    for k in groups:
        out[f"dir {k}"] = directional[k].reshape(n_boxes, n_vox).max(1)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--case", default="sigma20mm+out10", choices=list(CASES))
    p.add_argument("--size", type=int, default=4, help="the search level's box edge (voxels)")
    p.add_argument("--groups", type=int, nargs="+", default=[1, 2, 3, 4])
    args = p.parse_args()
    torch.set_num_threads(1)
    boxes, kp, pairs, peaks = capture_level(args.case, args.size)
    best = peaks[kp].numpy()
    b = bounds(pairs, boxes.shape[0], args.size, args.groups)
    print(
        f"{args.case}, level of {args.size}-voxel boxes: {boxes.shape[0]} boxes, "
        f"{pairs.box.shape[0]} pairs, peaks {peaks.tolist()}"
    )
    for name, v in b.items():
        keep = v >= best
        print(
            f"{name:>6}: boxes at or above the peak {int(keep.sum()):6d}, "
            f"pairs in them {int(b['pairs'][keep].sum()):8d}, median bound / exact "
            f"{float(np.median(v / np.maximum(b['exact'], 1))):.2f}"
        )


if __name__ == "__main__":
    main()
