"""Cascade and Parallel: shapes, units of the radii, voter sampling, every backend plugs in."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from conftest import PointMLP
from torch import nn

from rcvbench import models
from rcvbench.backends import REGISTRY
from rcvbench.config import preset
from rcvbench.data.cloud import normalise


class Constant(nn.Module):
    """(B, N, 3) -> (B, N, C) filled with ``value`` (one dummy parameter for the device)."""

    def __init__(self, channels: int, value: float):
        super().__init__()
        self.channels, self.value = channels, value
        self.dummy = nn.Parameter(torch.zeros(()))

    def forward(self, xyz, features=None):
        return torch.full((*xyz.shape[:2], self.channels), self.value) + self.dummy


def fake_batch(b=2, n=64, seed=0, fg=20):
    g = torch.Generator().manual_seed(seed)
    points_cam = torch.rand(b, n, 3, generator=g) * 0.4 + torch.tensor([0.0, 0.0, 1.0])
    points, scale = [], []
    for i in range(b):
        p, norm = normalise(points_cam[i].numpy())
        points.append(torch.from_numpy(p))
        scale.append(norm.scale)
    valid = torch.ones(b, n, dtype=torch.bool)
    valid[:, -4:] = False
    return {
        "points": torch.stack(points),
        "points_cam": points_cam,
        "point_valid": valid,
        "norm_scale": torch.tensor(scale, dtype=torch.float32),
    }


def test_normalise_voters_matches_data_cloud_normalise():
    g = torch.Generator().manual_seed(1)
    pts = torch.rand(3, 40, 3, generator=g) * torch.tensor([0.1, 0.3, 0.2]) + 0.5
    valid = torch.rand(3, 40, generator=g) > 0.3
    got, center, scale = models.normalise_voters(pts, valid)
    for b in range(3):
        ref, norm = normalise(pts[b].numpy(), valid[b].numpy())
        v = valid[b]
        assert np.allclose(got[b][v].numpy(), ref[v.numpy()], atol=1e-6)
        assert np.allclose(center[b].numpy(), norm.center, atol=1e-7)
        assert scale[b].item() == pytest.approx(norm.scale, rel=1e-6)
        # padded rows are copies of valid rows, not zeros at the centre
        valid_rows = {tuple(r) for r in got[b][v].tolist()}
        assert all(tuple(r) in valid_rows for r in got[b][~v].tolist())


def test_normalise_voters_survives_an_empty_cloud():
    pts = torch.rand(2, 8, 3)
    valid = torch.tensor([[True] * 8, [False] * 8])
    out, center, scale = models.normalise_voters(pts, valid)
    assert torch.isfinite(out).all() and scale[1] == 1 and torch.all(out[1] == 0)


def test_a_median_centre_barely_moves_for_a_few_stray_voters():
    # ED_S letting 3 of 40 voters through from a neighbour 0.3 m away moves the box's centre
    # by ~half that; the per-axis median moves by about one voter spacing
    g = torch.Generator().manual_seed(3)
    pts = torch.rand(1, 40, 3, generator=g) * 0.1 + 0.5
    valid = torch.ones(1, 40, dtype=torch.bool)
    stray = pts.clone()
    stray[0, :3] += torch.tensor([0.3, 0.0, 0.0])
    moved = {}
    for centre in ("bbox", "median"):
        _, clean, _ = models.normalise_voters(pts, valid, 0.1, centre)
        _, dirty, _ = models.normalise_voters(stray, valid, 0.1, centre)
        moved[centre] = float((dirty - clean).norm())
    assert moved["bbox"] > 0.1 and moved["median"] < 0.02
    # invalid rows do not count towards the median; an empty cloud stays at 0
    valid[0, 20:] = False
    _, c, _ = models.normalise_voters(pts, valid, 0.1, "median")
    assert torch.allclose(c[0], pts[0, :20].median(dim=0).values)
    none = torch.zeros(1, 40, dtype=torch.bool)
    out, c, _ = models.normalise_voters(pts, none, 0.1, "median")
    assert torch.all(c == 0) and torch.all(out == 0)
    cfg = preset("ci")
    cfg = replace(cfg, model=replace(cfg.model, voter_centre="median"))
    assert models.build_model(cfg).voter_centre == "median"  # ED_M trains and infers so


def test_voters_at_a_fixed_scale_keep_their_metric_shape_whatever_is_visible():
    # ED_M's inputs and targets must not depend on how much of the object is visible: the
    # same surface, half hidden, is only shifted (re-centred), never stretched.
    g = torch.Generator().manual_seed(2)
    pts = torch.rand(1, 40, 3, generator=g) * 0.2 + 0.5
    half = pts[:, :20]
    full_n, _, s_full = models.normalise_voters(pts, torch.ones(1, 40, dtype=torch.bool), 0.1)
    half_n, _, s_half = models.normalise_voters(half, torch.ones(1, 20, dtype=torch.bool), 0.1)
    assert s_full.item() == s_half.item() == pytest.approx(0.1)
    shift = full_n[0, :20] - half_n[0]
    assert torch.allclose(shift, shift[:1].expand_as(shift), atol=1e-5)
    assert torch.allclose(torch.cdist(half_n[0], half_n[0]) * 0.1, torch.cdist(half[0], half[0]))


def test_a_far_false_positive_voter_is_clamped_not_allowed_to_rescale_the_cloud():
    pts = torch.tensor([[[0.0, 0.0, 1.0], [0.02, 0.0, 1.0], [5.0, 0.0, 1.0]]])
    out, _, scale = models.normalise_voters(pts, torch.ones(1, 3, dtype=torch.bool), 0.1)
    assert scale.item() == pytest.approx(0.1)
    assert out.abs().max().item() == pytest.approx(models.VOTER_CLAMP)


def test_the_cascade_regresses_in_object_radii():
    cfg = preset("ci")
    assert float(models.build_model(cfg, object_diameter=0.23).voter_scale) == 0.23 / 2
    assert float(models.build_model(cfg).voter_scale) == models.DEFAULT_VOTER_SCALE


def test_the_object_radius_is_a_buffer_of_the_cascade_not_of_ed_m():
    model = models.build_model(preset("ci"), object_diameter=0.23)
    assert "voter_scale" in dict(model.named_buffers())
    assert float(model.state_dict()["voter_scale"]) == 0.115
    # an ED_M checkpoint holds reg_net's state dict: it loads as it did before the buffer
    assert not any("voter_scale" in k for k in model.reg_net.state_dict())
    other = models.build_model(preset("ci"))
    other.reg_net.load_state_dict(model.reg_net.state_dict())
    other.load_state_dict(model.state_dict())  # the whole cascade carries the radius
    assert float(other.voter_scale) == 0.115


def test_sample_voters_keeps_all_candidates_when_few():
    probs = torch.tensor([[0.9, 0.1, 0.6, 0.7]])
    cand = probs >= 0.5
    index, valid = models.sample_voters(probs, cand, 5)
    assert index.tolist() == [[0, 2, 3, -1, -1]]
    assert valid.tolist() == [[True, True, True, False, False]]


def test_sample_voters_draws_distinct_candidates_in_proportion_to_score():
    n, m = 200, 20
    probs = torch.full((1, n), 0.6)
    probs[0, :10] = 1.0  # ten sure points
    probs[0, 100:] = 0.2  # below threshold: never drawn
    cand = probs >= 0.5
    counts = torch.zeros(n)
    g = torch.Generator().manual_seed(0)
    for _ in range(200):
        index, valid = models.sample_voters(probs, cand, m, g)
        assert valid.all() and len(set(index[0].tolist())) == m
        assert bool(cand[0, index[0]].all())
        counts[index[0]] += 1
    assert counts[100:].sum() == 0
    assert counts[:10].mean() > 1.3 * counts[10:100].mean()


def test_sample_voters_is_reproducible_with_a_seeded_generator():
    probs = torch.rand(2, 100, generator=torch.Generator().manual_seed(3))
    cand = probs > 0.2
    a = models.sample_voters(probs, cand, 10, torch.Generator().manual_seed(7))[0]
    b = models.sample_voters(probs, cand, 10, torch.Generator().manual_seed(7))[0]
    c = models.sample_voters(probs, cand, 10, torch.Generator().manual_seed(8))[0]
    assert torch.equal(a, b) and not torch.equal(a, c)


def _gate_reference(points, cand, weights, radius, anchors):
    """gate_foreground for one cloud, point by point in numpy."""
    idx = [i for i in range(len(cand)) if cand[i]]
    keep = np.zeros(len(cand), bool)
    if not idx:
        return keep
    c, w = points[idx].astype(np.float64), weights[idx].astype(np.float64)
    step = -(-len(c) // anchors)
    tries = range(0, len(c), step)
    mass = [
        sum(w[j] for j in range(len(c)) if np.linalg.norm(c[i] - c[j]) <= radius) for i in tries
    ]
    anchor = c[list(tries)[int(np.argmax(mass))]]
    ball = np.linalg.norm(c - anchor, axis=1) <= radius
    centre = np.array([np.sort(c[ball, a])[(ball.sum() - 1) // 2] for a in range(3)])
    keep[np.asarray(idx)[np.linalg.norm(c - centre, axis=1) <= radius]] = True
    return keep


def _two_objects(n_target=60, n_other=30, gap=0.3, seed=0):
    """(1, N, 3) a target patch (5 cm) at the origin and a neighbour's patch ``gap`` away."""
    g = torch.Generator().manual_seed(seed)
    target = torch.rand(n_target, 3, generator=g) * 0.05
    other = torch.rand(n_other, 3, generator=g) * 0.05 + torch.tensor([gap, 0.0, 0.0])
    return torch.cat([target, other])[None], n_target


