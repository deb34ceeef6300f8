"""Training: losses go down, exact resume, checkpoint refusal, files, both architectures.

Most tests train a tiny per-point MLP (a test-only stand-in for a backend) on a fake
dataset of sample dicts with the shapes ``data.samples`` gives, so they take a second or
two; the end-to-end test at the bottom runs the real pipeline on the ``ci`` preset.
"""

from __future__ import annotations

import collections
import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from torch.utils.data import Dataset

from rcvbench import aside, config, losses, models, runs, steps, train, validation
from rcvbench.data.cloud import normalise
from rcvbench.data.samples import collate
from rcvbench.errors import CheckpointError, ConfigError, DatasetError

N, M, K = 96, 24, 3


def fake_sample(i: int) -> dict[str, torch.Tensor]:
    """A box on a plane in front of the camera, with the fields of data.samples."""
    g = np.random.default_rng(i)
    n_fg = 20 + i % 3  # fewer than M: the voters are padded
    plane = np.c_[g.uniform(-0.3, 0.3, (N - n_fg, 2)), np.full(N - n_fg, 1.0)]
    centre = np.array([0.05 * (i % 4), -0.02, 0.95])
    box = centre + g.uniform(-0.04, 0.04, (n_fg, 3))
    points_cam = np.concatenate([plane, box]).astype(np.float32)
    labels = np.r_[np.zeros(N - n_fg), np.ones(n_fg)].astype(np.float32)
    valid = np.ones(N, bool)
    valid[:2] = False  # two padding points
    points_cam[:2] = 0
    points, norm = normalise(points_cam, valid)
    fg_index = np.full(M, -1, np.int64)
    fg_index[:n_fg] = np.arange(N - n_fg, N)
    fg_valid = fg_index >= 0
    fg_points = np.zeros((M, 3), np.float32)
    fg_points[fg_valid] = points_cam[fg_index[fg_valid]]
    keypoints_model = np.array([[0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]], np.float32)
    keypoints_cam = (keypoints_model + centre).astype(np.float32)
    radii = np.linalg.norm(fg_points[:, None] - keypoints_cam[None], axis=2).astype(np.float32)
    radii[~fg_valid] = 0
    arrays = dict(
        points=points,
        points_cam=points_cam,
        point_valid=valid,
        labels=labels,
        norm_center=norm.center,
        norm_scale=np.float32(norm.scale),
        fg_points=fg_points,
        fg_valid=fg_valid,
        fg_index=fg_index,
        radii=radii,
        keypoints_cam=keypoints_cam,
        keypoints_model=keypoints_model,
        R=np.eye(3, dtype=np.float32),
        t=centre.astype(np.float32),
        obj_id=np.int64(1),
        scene_id=np.int64(0),
        im_id=np.int64(i),
    )
    return {k: torch.as_tensor(np.asarray(v)) for k, v in arrays.items()}


class FakeSamples(Dataset):
    def __init__(self, n: int):
        self.samples = [fake_sample(i) for i in range(n)]

    def __len__(self):
        return len(self.samples)

    def __getitem__(self, i):
        return self.samples[i]


def fake_source(n: int = 10):
    cache = {}

    def source(split, obj_id):
        return cache.setdefault((split, obj_id), FakeSamples(n))

    return source


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny networks run fastest on one thread on a loaded machine; train() sets the
    count from the config, so restore the session's afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def small_cfg(**train_overrides) -> config.Config:
    cfg = config.preset("ci")
    settings = dict(
        epochs=3, lr=1e-2, lr_step_epochs=2, batch_seg=4, batch_reg=3, threads=1, device="cpu"
    )
    tr = replace(cfg.train, **{**settings, **train_overrides})
    return replace(
        cfg,
        train=tr,
        data=replace(cfg.data, n_points=N, n_foreground=M),
        loss=replace(cfg.loss, alpha_beta_switch_epoch=1),
    )


class Interrupt(Exception):
    pass


class Recorder:
    """Collects what train() logs; optionally raises at one (network, step)."""

    def __init__(self, stop_at: tuple[str, int] | None = None):
        self.steps, self.epochs, self.stop_at = [], [], stop_at

    def log_step(self, step, network, **scalars):
        if self.stop_at == (network, step):
            raise Interrupt
        self.steps.append((step, network, scalars))

    def log_epoch(self, epoch, network, **scalars):
        self.epochs.append((epoch, network, scalars))


def _last_weights(run_dir, networks):
    return {
        n: torch.load(runs.checkpoint_path(run_dir, 1, n, "last"), weights_only=True)["model"]
        for n in networks
    }


