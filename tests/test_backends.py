"""The contract every feature backend keeps, checked for each name in
:data:`rcvbench.backends.REGISTRY` through :func:`rcvbench.backends.build_backend` (so it
tests exactly what the pipeline builds). Each backend's own choices are tested in
``tests/test_backends_<module>.py``.

- shapes: (B, N, 3) [+ (B, N, C_in)] -> (B, N, C_out), finite.
- permutation equivariance: in eval mode, permuting the input points permutes the output
  rows the same way. A backend that samples with ``fps(start=0)`` depends on which point
  sits at index 0, so its permutation keeps point 0 in place (:data:`PERMUTATION`); with
  ties absent (continuous random points) FPS then picks the same points and kNN the same
  neighbours, so the check is exact up to float round-off.
- gradients: one backward pass in train mode gives every parameter a finite gradient with
  at least one nonzero entry (no layer dead or disconnected; a bias right before a
  BatchNorm would fail this, by design).
- learning: a fixed toy scene (a box on a plane, binary labels) is segmented with eval-mode
  accuracy >= 0.95 within at most 200 Adam steps.
- bad inputs: wrong shapes / NaN / missing features raise
  :class:`rcvbench.errors.InputError` naming the argument; a small N is adapted, not crashed.
- sizes: a size the backend does not have is a ConfigError on ``model.size``.

All CPU-sized: a few hundred points, ``size="ci"``, one torch thread.
"""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from conftest import one_thread, random_cloud

from rcvbench.backends import REGISTRY, build_backend
from rcvbench.errors import ConfigError, InputError

BACKENDS = list(REGISTRY)

# How much of the input order each backend's output may depend on. fix_first: keep point 0
# at index 0 (FPS starts there); extent: shrink the cloud to [-extent, extent]^3 so that
# fixed-radius neighbourhoods hold more points than a layer keeps (where "the first k in
# index order" would show).
PERMUTATION = {
    # canonical_order makes the FPS start and ball-query subsets independent of input order
    "pointnet2": {"fix_first": False, "extent": 0.1},
    "point_transformer": {"fix_first": True},  # FPS starts at point 0
    "dgcnn": {"fix_first": False},  # no sampling anywhere
    # FPS from the vertex farthest from the centroid; Delaunay unique in general position
    "subdivnet": {"fix_first": False},
    "lppf": {"fix_first": False},  # FPS from the point farthest from the centroid
    "lfpfh": {"fix_first": False},
}


def toy_segmentation_scene(n_points: int = 512, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """A box standing on a plane, normalised to [-1, 1]: ``xyz (1, N, 3)``, ``labels (1, N)``.

    Half of the points lie on the plane z = -0.5 (label 0, the background), half on the five
    visible faces of a box of half-extent 0.3 standing on it (label 1, the object). The box
    points near its base are within a few centimetres of plane points, so the boundary has
    to be learned, not read off one coordinate.
    """
    gen = torch.Generator().manual_seed(seed)
    n_box = n_points // 2
    n_plane = n_points - n_box
    plane = torch.rand(n_plane, 3, generator=gen) * 2 - 1
    plane[:, 2] = -0.5
    # Box surface: pick a face (4 sides + top), then a uniform point on it.
    half, centre = 0.3, torch.tensor([0.1, -0.1, -0.5 + 0.3])
    uv = torch.rand(n_box, 2, generator=gen) * 2 - 1
    face = torch.randint(0, 5, (n_box,), generator=gen)
    box = torch.empty(n_box, 3)
    for f, (axis, sign) in enumerate([(0, 1), (0, -1), (1, 1), (1, -1), (2, 1)]):
        rows = face == f
        others = [a for a in range(3) if a != axis]
        box[rows, axis] = sign * 1.0
        box[rows, others[0]] = uv[rows, 0]
        box[rows, others[1]] = uv[rows, 1]
    box = box * half + centre
    xyz = torch.cat([plane, box])
    labels = torch.cat(
        [torch.zeros(n_plane, dtype=torch.long), torch.ones(n_box, dtype=torch.long)]
    )
    order = torch.randperm(n_points, generator=gen)
    return xyz[order][None], labels[order][None]


@pytest.mark.parametrize("name", BACKENDS)
@one_thread
def test_output_has_one_row_per_point_with_and_without_features(name):
    torch.manual_seed(0)
    batch, n_points, out_channels = 2, 300, 5
    for channels in (0, 4):
        model = build_backend(name, channels, out_channels, "ci").eval()
        xyz, features = random_cloud(batch, n_points, channels)
        with torch.no_grad():
            out = model(xyz, features)
        assert out.shape == (batch, n_points, out_channels), (channels, out.shape)
        assert out.dtype == torch.float32
        assert torch.isfinite(out).all()


@pytest.mark.parametrize("name", BACKENDS)
@one_thread
def test_permuting_the_points_permutes_the_output(name, n_points=256, seed=0, atol=1e-4):
    """``model(xyz[:, perm])`` equals ``model(xyz)[:, perm]``, compared after scaling by the
    output's magnitude (``atol`` is relative to it)."""
    contract = PERMUTATION[name]  # a new backend states how order-dependent it is
    torch.manual_seed(seed)
    model = build_backend(name, 2, 6, "ci").eval()
    xyz, features = random_cloud(2, n_points, 2, seed=seed)
    xyz = xyz * contract.get("extent", 1.0)
    perm = torch.randperm(n_points, generator=torch.Generator().manual_seed(seed + 1))
    if contract["fix_first"]:
        perm = torch.cat([torch.zeros(1, dtype=torch.long), perm[perm != 0]])
    assert not torch.equal(perm, torch.arange(n_points))
    with torch.no_grad():
        out = model(xyz, features)
        out_perm = model(xyz[:, perm], features[:, perm])
    scale = out.abs().max().clamp_min(1e-6)
    err = ((out[:, perm] - out_perm).abs().max() / scale).item()
    assert err < atol, f"{name}: permuted output differs by {err:.2e} (relative)"


@pytest.mark.parametrize("name", BACKENDS)
@one_thread
def test_gradients_reach_every_parameter(name, seed=0):
    torch.manual_seed(seed)
    model = build_backend(name, 3, 4, "ci").train()
    xyz, features = random_cloud(2, 256, 3, seed=seed)
    out = model(xyz, features)
    weights = torch.randn(out.shape, generator=torch.Generator().manual_seed(seed))
    (out * weights).sum().backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None]
    assert not missing, f"{name}: no gradient for {missing}"
    bad = [n for n, p in model.named_parameters() if not torch.isfinite(p.grad).all()]
    assert not bad, f"{name}: non-finite gradient for {bad}"
    zero = [n for n, p in model.named_parameters() if not p.grad.abs().gt(0).any()]
    assert not zero, f"{name}: all-zero gradient for {zero}"


