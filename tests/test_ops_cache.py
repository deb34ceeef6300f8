"""rcvbench.ops.cache: cached coordinate structures equal fresh ones, per batch element,
and a changed coordinate is a new key; a short training run gives the same losses."""

from __future__ import annotations

import pytest
import torch
from torch.utils.data import DataLoader, RandomSampler, TensorDataset

from rcvbench.backends import build_backend
from rcvbench.errors import InputError
from rcvbench.ops import (
    ball_query,
    cache,
    estimate_normals,
    face_adjacency,
    fpfh,
    fps,
    gather,
    interpolate,
    knn,
    triangulate_delaunay,
)


@pytest.fixture(autouse=True)
def fresh_cache():
    """An empty, enabled cache with the default cap for each test; settings restored after."""
    before = cache.stats()
    cache.set_enabled(True)
    cache.clear()
    yield
    cache.configure(max_bytes=before["max_bytes"], devices=("cpu",))
    cache.set_enabled(before["enabled"])
    cache.clear()


def scene(b: int, n: int, seed: int = 0) -> torch.Tensor:
    """(B, N, 3): a noisy tilted plane with a bump, normalised to about [-1, 1]."""
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(b, n, 2, generator=g) * 2 - 1
    bump = 0.4 * torch.exp(-(xy**2).sum(-1) / 0.1)
    z = 0.3 * xy[..., 1] - bump + 0.01 * torch.randn(b, n, generator=g)
    return torch.cat([xy, z[..., None]], dim=-1)


def fresh(fn, *args, **kwargs):
    with cache.disabled():
        return fn(*args, **kwargs)


def assert_same(a, b):
    a, b = (a, b) if isinstance(a, tuple) else ((a,), (b,))
    for x, y in zip(a, b):
        assert x.dtype == y.dtype and torch.equal(x, y)


def coordinate_ops(xyz: torch.Tensor) -> dict[str, object]:
    """Every cached op on one batch, keyed by name (results as the ops return them)."""
    centre_idx = fps(xyz, 64, start=0)
    centres = gather(xyz, centre_idx)
    normals = estimate_normals(xyz, k=10, viewpoint=(0.0, 0.0, -1e3))
    return {
        "fps": centre_idx,
        "fps_torch": fps(xyz, 64, start=3, impl="torch"),
        "knn": knn(centres, xyz, 8, impl="kdtree"),
        "knn_torch": knn(centres, xyz, 8, impl="torch"),
        "ball_query": ball_query(centres, xyz, 0.2, 16, impl="kdtree"),
        "ball_query_torch": ball_query(centres, xyz, 0.2, 16, impl="torch"),
        "interpolate": interpolate(
            xyz, centres, torch.arange(64.0).expand(len(xyz), 64)[..., None]
        ),
        "normals": normals,
        "normals_pca": estimate_normals(xyz, k=10, impl="kdtree"),
        "fpfh": fpfh(xyz, normals, 0.3, 16),
        "fpfh_torch": fpfh(xyz, normals, 0.3, 16, impl="kdtree"),
    }


def test_cached_structures_equal_fresh_ones_in_any_batch_order():
    xyz = scene(6, 300)
    first = coordinate_ops(xyz[:4])  # elements 0-3 computed and cached
    assert cache.stats()["hits"] == 0 and cache.stats()["entries"] > 0
    order = torch.tensor([5, 2, 0, 4, 3, 1])  # re-collated: hits mixed with misses (4, 5)
    mixed = coordinate_ops(xyz[order])
    assert cache.stats()["hits"] > 0
    with cache.disabled():
        want = coordinate_ops(xyz[order])
        want_first = coordinate_ops(xyz[:4])
    for name in want:
        assert_same(mixed[name], want[name])
        assert_same(first[name], want_first[name])
    again = coordinate_ops(xyz[order])  # all hits now
    for name in want:
        assert_same(again[name], want[name])


def test_a_changed_coordinate_is_a_miss_and_gives_the_fresh_result():
    xyz = scene(3, 256)
    ball_query(xyz, xyz, 0.15, 12)
    misses = cache.stats()["misses"]
    moved = xyz.clone()
    moved[1, 17, 0] += 1e-6  # one coordinate of one element, by a float32 step or so
    out = ball_query(moved, moved, 0.15, 12)
    stats = cache.stats()
    assert stats["misses"] == misses + 1 and stats["hits"] == 2  # elements 0 and 2 reused
    assert torch.equal(out, fresh(ball_query, moved, moved, 0.15, 12))
    other = scene(3, 256, seed=1)  # new samples: nothing reused
    hits = cache.stats()["hits"]
    assert torch.equal(fps(other, 32), fresh(fps, other, 32))
    assert cache.stats()["hits"] == hits


def test_parameters_are_part_of_the_key():
    xyz = scene(2, 200)
    for k in (4, 8):
        assert torch.equal(knn(xyz, xyz, k)[1], fresh(knn, xyz, xyz, k)[1])
    for radius in (0.1, 0.3):
        assert torch.equal(ball_query(xyz, xyz, radius, 8), fresh(ball_query, xyz, xyz, radius, 8))
    for start in (0, 5):
        assert torch.equal(fps(xyz, 16, start=start), fresh(fps, xyz, 16, start=start))
    wide = xyz.double()  # another dtype, another key
    assert fps(wide, 16).dtype == torch.long and knn(wide, wide, 4)[0].dtype == torch.float64
    narrow = xyz.bfloat16()  # keyed by raw bytes: any dtype
    assert torch.equal(fps(narrow, 16), fresh(fps, narrow, 16))
    assert cache.stats()["hits"] == 0