def test_loss_goes_down_over_a_few_steps(mlp_backend):
    torch.manual_seed(0)
    cfg = small_cfg()
    variant = train.losses.loss_variant("Lr+Lbce")
    batch = collate([fake_sample(i) for i in range(4)])
    for network in ("ed_s", "ed_m"):
        model = models.build_model(cfg)
        opt = torch.optim.Adam(model.networks()[network].parameters(), lr=1e-2)
        history = []
        for _ in range(60):
            loss, _ = steps.STEP_LOSSES[network](model, batch, variant, 0.8, 0.2)
            opt.zero_grad()
            loss.backward()
            opt.step()
            history.append(loss.item())
        assert history[-1] < 0.6 * history[0], (network, history[0], history[-1])


@pytest.mark.parametrize("architecture", ["cascade", "parallel"])
def test_validation_scores_each_batch_from_the_forward_of_its_loss(mlp_backend, architecture):
    """One forward per validation batch, and the scores a second forward would give."""
    from rcvbench import metrics
    from rcvbench.models import gather_points

    torch.manual_seed(0)
    cfg = small_cfg()
    cfg = replace(cfg, model=replace(cfg.model, architecture=architecture))
    model = models.build_model(cfg).eval()
    variant = train.losses.loss_variant("Lr+Lbce")
    val_set = FakeSamples(5)
    networks = ["ed_s", "ed_m"] if architecture == "cascade" else ["ed_sm"]
    calls = collections.Counter()

    def counting(name, real):
        def counted(*args, **kwargs):
            calls.update([name])
            return real(*args, **kwargs)

        return counted

    for name in ("segment", "regress_voters", "forward"):
        if hasattr(model, name):
            setattr(model, name, counting(name, getattr(model, name)))
    cpu = torch.device("cpu")
    for network in networks:
        calls.clear()
        out = validation.validate(model, network, val_set, cfg, cpu, variant, 0.8, 0.2, 2)
        assert sum(calls.values()) == 3  # batches of 2, 2 and 1
        batch = collate([val_set[i] for i in range(5)])
        with torch.no_grad():
            if network == "ed_m":
                pred, scale = model.regress_voters(batch["fg_points"], batch["fg_valid"])
                radii_m = pred * scale[:, None, None]
            else:
                logits = model(batch["points"])[0] if network == "ed_sm" else None
                logits = model.segment(batch["points"]) if logits is None else logits
                pred = (torch.sigmoid(logits) >= cfg.train.val_threshold).numpy()
                gt = (batch["labels"] > 0.5).numpy()
                valid = batch["point_valid"].bool().numpy()
                mious = [metrics.miou(pred[b][valid[b]], gt[b][valid[b]]) for b in range(5)]
                assert out["val_miou"] == pytest.approx(float(np.mean(mious)), abs=1e-12)
            if network == "ed_sm":
                radii = model(batch["points"])[1]
                radii_m = gather_points(radii, batch["fg_index"]) * batch["norm_scale"].reshape(
                    -1, 1, 1
                )
        if network != "ed_s":
            masks = [batch["fg_valid"][b].bool() for b in range(5)]
            pairs = [(batch["radii"][b][m], radii_m[b][m]) for b, m in enumerate(masks)]
            want = validation.radius_scores(pairs, cfg.train.val_rho)["val_vcs"]
            assert out["val_vcs"] == pytest.approx(want, abs=1e-6)


def test_parallel_step_loss_goes_down(mlp_backend):
    torch.manual_seed(0)
    cfg = replace(small_cfg(), model=replace(config.preset("ci").model, architecture="parallel"))
    model = models.build_model(cfg)
    batch = collate([fake_sample(i) for i in range(4)])
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    first = last = None
    for _ in range(30):
        loss, parts = steps.parallel_step(model, batch, losses.VARIANTS["Ls"], 0.8, 0.2)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = loss.item() if first is None else first
        last = loss.item()
    assert set(parts) == {"seg", "l_eps", "l_p"} and last < 0.5 * first


