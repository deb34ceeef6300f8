"""The compiled CPU kernels (rcvbench.ops.compiled) return exactly what the paths they replace
return: NumPy's FPS and the KD-tree ball query, and so the same training losses."""

from __future__ import annotations

import pytest
import torch

from rcvbench.ops import ball_query, cache, dispatch, fps, gather

pytestmark = pytest.mark.skipif(not dispatch.HAS_NUMBA, reason="numba is not installed")


def scene(b: int, n: int, seed: int = 0) -> torch.Tensor:
    """(b, n, 3): a depth frame's normalised cloud: a table plane (exactly flat), three boxes
    on it and a few far outliers, in random order, with repeated points (a frame with fewer
    valid pixels than N samples some twice)."""
    g = torch.Generator().manual_seed(seed)
    clouds = []
    for _ in range(b):
        table = torch.rand(n // 2, 3, generator=g) * torch.tensor([2.0, 2.0, 0.0]) - 1
        boxes = torch.cat(
            [
                torch.rand(n // 8, 3, generator=g) * 0.3 + torch.tensor([cx, cy, 0.0])
                for cx, cy in ((-0.5, -0.2), (0.1, 0.4), (0.5, -0.6))
            ]
        )
        far = torch.rand(8, 3, generator=g) * 0.2 + torch.tensor([0.0, 0.0, 0.9])
        x = torch.cat([table, boxes, far])
        x = torch.cat([x, x[: n - len(x)]])  # repeated points
        clouds.append(x[torch.randperm(n, generator=g)])
    return torch.stack(clouds)


def lattice(n_side: int = 48) -> torch.Tensor:
    """(1, n_side^2, 3): a flat patch of a depth frame, pixels back-projected at one depth:
    distances repeat exactly (ties for FPS's maximum and at a ball's edge)."""
    u, v = torch.meshgrid(torch.arange(n_side), torch.arange(n_side), indexing="ij")
    z = torch.full((n_side * n_side,), 0.9)
    xy = torch.stack([u.flatten() - n_side / 2, v.flatten() - n_side / 2], -1) * z[:, None] / 570
    return torch.cat([xy, z[:, None]], -1)[None].float()


def test_fps_equals_the_numpy_loop_on_scenes_with_repeated_points_and_ties():
    x = scene(3, 4096)
    for s, start in ((1024, 0), (4096, 5)):  # every point: the repeats come last
        assert torch.equal(fps(x, s, start, impl="compiled"), fps(x, s, start, impl="numpy"))
    x = lattice()
    assert torch.equal(fps(x, 600, 3, impl="compiled"), fps(x, 600, 3, impl="numpy"))


@pytest.mark.parametrize("radius,k", [(0.1, 16), (0.2, 32), (0.01, 8), (3.0, 64)])
def test_ball_query_equals_the_kdtree_path(radius, k):
    x = scene(2, 4096, seed=1)
    centres = gather(x, fps(x, 512))
    far = torch.tensor([[[5.0, 5.0, 5.0]], [[-3.0, 0.0, 0.5]]])  # empty balls: the nearest
    q = torch.cat([centres, far], dim=1)
    got = ball_query(q, x, radius, k, impl="compiled")
    assert torch.equal(got, ball_query(q, x, radius, k, impl="kdtree"))


def test_ball_query_equals_the_kdtree_path_where_points_lie_on_the_ball_edge():
    x = lattice()
    step = float(x[0, 1, 1] - x[0, 0, 1])  # one pixel apart: neighbours at exactly 1, 2 steps
    for radius in (step, 2 * step, 3.5 * step):
        got = ball_query(x[:, ::7], x, radius, 12, impl="compiled")
        assert torch.equal(got, ball_query(x[:, ::7], x, radius, 12, impl="kdtree"))


def test_the_switch_turns_auto_back_to_numpy_and_the_tree(monkeypatch):
    import rcvbench.ops.compiled as compiled
    import rcvbench.ops.neighbors as neighbors
    import rcvbench.ops.sampling as sampling

    calls = []

    def spy(module, name):
        original = getattr(module, name)

        def wrapped(*args, **kwargs):
            calls.append(name)
            return original(*args, **kwargs)

        monkeypatch.setattr(module, name, wrapped)

    for module, name in ((neighbors, "_ball_kdtree"), (sampling, "_fps_numpy")):
        spy(module, name)
    for name in ("ball_query", "fps"):
        spy(compiled, name)
    x = scene(1, 2048, seed=7)
    with cache.disabled():
        a = ball_query(x[:, :600], x, 0.1, 8), fps(x, 64)  # 600 x 2048: above TORCH_BELOW
        assert calls == ["ball_query", "fps"]
        previous = dispatch.set_compiled(False)
        try:
            b = ball_query(x[:, :600], x, 0.1, 8), fps(x, 64)
        finally:
            dispatch.set_compiled(previous)
    assert calls[2:] == ["_ball_kdtree", "_fps_numpy"]
    assert all(torch.equal(u, v) for u, v in zip(a, b))


def test_pointnet2_training_losses_are_bit_equal_with_and_without_the_kernels():
    from rcvbench.backends import build_backend

    x = scene(12, 4096, seed=8)
    labels = (x[..., 2] > 0).float()  # the boxes and the outliers

    def losses() -> list[float]:
        torch.manual_seed(0)
        model = build_backend("pointnet2", 0, 1, "smoke").train()
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
        out = []
        for i in range(3):  # a new batch every step: the cold steps the presets take
            rows = slice(4 * i, 4 * i + 4)
            logits = model(x[rows], None).squeeze(-1)
            loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, labels[rows])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            out.append(loss.item())
        return out

    with cache.disabled():
        compiled = losses()
        previous = dispatch.set_compiled(False)
        try:
            reference = losses()
        finally:
            dispatch.set_compiled(previous)
    assert compiled == reference


@pytest.mark.parametrize(
    ("shape", "dim"), [((2, 5, 7, 3), 2), ((3, 9, 4), 1), ((4, 6), 1), ((2, 6, 5, 3), -2)]
)
def test_max_pool_takes_torch_max_values_and_gradients_bit_for_bit(shape, dim):
    from rcvbench.ops import max_pool

    g = torch.Generator().manual_seed(1)
    x = torch.randn(shape, generator=g)
    flat = x.view(-1)
    flat[1] = flat[0]  # exact ties (a repeated neighbour), an infinity and a NaN
    flat[5] = -float("inf")
    flat[-2] = float("nan")
    weights = torch.randn(x.max(dim=dim).values.shape, generator=g)
    a, b = x.clone().requires_grad_(), x.clone().requires_grad_()
    assert dispatch.compiled()
    out = max_pool(a, dim=dim)
    (out.nan_to_num() * weights).sum().backward()
    expected = b.max(dim=dim).values
    (expected.nan_to_num() * weights).sum().backward()
    torch.testing.assert_close(out, expected, rtol=0, atol=0, equal_nan=True)
    assert torch.equal(a.grad, b.grad)


def test_max_pool_compiled_takes_strided_inputs_and_leaves_other_dtypes_to_torch(monkeypatch):
    import rcvbench.ops.compiled as compiled
    from rcvbench.ops import max_pool

    calls = []
    original = compiled.max_rows
    monkeypatch.setattr(compiled, "max_rows", lambda x: calls.append(x.shape) or original(x))
    x = torch.randn(2, 8, 6, 5).transpose(1, 2)  # (2, 6, 8, 5), not contiguous
    assert torch.equal(max_pool(x, dim=2), x.max(dim=2).values)
    assert calls == [(12, 8, 5)]
    for other in (x.double(), x.bfloat16()):
        assert torch.equal(max_pool(other, dim=2), other.max(dim=2).values)
    previous = dispatch.set_compiled(False)
    try:
        max_pool(x, dim=2)
    finally:
        dispatch.set_compiled(previous)
    assert calls == [(12, 8, 5)]
