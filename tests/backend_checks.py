"""Reusable checks every feature backend must pass, keyed by the registry name.

Each ``tests/test_backends_<name>.py`` calls these with its backend's name (and, where a
backend needs it, a smaller or sparser cloud). They build through
:func:`rcvbench.backends.build_backend`, so they test exactly what the pipeline builds.

- :func:`check_output_shapes`: (B, N, 3) [+ (B, N, C_in)] -> (B, N, C_out), finite.
- :func:`check_permutation_equivariance`: in eval mode, permuting the input points permutes
  the output rows the same way. Backends that sample with ``fps(start=0)`` depend on which
  point sits at index 0, so by default the permutation keeps point 0 in place
  (``fix_first=True``); with ties absent (continuous random points) FPS then picks the same
  points and kNN the same neighbours, so the check is exact up to float round-off. A backend
  whose output is independent of order altogether passes ``fix_first=False``.
- :func:`check_gradients_reach_every_parameter`: one backward pass in train mode gives every
  parameter a finite gradient with at least one nonzero entry (so no layer is dead or
  disconnected; biases right before a BatchNorm would fail this, by design).
- :func:`check_overfit`: a fixed toy scene (a box on a plane, binary labels) is segmented
  with eval-mode accuracy >= ``min_accuracy`` within at most a few hundred Adam steps.
- :func:`check_bad_inputs`: wrong shapes / NaN / missing features raise
  :class:`rcvbench.errors.InputError` naming the argument; small N is adapted, not crashed.
- :func:`check_unknown_size`: a size the backend does not have is a ConfigError on
  ``model.size``.

All checks are CPU-sized: a few hundred points, ``size="ci"`` by default, and run with one
torch thread (:func:`one_thread`): on tensors this small intra-op threads buy nothing, and
on a shared, loaded 2-core machine two OpenMP threads made a train step 10-25x slower.
"""

from __future__ import annotations

import functools

import pytest
import torch
import torch.nn.functional as F

from rcvbench.backends import build_backend
from rcvbench.errors import ConfigError, InputError


def one_thread(check):
    """Run ``check`` with ``torch.set_num_threads(1)``, restoring the previous count after."""

    @functools.wraps(check)
    def wrapper(*args, **kwargs):
        previous = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            return check(*args, **kwargs)
        finally:
            torch.set_num_threads(previous)

    return wrapper


def random_cloud(
    batch: int, n_points: int, channels: int = 0, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Uniform points in [-1, 1]^3, ``xyz: (B, N, 3)``, and features ``(B, N, C)`` or None."""
    gen = torch.Generator().manual_seed(seed)
    xyz = torch.rand(batch, n_points, 3, generator=gen) * 2 - 1
    features = torch.randn(batch, n_points, channels, generator=gen) if channels else None
    return xyz, features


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


@one_thread
def check_output_shapes(
    name: str,
    size: str = "ci",
    n_points: int = 300,
    in_channels: int = 4,
    out_channels: int = 5,
    batch: int = 2,
) -> None:
    """Forward without and with extra features gives finite ``(B, N, out_channels)``."""
    torch.manual_seed(0)
    for channels in (0, in_channels):
        model = build_backend(name, channels, out_channels, size).eval()
        xyz, features = random_cloud(batch, n_points, channels)
        with torch.no_grad():
            out = model(xyz, features)
        assert out.shape == (batch, n_points, out_channels), (channels, out.shape)
        assert out.dtype == torch.float32
        assert torch.isfinite(out).all()


@one_thread
def check_permutation_equivariance(
    name: str,
    size: str = "ci",
    n_points: int = 256,
    in_channels: int = 2,
    fix_first: bool = True,
    extent: float = 1.0,
    seed: int = 0,
    atol: float = 1e-4,
) -> None:
    """In eval mode ``model(xyz[:, perm])`` equals ``model(xyz)[:, perm]``.

    ``fix_first`` keeps point 0 at index 0 (see the module docstring). ``extent`` shrinks the
    cloud to [-extent, extent]^3, so that fixed-radius neighbourhoods hold more points than
    a layer keeps (which is where "first k in index order" would show). The outputs are
    compared after scaling by their magnitude, so ``atol`` is relative to the output scale.
    """
    torch.manual_seed(seed)
    model = build_backend(name, in_channels, 6, size).eval()
    xyz, features = random_cloud(2, n_points, in_channels, seed=seed)
    xyz = xyz * extent
    gen = torch.Generator().manual_seed(seed + 1)
    perm = torch.randperm(n_points, generator=gen)
    if fix_first:
        perm = torch.cat([torch.zeros(1, dtype=torch.long), perm[perm != 0]])
    assert not torch.equal(perm, torch.arange(n_points))
    with torch.no_grad():
        out = model(xyz, features)
        out_perm = model(xyz[:, perm], None if features is None else features[:, perm])
    scale = out.abs().max().clamp_min(1e-6)
    err = ((out[:, perm] - out_perm).abs().max() / scale).item()
    assert err < atol, f"{name}: permuted output differs by {err:.2e} (relative)"


@one_thread
def check_gradients_reach_every_parameter(
    name: str, size: str = "ci", n_points: int = 256, in_channels: int = 3, seed: int = 0
) -> None:
    """Every parameter gets a finite, not-all-zero gradient from one train-mode backward."""
    torch.manual_seed(seed)
    model = build_backend(name, in_channels, 4, size).train()
    xyz, features = random_cloud(2, n_points, in_channels, seed=seed)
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


@one_thread
def check_overfit(
    name: str,
    size: str = "ci",
    n_points: int = 512,
    steps: int = 200,
    lr: float = 1e-2,
    min_accuracy: float = 0.95,
    eval_every: int = 10,
    seed: int = 0,
) -> float:
    """Fit the toy box-on-plane scene until eval-mode accuracy reaches ``min_accuracy``.

    Adam on the per-point cross-entropy, in train mode; every ``eval_every`` steps the model
    is scored in eval mode (no dropout) and the check passes as soon as the accuracy is
    ``>= min_accuracy``. Fails if ``steps`` are not enough. Before scoring, the BatchNorm
    running statistics are reset to the current weights' statistics on the scene
    (:func:`recalibrate_batchnorm`): with a high learning rate the default momentum lags the
    weights by tens of steps, which would test the schedule of the running averages rather
    than what the network has learned.
    Returns the accuracy reached so callers can report it.
    """
    torch.manual_seed(seed)
    xyz, labels = toy_segmentation_scene(n_points, seed=seed)
    model = build_backend(name, 0, 2, size).train()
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
                return accuracy
    raise AssertionError(
        f"{name}: overfit accuracy {accuracy:.3f} < {min_accuracy} after {steps} steps"
    )


@one_thread
def check_bad_inputs(name: str, size: str = "ci", in_channels: int = 2) -> None:
    """Shape/NaN/feature mistakes raise InputError naming the argument; tiny N still works."""
    model = build_backend(name, in_channels, 3, size).eval()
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
        build_backend(name, 0, 3, size)(xyz, features)
    # Fewer points than any layer samples: the backend adapts (documented per backend).
    with torch.no_grad():
        for n in (1, 2, 7):
            small_xyz, small_features = random_cloud(1, n, in_channels)
            out = model(small_xyz, small_features)
            assert out.shape == (1, n, 3), (n, out.shape)
            assert torch.isfinite(out).all()


def check_unknown_size(name: str) -> None:
    """``build_backend(name, ..., size="huge")`` raises ConfigError naming ``model.size``."""
    with pytest.raises(ConfigError, match="model.size"):
        build_backend(name, 0, 3, "huge")