def test_resumed_training_ends_with_the_same_weights(mlp_backend, tmp_path):
    cfg = small_cfg()
    source = fake_source()
    train.train(cfg, tmp_path / "straight", dataset=source, progress=False)

    # Interrupt ED_M in the middle of its second epoch (steps are counted from 1).
    n_batches = int(np.ceil(9 / cfg.train.batch_reg))  # 10 samples, 1 held out
    with pytest.raises(Interrupt):
        train.train(
            cfg,
            tmp_path / "resumed",
            dataset=source,
            progress=False,
            recorder=Recorder(stop_at=("obj_000001/ed_m", n_batches + 2)),
        )
    state = torch.load(
        runs.checkpoint_path(tmp_path / "resumed", 1, "ed_m", "last"), weights_only=True
    )
    assert state["epoch"] == 0
    torch.manual_seed(12345)  # a fresh process would have some other RNG state
    np.random.seed(7)
    result = train.train(cfg, tmp_path / "resumed", dataset=source, progress=False)

    a = _last_weights(tmp_path / "straight", ("ed_s", "ed_m"))
    b = _last_weights(tmp_path / "resumed", ("ed_s", "ed_m"))
    for network in a:
        assert a[network].keys() == b[network].keys()
        for name in a[network]:
            assert torch.equal(a[network][name], b[network][name]), (network, name)
    drop = lambda rows: [{k: v for k, v in r.items() if "seconds" not in k} for r in rows]  # noqa: E731
    straight = json.loads((tmp_path / "straight" / "history.json").read_text())
    assert drop(result.history[1]["ed_m"]) == drop(straight["obj_000001"]["ed_m"])


def test_recompute_batch_norm_gives_the_average_batch_statistics_at_the_current_weights():
    torch.manual_seed(0)
    module = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.BatchNorm1d(4)).eval()
    weights = {k: v.clone() for k, v in module.named_parameters()}
    batches = [torch.randn(6, 3) * (1 + i) + i for i in range(5)]
    validation.recompute_batch_norm(module, module, batches)
    bn = module[1]
    with torch.no_grad():
        outputs = [module[0](b) for b in batches]
    assert torch.allclose(bn.running_mean, torch.stack([o.mean(0) for o in outputs]).mean(0))
    assert torch.allclose(bn.running_var, torch.stack([o.var(0) for o in outputs]).mean(0))
    assert bn.momentum == 0.1 and int(bn.num_batches_tracked) == len(batches)
    for k, v in weights.items():
        assert torch.equal(module.state_dict()[k], v), k


class PointMLPWithNorm(torch.nn.Module):
    """A backend stand-in with a BatchNorm layer (conftest's PointMLP has none)."""

    def __init__(self, in_channels: int, out_channels: int, width: int = 8):
        super().__init__()
        self.local = torch.nn.Linear(3 + in_channels, width)
        self.norm = torch.nn.BatchNorm1d(width)
        self.head = torch.nn.Linear(width, out_channels)

    def forward(self, xyz, features=None):
        x = xyz if features is None else torch.cat([xyz, features], -1)
        h = self.local(x)
        h = self.norm(h.reshape(-1, h.shape[-1])).reshape(h.shape).relu()
        return self.head(h)


def test_batch_norm_statistics_at_each_validation_resume_exactly(monkeypatch, tmp_path):
    monkeypatch.setattr(
        models, "build_backend", lambda n, cin, cout, *a, **k: PointMLPWithNorm(cin, cout)
    )
    source = fake_source()
    runs_of = {}
    cases = {"plain": 0, "straight": 2, "resumed": 2, "epoch_straight": 2, "epoch_resumed": 2}
    for name, bn_batches in cases.items():
        source_of = "epoch" if name.startswith("epoch") else "seeded"
        cfg = small_cfg(bn_batches=bn_batches, bn_source=source_of)
        if name.endswith("resumed"):  # interrupted in ED_S's second epoch, then resumed
            with pytest.raises(Interrupt):
                train.train(
                    cfg,
                    tmp_path / name,
                    dataset=source,
                    progress=False,
                    recorder=Recorder(stop_at=("obj_000001/ed_s", 4)),
                )
        train.train(cfg, tmp_path / name, dataset=source, progress=False)
        runs_of[name] = _last_weights(tmp_path / name, ("ed_s", "ed_m"))
    mean = "norm.running_mean"
    for network in ("ed_s", "ed_m"):
        for prefix in ("", "epoch_"):
            straight = runs_of[f"{prefix}straight"][network]
            resumed = runs_of[f"{prefix}resumed"][network]
            assert all(torch.equal(straight[k], resumed[k]) for k in straight), network
            assert not torch.equal(straight[mean], runs_of["plain"][network][mean]), network