def test_results_are_new_tensors_the_caller_may_write_to():
    xyz = scene(2, 200)
    want = fresh(knn, xyz, xyz, 5)
    knn(xyz, xyz, 5)
    hit = knn(xyz, xyz, 5)
    hit[0].zero_()
    hit[1].zero_()
    assert_same(knn(xyz, xyz, 5), want)
    uv = xyz[0, :, :2]
    faces = triangulate_delaunay(uv)
    faces.zero_()
    assert_same(triangulate_delaunay(uv), fresh(triangulate_delaunay, uv))


def test_triangulation_and_adjacency_are_cached_per_cloud():
    uv = scene(1, 300)[0, :, :2]
    faces = triangulate_delaunay(uv)
    adjacency = face_adjacency(faces)
    assert cache.stats()["entries"] == 2
    assert_same(triangulate_delaunay(uv), fresh(triangulate_delaunay, uv))
    assert_same(face_adjacency(faces), fresh(face_adjacency, faces))
    assert_same(adjacency, fresh(face_adjacency, faces))
    assert cache.stats()["hits"] == 2


def test_inputs_that_need_gradients_and_feature_space_knn_are_not_cached():
    xyz = scene(2, 100).requires_grad_()
    dist2, _ = knn(xyz, xyz, 4)
    dist2.sum().backward()  # still differentiable
    assert xyz.grad is not None
    features = torch.randn(2, 100, 16)
    knn(features, features, 4)
    assert cache.stats()["entries"] == 0


def test_random_fps_starts_are_not_cached():
    xyz = scene(2, 100)
    a = fps(xyz, 8, start=None, generator=torch.Generator().manual_seed(0))
    b = fps(xyz, 8, start=None, generator=torch.Generator().manual_seed(1))
    assert cache.stats()["entries"] == 0 and not torch.equal(a[:, 0], b[:, 0])


def test_lru_stays_under_its_cap_and_stores_indices_compactly():
    xyz = scene(8, 1000)
    knn(xyz[:1], xyz[:1], 16)
    one = cache.stats()["bytes"]  # dist2 float32 + idx int16 (N < 2^15), plus bookkeeping
    assert 1000 * 16 * (4 + 2) <= one < 1000 * 16 * (4 + 8)
    cache.clear()
    cache.configure(max_bytes=3 * one)
    for i in range(8):
        knn(xyz[i : i + 1], xyz[i : i + 1], 16)
    stats = cache.stats()
    assert stats["entries"] == 3 and stats["bytes"] <= 3 * one
    knn(xyz[7:8], xyz[7:8], 16)  # the most recent survives...
    assert cache.stats()["hits"] == 1
    knn(xyz[0:1], xyz[0:1], 16)  # ...the oldest was evicted
    assert cache.stats()["hits"] == 1
    cache.configure(max_bytes=0)  # a cap of zero keeps nothing
    assert cache.stats()["entries"] == 0
    assert torch.equal(knn(xyz, xyz, 16)[1], fresh(knn, xyz, xyz, 16)[1])
    assert cache.stats()["entries"] == 0


def test_switches_and_bad_settings():
    xyz = scene(2, 100)
    with cache.disabled():
        fps(xyz, 8)
        assert not cache.enabled()
    assert cache.enabled() and cache.stats()["entries"] == 0
    fps(xyz, 8)
    assert cache.stats()["entries"] == 2
    cache.clear()
    assert cache.stats() == {**cache.stats(), "entries": 0, "bytes": 0, "hits": 0, "misses": 0}
    with pytest.raises(InputError, match="max_bytes"):
        cache.configure(max_bytes=-1)
    with pytest.raises(InputError, match="device types"):
        cache.configure(devices=("gpu",))


def test_cuda_tensors_bypass_the_cache_by_default():
    if not torch.cuda.is_available():
        pytest.skip("needs CUDA")
    xyz = scene(2, 200).cuda()
    assert torch.equal(fps(xyz, 16).cpu(), fresh(fps, xyz.cpu(), 16, impl="torch"))
    assert cache.stats()["entries"] == 0
    cache.configure(devices=("cpu", "cuda"))
    first, again = ball_query(xyz, xyz, 0.2, 8), ball_query(xyz, xyz, 0.2, 8)
    assert again.device == xyz.device and torch.equal(first, again)
    assert cache.stats()["hits"] == 2


# --- training: the same losses with and without the cache ------------------------------------


def _losses(name: str, clouds: torch.Tensor, labels: torch.Tensor, steps: int) -> list[float]:
    """``steps`` Adam steps over batches re-collated in a new order every epoch."""
    torch.manual_seed(0)
    model = build_backend(name, 0, 1, "ci").train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    data = TensorDataset(clouds, labels)
    losses: list[float] = []
    epoch = 0
    while len(losses) < steps:
        sampler = RandomSampler(data, generator=torch.Generator().manual_seed(epoch))
        for xyz, target in DataLoader(data, batch_size=4, sampler=sampler):
            logits = model(xyz, None).squeeze(-1)
            loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, target)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        epoch += 1
    return losses[:steps]


@pytest.mark.parametrize("name", ["pointnet2", "lfpfh", "subdivnet"])
def test_twenty_training_steps_give_the_same_losses_with_and_without_the_cache(name):
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        clouds = scene(12, 256, seed=3)
        labels = (clouds[..., 2] < -0.1).float()  # the bump
        with cache.disabled():
            want = _losses(name, clouds, labels, 20)
        got = _losses(name, clouds, labels, 20)
    finally:
        torch.set_num_threads(previous)
    assert cache.stats()["hits"] > 0
    assert got == want  # bit-equal: a cached structure is the one a fresh call returns