def test_the_foreground_gate_keeps_the_heavier_of_two_objects_whole():
    points, n = _two_objects()
    cand = torch.ones(1, len(points[0]), dtype=torch.bool)
    keep = models.gate_foreground(points, cand, torch.ones(cand.shape), radius=0.1)
    assert keep[0, :n].all() and not keep[0, n:].any()
    # the weights decide: a confident neighbour outweighs a doubtful target
    weights = torch.cat([torch.full((n,), 0.1), torch.full((len(points[0]) - n,), 0.9)])[None]
    keep = models.gate_foreground(points, cand, weights, radius=0.1)
    assert keep[0, n:].all() and not keep[0, :n].any()


def test_the_foreground_gate_keeps_only_candidates_and_passes_through_when_off():
    points, n = _two_objects()
    cand = torch.rand(2, len(points[0]), generator=torch.Generator().manual_seed(1)) > 0.3
    cand[1] = False  # a cloud without candidates stays empty
    points = points.expand(2, -1, -1)
    keep = models.gate_foreground(points, cand, torch.ones(cand.shape), radius=0.1)
    assert not (keep & ~cand).any() and not keep[1].any()
    assert torch.equal(models.gate_foreground(points, cand, torch.ones(cand.shape), 0.0), cand)


def test_the_foreground_gate_matches_the_reference_with_every_or_every_kth_anchor(monkeypatch):
    g = torch.Generator().manual_seed(2)
    points = torch.rand(3, 200, 3, generator=g) * 0.5
    cand = torch.rand(3, 200, generator=g) > 0.4
    weights = torch.rand(3, 200, generator=g)
    for anchors in (1024, 7):  # every candidate tried as the anchor, and every k-th
        monkeypatch.setattr(models, "GATE_ANCHORS", anchors)
        keep = models.gate_foreground(points, cand, weights, radius=0.15)
        for b in range(3):
            p, c, w = points[b].numpy(), cand[b].numpy(), weights[b].numpy()
            assert keep[b].tolist() == _gate_reference(p, c, w, 0.15, anchors).tolist()