def test_batch_norm_from_the_epoch_reuses_its_last_training_batches(monkeypatch, tmp_path):
    # train.bn_source = "epoch": the statistics come from the very batches the epoch ended
    # on (their neighbour structure is in the ops cache), not from new draws
    monkeypatch.setattr(
        models, "build_backend", lambda n, cin, cout, *a, **k: PointMLPWithNorm(cin, cout)
    )
    seen, reestimates, inside = [], [], []
    real = train.recompute_batch_norm

    def spy(module, forward, batches):
        batches = list(batches)
        reestimates.append((list(seen), batches))
        inside.append(True)
        try:
            real(module, forward, batches)
        finally:
            inside.pop()

    def recording(step_loss):
        def step(model, batch, *args):
            if not inside:  # a training (or validation) step, not the re-estimate's
                seen.append(batch)
            return step_loss(model, batch, *args)

        return step

    monkeypatch.setattr(train, "recompute_batch_norm", spy)
    for network, step_loss in list(steps.STEP_LOSSES.items()):
        monkeypatch.setitem(steps.STEP_LOSSES, network, recording(step_loss))
    monkeypatch.setattr(train, "_bn_draws", lambda *a: pytest.fail("drew new batches"))
    # ED_S from its own count (train.seg_bn_batches), ED_M from train.bn_batches
    cfg = small_cfg(bn_batches=2, seg_bn_batches=1, bn_source="epoch")
    train.train(cfg, tmp_path / "run", dataset=fake_source(), progress=False)
    epochs = cfg.train.epochs
    assert [len(b) for _, b in reestimates] == [1] * epochs + [2] * epochs  # ED_S, then ED_M
    for before, batches in reestimates:
        assert all(b is s for b, s in zip(batches, before[-len(batches) :]))


def test_step_budgets_are_honoured_per_network_and_resumable(mlp_backend, tmp_path):
    cfg = small_cfg(
        epochs=3,
        seg_steps=7,
        reg_steps=4,
        batch_reg=2,
        reg_frames=5,
        seg_val_samples=2,
        reg_val_samples=2,
    )
    rec = Recorder()
    result = train.train(
        cfg, tmp_path / "straight", dataset=fake_source(), progress=False, recorder=rec
    )
    steps = {
        n: [s for s, name, _ in rec.steps if name == f"obj_000001/{n}"] for n in ("ed_s", "ed_m")
    }
    assert steps["ed_s"] == list(range(1, 8)) and steps["ed_m"] == list(range(1, 5))
    # an epoch is a third of the budget: 7 steps -> 2, 2, 3 and 4 -> 1, 1, 2
    assert [r["step"] for r in result.history[1]["ed_s"]] == [2, 4, 7]
    assert [r["step"] for r in result.history[1]["ed_m"]] == [1, 2, 4]
    # interrupted in ED_M's last epoch, resumed: same weights, same history
    with pytest.raises(Interrupt):
        train.train(
            cfg,
            tmp_path / "resumed",
            dataset=fake_source(),
            progress=False,
            recorder=Recorder(stop_at=("obj_000001/ed_m", 3)),
        )
    resumed = train.train(cfg, tmp_path / "resumed", dataset=fake_source(), progress=False)
    a = _last_weights(tmp_path / "straight", ("ed_s", "ed_m"))
    b = _last_weights(tmp_path / "resumed", ("ed_s", "ed_m"))
    assert all(torch.equal(a[n][k], b[n][k]) for n in a for k in a[n])
    assert [r["step"] for r in resumed.history[1]["ed_m"]] == [1, 2, 4]


def test_a_budget_draws_its_frames_and_validation_subset_once():
    cfg = small_cfg(epochs=2, reg_steps=4, reg_frames=3, seg_val_samples=3, reg_val_samples=2)
    assert train.Budget.of(cfg, "ed_s").val_samples == 3  # each network its own subset
    budget = train.Budget.of(cfg, "ed_m")
    frames = budget.training_frames(list(range(9)))
    assert list(frames) == [0, 4, 8]
    val = budget.validation_subset(list(range(10, 20)), cfg.seed, 1)
    assert len(val) == 2 and list(val) == list(
        budget.validation_subset(list(range(10, 20)), cfg.seed, 1)
    )
    assert budget.epoch_samples(3) == [2 * cfg.train.batch_reg] * 2
    assert train.Budget.of(cfg, "ed_s").epoch_samples(9) == [9, 9]  # no steps: passes
    with pytest.raises(ConfigError, match="train.reg_steps"):
        config.from_dict({"train": {"reg_steps": 1}}, base=cfg)