def recalibrate_batchnorm(model: torch.nn.Module, *inputs: torch.Tensor) -> None:
    """Set every BatchNorm's running mean/var to the batch statistics of one forward pass."""
    norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    momenta = [m.momentum for m in norms]
    for m in norms:
        m.momentum = 1.0
    with torch.no_grad():
        model.train()(*inputs)
    for m, momentum in zip(norms, momenta):
        m.momentum = momentum


@pytest.mark.parametrize("name", BACKENDS)
@one_thread
def test_overfits_a_toy_scene(name, steps=200, lr=1e-2, min_accuracy=0.95, eval_every=10):
    """Adam on the per-point cross-entropy, in train mode; every ``eval_every`` steps the
    model is scored in eval mode (no dropout) and passes as soon as the accuracy is
    ``>= min_accuracy``. Before scoring, the BatchNorm running statistics are reset to the
    current weights' statistics on the scene (:func:`recalibrate_batchnorm`): with a high
    learning rate the default momentum lags the weights by tens of steps, which would test
    the schedule of the running averages rather than what the network has learned."""
    torch.manual_seed(0)
    xyz, labels = toy_segmentation_scene(512, seed=0)
    model = build_backend(name, 0, 2, "ci").train()
    optimiser = torch.optim.Adam(model.parameters(), lr=lr)
    accuracy = 0.0
    for step in range(1, steps + 1):
        logits = model(xyz)
        loss = F.cross_entropy(logits.reshape(-1, 2), labels.reshape(-1))
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        if step % eval_every == 0:
            recalibrate_batchnorm(model, xyz)
            with torch.no_grad():
                accuracy = (model.eval()(xyz).argmax(-1) == labels).float().mean().item()
            model.train()
            if accuracy >= min_accuracy:
                return
    raise AssertionError(
        f"{name}: overfit accuracy {accuracy:.3f} < {min_accuracy} after {steps} steps"
    )


@pytest.mark.parametrize("name", BACKENDS)
@one_thread
def test_bad_inputs_raise_input_error_and_small_clouds_adapt(name, in_channels=2):
    model = build_backend(name, in_channels, 3, "ci").eval()
    xyz, features = random_cloud(1, 64, in_channels)
    cases = [
        ("xyz", xyz[..., :2], features),  # wrong last dimension
        ("xyz", xyz[0], features),  # missing batch dimension
        ("xyz", xyz[:, :0], features[:, :0]),  # no points at all
        ("features", xyz, None),  # the backend was built for extra channels
        ("features", xyz, features[..., :1]),  # wrong channel count
        ("features", xyz, features[:, :10]),  # wrong number of points
    ]
    nan_xyz = xyz.clone()
    nan_xyz[0, 5, 1] = float("nan")
    cases.append(("xyz", nan_xyz, features))
    for argument, bad_xyz, bad_features in cases:
        with pytest.raises(InputError, match=argument):
            model(bad_xyz, bad_features)
    with pytest.raises(InputError, match="features"):  # built without extra channels
        build_backend(name, 0, 3, "ci")(xyz, features)
    # Fewer points than any layer samples: the backend adapts (documented per backend).
    with torch.no_grad():
        for n in (1, 2, 7):
            small_xyz, small_features = random_cloud(1, n, in_channels)
            out = model(small_xyz, small_features)
            assert out.shape == (1, n, 3), (n, out.shape)
            assert torch.isfinite(out).all()


@pytest.mark.parametrize("name", BACKENDS)
def test_an_unknown_size_is_a_config_error_on_model_size(name):
    with pytest.raises(ConfigError, match="model.size"):
        build_backend(name, 0, 3, "huge")


def test_every_backend_states_its_order_dependence():
    assert set(PERMUTATION) == set(REGISTRY)
