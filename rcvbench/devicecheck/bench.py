"""Phase 2, the backends at the paper's sizes: forward and training step of ED_S and ED_M
for each backend on real samples, with peak GPU memory; radial voting on CPU and device."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import torch

from rcvbench.config import BACKENDS, Config
from rcvbench.devicecheck.device import free_memory, is_oom, peak_gib, timed_runs
from rcvbench.devicecheck.settings import OVERRUN, PAPER_HOURS, PAPER_PARAMS_M, Deadline, Mode
from rcvbench.errors import RcvbenchError


def _batches(samples, cfg: Config, device: torch.device) -> tuple[dict, dict]:
    """ED_S and ED_M batches of real samples (cycled when there are fewer than a batch)."""
    from rcvbench.data.samples import collate
    from rcvbench.runs import to_device

    n = len(samples)
    seg = collate([samples[i % n] for i in range(cfg.train.batch_seg)])
    reg = collate([samples[i % n] for i in range(cfg.train.batch_reg)])
    return to_device(seg, device), to_device(reg, device)


def bench_backends(
    cfg: Config,
    samples,
    device: torch.device,
    mode: Mode,
    seconds: float,
    deadline: Deadline,
    backends: tuple[str, ...] = BACKENDS,
    log=print,
) -> list[dict]:
    """Forward and training step of ED_S and ED_M for each backend at ``cfg``'s sizes.

    seconds: the whole benchmark's share; each of the 4 items of a backend gets an equal part
    (a slow item still runs once after its warm-up). Rows: backend, params (M) of each
    network, ``<net>_<forward|train>``: {ms, reps, peak_gib, ...} or {status: oom | error}.
    """
    from rcvbench import losses
    from rcvbench.backends import count_parameters
    from rcvbench.models import build_model
    from rcvbench.steps import STEP_LOSSES

    seg_batch, reg_batch = _batches(samples, cfg, device)
    variant = losses.variant_of(cfg.loss)
    item_s = seconds / (4 * max(1, len(backends)))
    rows = []
    for name in backends:
        row: dict[str, Any] = {
            "backend": name,
            "paper_params_m": PAPER_PARAMS_M.get(name),
            "paper_time_h": PAPER_HOURS.get(name),
        }
        if deadline.left() < -OVERRUN * deadline.budget_s:
            row["status"] = f"skipped: {100 * OVERRUN:.0f} % past --budget-s"
            rows.append(row)
            continue
        cfg_b = replace(cfg, model=replace(cfg.model, backend=name))
        torch.manual_seed(0)
        model = build_model(cfg_b, object_diameter=float(samples.model.diameter)).to(device)
        for network, batch in (("ed_s", seg_batch), ("ed_m", reg_batch)):
            module = model.networks()[network]
            row[f"{network}_params_m"] = count_parameters(module) / 1e6
            optimizer = torch.optim.Adam(module.parameters(), lr=cfg.train.lr)

            def forward(model=model, network=network, batch=batch):
                with torch.no_grad():
                    if network == "ed_s":
                        return model.segment(batch["points"])
                    return model.regress_voters(batch["fg_points"], batch["fg_valid"])[0]

            def train_step(model=model, network=network, batch=batch, optimizer=optimizer):
                loss, _ = STEP_LOSSES[network](model, batch, variant, 0.8, 0.2)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()

            for kind, fn, train_mode in (("forward", forward, False), ("train", train_step, True)):
                module.train(train_mode)
                key = f"{network}_{kind}"
                try:
                    row[key] = timed_runs(fn, device, item_s, mode.max_reps)
                except Exception as e:  # OOM is a result; anything else a failure
                    peak = peak_gib(device)
                    status = "oom" if is_oom(e) else "error"
                    row[key] = {"status": status, "detail": f"{type(e).__name__}: {e}"[:300]}
                    row[key].update(peak)
                    if status == "oom":
                        optimizer.zero_grad(set_to_none=True)
                free_memory(device)
                log(f"  bench {name} {key}: {_item_text(row[key])}")
            del optimizer
        del model
        free_memory(device)
        rows.append(row)
    return rows


def _item_text(item: dict) -> str:
    if "status" in item:
        return f"{item['status']} ({item.get('detail', '')[:120]})"
    mem = f", peak {item['peak_gib']:.2f} GiB" if item.get("peak_gib") is not None else ""
    return f"{item['ms']:.1f} ms x{item['reps'] or 'warm-up only'}{mem}"


def bench_voting(samples, cfg: Config, device: torch.device, mode: Mode) -> dict[str, Any]:
    """Radial voting of one sample's GT voters with radii + 5 mm noise, CPU and device."""
    from rcvbench import voting

    s = samples[0]
    valid = s["fg_valid"].bool()
    voters = s["fg_points"][valid]
    g = torch.Generator().manual_seed(17)
    radii = (s["radii"][valid] + 0.005 * torch.randn(s["radii"][valid].shape, generator=g)).clamp(0)
    out: dict[str, Any] = {"voters": int(valid.sum()), "rho": cfg.voting.rho, "noise_m": 0.005}
    if len(voters) < 3:
        return {**out, "status": "skipped: fewer than 3 voters in the first sample"}
    for name, dev in (("cpu", torch.device("cpu")), ("device", device)):
        v, r = voters.to(dev), radii.to(dev)
        try:
            out[name] = timed_runs(
                lambda v=v, r=r: voting.vote(v, r, cfg.voting.rho), dev, 2.0, mode.max_reps
            )
        except RcvbenchError as e:  # e.g. the grid is over voxel_budget
            out[name] = {"status": "error", "detail": str(e)[:300]}
    return out