def test_history_checkpoints_and_config_are_written(mlp_backend, tmp_path):
    cfg = small_cfg()
    rec = Recorder()
    result = train.train(cfg, tmp_path, dataset=fake_source(), progress=False, recorder=rec)
    history = json.loads((tmp_path / "history.json").read_text())["obj_000001"]
    assert set(history) == {"ed_s", "ed_m"}
    for network, rows in history.items():
        assert [r["epoch"] for r in rows] == [0, 1, 2]
        # lr x0.1 every 2 epochs; alpha/beta switch after epoch 1
        assert [r["lr"] for r in rows] == pytest.approx([1e-2, 1e-2, 1e-3])
        assert [(r["alpha"], r["beta"]) for r in rows] == [(0.8, 0.2), (0.2, 0.8), (0.2, 0.8)]
        assert all(np.isfinite(r["train_loss"]) and np.isfinite(r["val_loss"]) for r in rows)
        state = torch.load(runs.checkpoint_path(tmp_path, 1, network, "best"), weights_only=True)
        assert state["network_id"] == runs.network_id(cfg, network)
        assert set(state) >= {"model", "optimizer", "scheduler", "epoch", "rng"}
    assert all(0 <= r["val_miou"] <= 1 for r in history["ed_s"])
    assert all(0 <= r["val_vcs"] <= 1 for r in history["ed_m"])
    assert config.load(tmp_path / "config.toml") == cfg
    assert result.checkpoints[1]["ed_m"] == runs.checkpoint_path(tmp_path, 1, "ed_m", "best")
    # the recorder saw every step and epoch of both networks, with plain float scalars
    assert {n for _, n, _ in rec.epochs} == {"obj_000001/ed_s", "obj_000001/ed_m"}
    assert len(rec.epochs) == 6
    assert {"loss", "lr", "l_eps", "l_p"} <= set(rec.steps[-1][2])
    assert all(isinstance(v, float) for _, _, s in rec.epochs for v in s.values())


def test_training_runs_on_its_threads_and_gives_the_callers_count_back(mlp_backend, tmp_path):
    seen = []

    class Threads(Recorder):
        def log_step(self, step, network, **scalars):
            seen.append(torch.get_num_threads())

    train.train(small_cfg(epochs=1, threads=2), tmp_path, fake_source(), False, False, Threads())
    assert set(seen) == {2}
    assert torch.get_num_threads() == 1  # one_thread's
    with pytest.raises(Interrupt):  # also when training stops with an error
        stop = Recorder(stop_at=("obj_000001/ed_s", 1))
        train.train(small_cfg(threads=2), tmp_path / "stopped", fake_source(), True, False, stop)
    assert torch.get_num_threads() == 1


def test_best_checkpoint_is_the_best_validation_epoch(mlp_backend, tmp_path):
    cfg = small_cfg(epochs=4)
    result = train.train(cfg, tmp_path, dataset=fake_source(), progress=False)
    for network, rows in result.history[1].items():
        best = torch.load(runs.checkpoint_path(tmp_path, 1, network, "best"), weights_only=True)
        assert best["epoch"] == validation.best_row(rows)["epoch"]
    rows = [
        {"epoch": 0, "score": float("nan"), "val_loss": 1.0},
        {"epoch": 1, "score": 0.2, "val_loss": 3.0},
        {"epoch": 2, "score": 0.2, "val_loss": 2.0},
        {"epoch": 3, "score": 0.2, "val_loss": 2.0},
    ]
    assert validation.best_row(rows)["epoch"] == 2


def test_a_kill_at_any_checkpoint_write_resumes_to_the_same_best(
    mlp_backend, tmp_path, monkeypatch
):
    cfg = small_cfg()
    source = fake_source()
    straight = train.train(cfg, tmp_path / "straight", dataset=source, progress=False)
    writes = []
    real_save = runs.save_checkpoint
    monkeypatch.setattr(runs, "save_checkpoint", lambda s, p: (writes.append(p), real_save(s, p)))
    train.train(cfg, tmp_path / "count", dataset=source, progress=False)
    monkeypatch.setattr(runs, "save_checkpoint", real_save)

    for k in range(len(writes)):  # the process dies just before its k-th checkpoint write
        run_dir, calls = tmp_path / f"killed_{k}", []

        def dying_save(state, path, calls=calls, k=k):
            if len(calls) == k:
                raise Interrupt
            calls.append(path)
            real_save(state, path)

        monkeypatch.setattr(runs, "save_checkpoint", dying_save)
        with pytest.raises(Interrupt):
            train.train(cfg, run_dir, dataset=source, progress=False)
        monkeypatch.setattr(runs, "save_checkpoint", real_save)
        litter = runs.checkpoint_path(run_dir, 1, "ed_s", "last").parent / ".ed_s_last.pt.x.tmp"
        litter.parent.mkdir(parents=True, exist_ok=True)
        litter.write_bytes(b"")  # what a SIGKILL inside atomic_write_bytes leaves
        train.train(cfg, run_dir, dataset=source, progress=False)
        assert not litter.exists()
        for network, rows in straight.history[1].items():
            want = torch.load(straight.checkpoints[1][network], weights_only=True)
            got = torch.load(runs.checkpoint_path(run_dir, 1, network, "best"), weights_only=True)
            assert got["epoch"] == want["epoch"] == validation.best_row(rows)["epoch"], (k, network)
            for name in want["model"]:
                assert torch.equal(got["model"][name], want["model"][name]), (k, network, name)