def test_a_gated_prediction_draws_voters_only_from_the_target():
    points_cam, n = _two_objects()
    points_cam = points_cam + torch.tensor([0.0, 0.0, 1.0])
    batch = {"points": points_cam - points_cam.mean(1, keepdim=True), "points_cam": points_cam}
    model = models.Cascade(Constant(1, 5.0), Constant(3, 1.0), 64, 3, voter_scale=0.1).eval()
    pred = model.predict(batch, torch.Generator().manual_seed(0), gate_radius=0.1)
    assert pred.foreground[0, :n].all() and not pred.foreground[0, n:].any()
    assert bool((pred.voter_index[0][pred.voter_valid[0]] < n).all())
    ungated = model.predict(batch, torch.Generator().manual_seed(0))
    assert ungated.foreground.all()


def test_at_least_takes_the_most_probable_valid_points_only_where_too_few_pass():
    probs = torch.tensor([[0.9, 0.2, 0.05, 0.3, 0.3, 0.01], [0.6, 0.7, 0.8, 0.1, 0.2, 0.9]])
    valid = torch.tensor([[True, True, True, False, True, True], [True] * 6])
    cand = (probs >= 0.5) & valid  # one point in the first cloud, four in the second
    keep = models.at_least(probs, cand, valid, 3)
    # the first: its three most probable valid points (the invalid 0.3 is not one; the tie
    # at 0.3 is no tie once it is out); the second keeps its candidates
    assert keep.tolist() == [
        [True, True, False, False, True, False],
        [True, True, True, False, False, True],
    ]
    assert torch.equal(models.at_least(probs, cand, valid, 0), cand)  # off
    everything = models.at_least(probs, cand, valid, 10)  # more than there are: all valid
    assert torch.equal(everything[0], valid[0])
    ties = models.at_least(torch.full((1, 4), 0.2), torch.zeros(1, 4, dtype=torch.bool),
                           torch.ones(1, 4, dtype=torch.bool), 2)  # fmt: skip
    assert ties.tolist() == [[True, True, False, False]]  # the lower indices