def test_checkpoint_from_another_config_is_refused(mlp_backend, tmp_path):
    cfg = small_cfg(epochs=1)
    train.train(cfg, tmp_path, dataset=fake_source(), progress=False)
    other = replace(cfg, train=replace(cfg.train, lr=5e-3))
    with pytest.raises(CheckpointError) as err:
        train.train(other, tmp_path, dataset=fake_source(), progress=False)
    message = str(err.value)
    assert "_last.pt" in message
    named = [n for n in ("ed_s", "ed_m") if f"{n}_last.pt" in message]
    assert [n for n in named if runs.network_id(cfg, n) in message] == named
    assert [n for n in named if runs.network_id(other, n) in message] == named
    # nothing of the refused run was written
    assert config.load(tmp_path / "config.toml") == cfg
    # the device, thread count, run name and object list are not part of the training config
    same = replace(
        cfg,
        train=replace(cfg.train, threads=2),
        name="again",
        data=replace(cfg.data, objects=(1, 2)),
    )
    assert runs.training_id(same) == runs.training_id(cfg)
    train.train(same, tmp_path, dataset=fake_source(), progress=False)
    # --no-resume starts over instead
    train.train(other, tmp_path, dataset=fake_source(), progress=False, resume=False)


def test_cli_preset_flag_replaces_the_files_preset(tmp_path):
    from rcvbench import cli

    toml = tmp_path / "c.toml"
    toml.write_text('preset = "ci"\n[train]\nepochs = 7\n')
    args = cli.build_parser().parse_args(["train", "--config", str(toml), "--preset", "medium"])
    cfg = cli._train_config(args)
    assert cfg.preset == "medium" and cfg.train.epochs == 7
    assert cfg.data.n_points == config.preset("medium").data.n_points
    args = cli.build_parser().parse_args(["train", "--preset", "ci"])
    assert cli._train_config(args) == config.preset("ci")
    assert cli.main(["train"]) == 2


def test_a_corrupt_checkpoint_is_a_checkpoint_error(tmp_path):
    path = tmp_path / "ed_s_last.pt"
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="ed_s_last.pt"):
        runs.load_checkpoint(path, config.preset("ci"), "ed_s")


def test_parallel_trains_one_network_scored_by_miou_and_vcs(mlp_backend, tmp_path):
    cfg = small_cfg(epochs=2)
    cfg = replace(cfg, model=replace(cfg.model, architecture="parallel"))
    result = train.train(cfg, tmp_path, dataset=fake_source(), progress=False)
    rows = result.history[1]["ed_sm"]
    assert list(result.history[1]) == ["ed_sm"] and len(rows) == 2
    assert {"val_miou", "val_vcs", "score"} <= set(rows[0])
    model = runs.load_trained(cfg, tmp_path, 1, device="cpu")
    assert isinstance(model, models.Parallel) and not model.training


def test_load_trained_gives_the_best_weights_in_eval_mode(mlp_backend, tmp_path):
    cfg = small_cfg(epochs=2)
    train.train(cfg, tmp_path, dataset=fake_source(), progress=False)
    model = runs.load_trained(cfg, tmp_path, 1, device="cpu")
    best = torch.load(runs.checkpoint_path(tmp_path, 1, "ed_m", "best"), weights_only=True)
    assert not model.training
    for name, value in model.reg_net.state_dict().items():
        assert torch.equal(value, best["model"][name])
    pred = model.predict(fake_sample(0), torch.Generator().manual_seed(0), threshold=0.0)
    assert pred.radii.shape == (1, M, K) and torch.isfinite(pred.radii).all()


def test_load_trained_restores_the_object_scale_ed_m_was_trained_at(mlp_backend, tmp_path):
    class WithModel(FakeSamples):
        model = type("Obj", (), {"diameter": 0.3})()

    source = fake_source()

    def with_model(split, obj_id):
        ds = WithModel(1)
        ds.samples = source(split, obj_id).samples
        return ds

    cfg = small_cfg(epochs=1)
    train.train(cfg, tmp_path, dataset=with_model, progress=False)
    assert torch.load(runs.checkpoint_path(tmp_path, 1, "ed_m", "best"))["voter_scale"] == 0.15
    assert float(runs.load_trained(cfg, tmp_path, 1, device="cpu").voter_scale) == 0.15


def test_a_checkpoint_from_an_older_training_version_is_refused(mlp_backend, tmp_path, monkeypatch):
    cfg = small_cfg(epochs=1)
    monkeypatch.setitem(config.SCOPE_VERSIONS, "ed_s", config.SCOPE_VERSIONS["ed_s"] - 1)
    train.train(cfg, tmp_path, dataset=fake_source(), progress=False)
    monkeypatch.undo()
    with pytest.raises(CheckpointError, match="older rcvbench"):
        runs.load_trained(cfg, tmp_path, 1, device="cpu")


def test_an_object_without_samples_is_a_dataset_error(mlp_backend, tmp_path):
    with pytest.raises(DatasetError, match="object 1"):
        train.train(
            small_cfg(), tmp_path, dataset=lambda split, obj: FakeSamples(0), progress=False
        )


def test_validation_split_is_seeded_and_disjoint():
    cfg = small_cfg()
    tr, va = train.split_train_val(FakeSamples(10), cfg, 1)
    assert len(va) == 1 and len(tr) == 9
    assert not set(tr.indices) & set(va.indices)
    tr2, va2 = train.split_train_val(FakeSamples(10), cfg, 1)
    assert tr.indices == tr2.indices
    one = FakeSamples(1)
    assert train.split_train_val(one, cfg, 1) == (one, one)


# --- the real data path: synthetic BOP dataset -> ObjectSamples -> train, through the CLI ----


def test_cli_trains_on_a_generated_dataset_and_resumes(mlp_backend, tmp_path, capsys):
    from rcvbench import cli

    toml = tmp_path / "run.toml"
    toml.write_text('preset = "ci"\nname = "cli"\n[train]\nepochs = 1\nthreads = 1\n')
    out = tmp_path / "run"
    assert cli.main(["train", "--config", str(toml), "--out", str(out), "--quiet"]) == 0
    assert (out / "dataset" / "synth_info.json").exists()
    history = json.loads((out / "history.json").read_text())
    assert [len(history["obj_000001"][n]) for n in ("ed_s", "ed_m")] == [1, 1]
    assert "obj 1 ed_m: best epoch 0" in capsys.readouterr().out
    before = runs.checkpoint_path(out, 1, "ed_m", "last").stat().st_mtime_ns

    # Run again: everything is done, nothing is retrained or regenerated.
    assert cli.main(["train", "--config", str(toml), "--out", str(out), "--quiet"]) == 0
    assert runs.checkpoint_path(out, 1, "ed_m", "last").stat().st_mtime_ns == before

    # A config whose training differs is refused on one line, exit status 2.
    toml.write_text('preset = "ci"\nname = "cli"\n[train]\nepochs = 1\nlr = 0.5\n')
    assert cli.main(["train", "--config", str(toml), "--out", str(out), "--quiet"]) == 2
    assert "belongs to another config" in capsys.readouterr().err

    # An object the dataset does not have is a DatasetError, also exit status 2.
    toml.write_text(f'preset = "ci"\n[data]\nroot = "{out / "dataset"}"\nobjects = [99]\n')
    assert cli.main(["train", "--config", str(toml), "--out", str(tmp_path / "r2"), "--quiet"]) == 2
    assert "99" in capsys.readouterr().err


def test_samples_without_foreground_are_masked_not_fatal(mlp_backend):
    """A frame whose N points hold no GT voter (fg_valid all False) adds nothing to L_r, and
    a batch of only such frames makes no step."""
    cfg = small_cfg()
    model = models.build_model(cfg)
    variant = train.losses.loss_variant("Lr+Lbce")
    samples = [fake_sample(i) for i in range(3)]
    empty = dict(
        samples[0],
        fg_valid=torch.zeros(M, dtype=torch.bool),
        fg_points=torch.zeros(M, 3),
        radii=torch.zeros(M, K),
    )
    mixed, _ = steps.reg_step(model, collate(samples[1:] + [empty]), variant, 0.8, 0.2)
    alone, _ = steps.reg_step(model, collate(samples[1:]), variant, 0.8, 0.2)
    assert mixed.item() == pytest.approx(alone.item(), rel=1e-6)
    none, parts = steps.reg_step(model, collate([empty, empty]), variant, 0.8, 0.2)
    assert none.item() == 0.0 and not none.requires_grad


# --- ED_M beside ED_S ----------------------------------------------------------------------


def _ci_run(threads: int, epochs: int = 1) -> config.Config:
    # the real ci networks: the second process builds its own, so mlp_backend cannot reach it
    cfg = config.preset("ci")
    return replace(cfg, train=replace(cfg.train, epochs=epochs, threads=threads, device="cpu"))