def test_a_prediction_below_the_threshold_still_gets_its_min_points_voters():
    model = models.Cascade(Constant(1, -5.0), Constant(3, 1.0), 16, 3, voter_scale=0.1).eval()
    batch = fake_batch()
    none = model.predict(batch, torch.Generator().manual_seed(0), threshold=0.5)
    assert not none.voter_valid.any()  # sigmoid(-5) < 0.5 everywhere
    some = model.predict(batch, torch.Generator().manual_seed(0), threshold=0.5, min_points=8)
    assert some.foreground.sum(1).tolist() == [8, 8] and some.voter_valid.sum(1).tolist() == [8, 8]
    for b in range(2):  # voters are the valid points it took
        index = some.voter_index[b][some.voter_valid[b]]
        assert bool(batch["point_valid"][b, index].all() and some.foreground[b, index].all())


def test_cascade_predict_shapes_and_radii_in_metres():
    m, k = 16, 3
    model = models.Cascade(PointMLP(0, 1), Constant(k, 1.0), m, k, voter_scale=0.12).eval()
    batch = fake_batch()
    pred = model.predict(batch, torch.Generator().manual_seed(0), threshold=0.0)
    assert pred.probs.shape == (2, 64)
    assert pred.voters.shape == (2, m, 3) and pred.radii.shape == (2, m, k)
    assert pred.voter_valid.shape == (2, m) and pred.voter_valid.all()
    assert set(pred.timings) == set(models.STAGES)
    # voters are scene points in camera metres, never padding points
    idx = pred.voter_index
    assert bool(batch["point_valid"].gather(1, idx).all())
    assert torch.equal(pred.voters, models.gather_points(batch["points_cam"], idx))
    # ED_M outputs 1.0 object radius: in metres that is the voter scale, whatever the cloud
    assert torch.allclose(pred.radii, torch.full((2, m, k), 0.12))


def test_parallel_predict_converts_radii_with_the_scene_scale():
    m, k = 8, 3
    model = models.Parallel(Constant(1 + k, 2.0), m, k).eval()
    batch = fake_batch()
    pred = model.predict(batch, torch.Generator().manual_seed(0))  # sigmoid(2) > 0.5
    assert pred.voter_valid.all() and pred.radii.shape == (2, m, k)
    expected = 2.0 * batch["norm_scale"][:, None, None].expand(2, m, k)
    assert torch.allclose(pred.radii, expected)
    logits, radii = model(batch["points"])
    assert logits.shape == (2, 64) and radii.shape == (2, 64, k)


def test_empty_prediction_gives_no_voters_and_no_error():
    model = models.Cascade(Constant(1, -20.0), PointMLP(0, 3), 16, 3).eval()
    pred = model.predict(fake_batch(), torch.Generator().manual_seed(0))
    assert not pred.voter_valid.any()
    assert torch.all(pred.voter_index == -1) and torch.all(pred.radii == 0)


def test_predict_accepts_a_single_sample():
    model = models.Cascade(PointMLP(0, 1), PointMLP(0, 3), 16, 3).eval()
    batch = fake_batch(b=1)
    sample = {k: v[0] for k, v in batch.items()}
    a = model.predict(sample, torch.Generator().manual_seed(0), threshold=0.0)
    b = model.predict(batch, torch.Generator().manual_seed(0), threshold=0.0)
    assert torch.equal(a.radii, b.radii) and torch.equal(a.voter_index, b.voter_index)


@pytest.mark.parametrize("architecture", ["cascade", "parallel"])
@pytest.mark.parametrize("backend", sorted(REGISTRY))
def test_build_model_with_every_backend(architecture, backend):
    cfg = preset("ci")
    cfg = replace(
        cfg,
        model=replace(cfg.model, architecture=architecture, backend=backend),
        data=replace(cfg.data, n_points=256, n_foreground=64),
    )
    torch.manual_seed(0)
    model = models.build_model(cfg).eval()
    assert isinstance(model, models.Cascade if architecture == "cascade" else models.Parallel)
    batch = fake_batch(b=2, n=256)
    pred = model.predict(batch, torch.Generator().manual_seed(0), threshold=0.0)
    assert pred.probs.shape == (2, 256)
    assert pred.radii.shape == (2, 64, 3) and pred.voters.shape == (2, 64, 3)
    assert torch.isfinite(pred.radii).all() and pred.voter_valid.all()
    if architecture == "cascade":
        assert model.segment(batch["points"]).shape == (2, 256)
        assert model.regress(batch["points"][:, :64]).shape == (2, 64, 3)