def test_ed_m_beside_ed_s_ends_with_the_weights_of_training_them_in_turn(tmp_path, monkeypatch):
    started = []

    class Spied(aside.Aside):
        def __init__(self, label, function, *args):
            super().__init__(label, function, *args)
            started.append((args[-2], self._process.pid))

    monkeypatch.setattr(train, "Aside", Spied)
    in_turn = train.train(_ci_run(threads=1), tmp_path / "in_turn", progress=False)
    assert not started
    log = Recorder()
    beside = train.train(_ci_run(threads=2), tmp_path / "beside", progress=False, recorder=log)
    assert [network for network, _ in started] == ["ed_m"]
    # ED_S here on 1 thread, ED_M in the second process on 1: both as in turn on 1 thread
    for network in ("ed_s", "ed_m"):
        a, b = (_last_weights(r.run_dir, [network])[network] for r in (in_turn, beside))
        assert all(torch.equal(a[k], b[k]) for k in a), network
    timeless = lambda rows: [{k: v for k, v in r.items() if "seconds" not in k} for r in rows]  # noqa: E731
    for network in ("ed_s", "ed_m"):
        assert timeless(beside.history[1][network]) == timeless(in_turn.history[1][network])
    assert {n for _, n, _ in log.steps} == {"obj_000001/ed_s", "obj_000001/ed_m"}
    assert [e for e, n, _ in log.epochs if n.endswith("ed_m")] == [0]  # replayed from there
    history = json.loads((beside.run_dir / "history.json").read_text())
    assert list(history["obj_000001"]) == ["ed_s", "ed_m"]
    assert torch.get_num_threads() == 1  # one_thread's, given back


def test_a_failure_in_the_second_process_is_raised_here(tmp_path):
    cfg = _ci_run(threads=2)
    train.train(cfg, tmp_path, progress=False)  # a generated dataset to point at
    job = (cfg, tmp_path, None, None, 99, "ed_m", True)  # no obj 99 there
    failing = aside.Aside("obj_000099/ed_m", train._fit_aside, *job)
    try:
        with pytest.raises(DatasetError, match="99"):
            failing.result()
    finally:
        failing.close()
    job = (cfg, tmp_path / "elsewhere", None, None, 1, "ed_m", True)
    killed = aside.Aside("obj_000001/ed_m", train._fit_aside, *job)
    killed._process.kill()
    with pytest.raises(RuntimeError, match="obj_000001/ed_m: its process ended without"):
        killed.result()
    killed.close()
    assert not killed._job.exists()


def test_ed_m_trains_in_turn_where_a_second_process_cannot_help(mlp_backend, tmp_path):
    model = models.build_model(small_cfg())
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    off = small_cfg(threads=2, side_process=False)
    assert train._side_network(small_cfg(threads=2), model, cpu, None, 2) == "ed_m"
    assert train._side_network(off, model, cpu, None, 2) is None  # switched off
    assert train._side_network(small_cfg(), model, cpu, None, 1) is None  # one thread
    assert train._side_network(small_cfg(), model, cuda, None, 2) is None  # on a GPU
    assert train._side_network(small_cfg(), model, cpu, fake_source(), 2) is None  # a callable

    class Unpicklable:
        frame_keys = None

        def __reduce__(self):
            raise TypeError("held open")

    assert train._side_network(small_cfg(), model, cpu, Unpicklable(), 2) is None
    parallel = models.build_model(
        replace(small_cfg(), model=replace(small_cfg().model, architecture="parallel"))
    )
    assert train._side_network(small_cfg(), parallel, cpu, None, 2) is None  # one network


@pytest.mark.parametrize(
    ("architecture", "field", "warns"),
    [
        ("cascade", "seg_precision", True),
        ("cascade", "reg_precision", True),
        ("parallel", "seg_precision", True),
        ("parallel", "reg_precision", False),  # ED_M's field: parallel trains no ED_M
    ],
)
def test_emulated_bfloat16_warns_only_for_a_network_that_trains(
    monkeypatch, recwarn, architecture, field, warns
):
    monkeypatch.setattr(train, "native_bfloat16", lambda device: False)
    cfg = config.preset("ci")
    cfg = replace(cfg, model=replace(cfg.model, architecture=architecture, **{field: "bfloat16"}))
    train.warn_emulated_bfloat16(cfg, torch.device("cpu"))
    messages = [str(w.message) for w in recwarn]
    assert [m for m in messages if f"model.{field}" in m] == (messages if warns else [])
    assert len(messages) == int(warns)
    monkeypatch.setattr(train, "native_bfloat16", lambda device: True)
    train.warn_emulated_bfloat16(cfg, torch.device("cpu"))
    assert len(recwarn) == int(warns)