def test_each_network_gets_its_own_neighbourhood_radius_scale():
    from rcvbench.backends.pointnet2 import CONFIGS

    cfg = preset("ci")
    cfg = replace(cfg, model=replace(cfg.model, seg_radius_scale=1.5, reg_radius_scale=3.0))
    model = models.build_model(cfg)
    base = [layer.radii for layer in CONFIGS["ci"].sa]
    seg = [layer.radii for layer in model.seg_net.sa]
    reg = [layer.radii for layer in model.reg_net.sa]
    assert seg == [tuple(1.5 * r for r in radii) for radii in base]
    assert reg == [tuple(3.0 * r for r in radii) for radii in base]


@pytest.mark.parametrize("architecture", ["cascade", "parallel"])
@pytest.mark.parametrize("backend", sorted(REGISTRY))
def test_a_seg_prior_starts_every_backend_at_that_foreground_share(architecture, backend):
    cfg = preset("ci")
    model_cfg = replace(cfg.model, architecture=architecture, backend=backend)
    batch = fake_batch(b=2, n=256)
    probs = {}
    for prior in (0.0, 0.03):
        torch.manual_seed(0)
        cfg = replace(cfg, model=replace(model_cfg, seg_prior=prior))
        model = models.build_model(cfg).eval()
        with torch.no_grad():
            probs[prior] = model.predict(batch, threshold=0.0).probs.mean().item()
    assert abs(probs[0.03] - 0.03) < 0.01  # the untrained network says "3 % foreground"
    assert abs(probs[0.0] - 0.03) > 0.1  # the backend's own init does not


@pytest.mark.parametrize("architecture", ["cascade", "parallel"])
@pytest.mark.parametrize("backend", sorted(REGISTRY))
def test_bfloat16_dense_layers_train_every_backend_with_float32_weights_and_outputs(
    architecture, backend
):
    cfg = preset("ci")
    model_cfg = replace(cfg.model, architecture=architecture, backend=backend)
    points = fake_batch(b=2, n=256)["points"]
    out: dict[str, list[torch.Tensor]] = {"float32": [], "bfloat16": []}
    for precision in out:
        torch.manual_seed(0)
        both = replace(model_cfg, seg_precision=precision, reg_precision=precision)
        for net in models.build_model(replace(cfg, model=both)).networks().values():
            net.eval()
            out[precision].append(models.run_network(net, points, precision))
            net.train()
            models.run_network(net, points, precision).square().mean().backward()
            params = list(net.parameters())
            assert all(p.dtype == torch.float32 for p in params)
            assert all(p.grad is None or p.grad.dtype == torch.float32 for p in params)
            assert all(p.grad is None or torch.isfinite(p.grad).all() for p in params)
            assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in params)
    for y16, y32 in zip(out["bfloat16"], out["float32"]):
        assert y16.dtype == torch.float32
        assert not torch.equal(y16, y32)  # the GEMMs did run in bfloat16
        # bfloat16 keeps 8 bits of mantissa: a few per cent of the outputs' spread
        assert (y16 - y32).abs().max() < 0.1 * y32.std() + 1e-3


def test_each_network_runs_at_its_own_precision_float32_by_default():
    cfg = preset("ci")
    cascade = models.build_model(cfg)
    assert (cascade.seg_precision, cascade.reg_precision) == ("float32", "float32")
    cfg = replace(cfg, model=replace(cfg.model, seg_precision="bfloat16"))
    cascade = models.build_model(cfg).eval()
    assert (cascade.seg_precision, cascade.reg_precision) == ("bfloat16", "float32")
    points = fake_batch(b=1, n=128)["points"]
    assert cascade.segment(points).dtype == torch.float32
    with torch.no_grad():
        ed_m = cascade.regress(points[:, :64])
        assert torch.equal(ed_m, cascade.reg_net(points[:, :64], None))  # float32, as asked
        ed_s = cascade.segment(points)
        assert not torch.equal(ed_s, cascade.seg_net(points, None).squeeze(-1))
    parallel = models.build_model(replace(cfg, model=replace(cfg.model, architecture="parallel")))
    assert parallel.precision == "bfloat16"  # ED_SM is a segmentation network
