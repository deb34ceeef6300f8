"""A memo of coordinate-only op results, per batch element, behind the existing ops.

Training samples keep their coordinates from epoch to epoch (there is no augmentation), so
the FPS centres, ball-query and kNN indices (with their distances, hence interpolation
weights), normals, FPFH histograms and triangulations of a sample come out the same every
time it is seen. The ops in this package look each batch element up here first: the key is
the op, its parameters and an exact digest of the element's coordinate bytes (SHA-1 of the
raw float bytes, with dtype and shape), so a batch re-collated in another order still hits,
and a changed coordinate (a new sample, augmentation, a perturbed point) is a different key
and never hits. Only the elements that miss are computed, batched, by the op's own code,
which handles every batch element independently: a cached result is the one a fresh call
returns (``tests/test_ops_cache.py`` holds every cached op to that).

What is cached: results without a gradient that depend only on 3-D coordinates (inputs that
require grad, and feature-space kNN, are computed as before). Indices are stored in the
smallest integer type that holds them (int16 below 2^15 points) and returned as int64.

Memory: an LRU with a byte cap (default 1 GiB, ``RCVBENCH_OPS_CACHE_MB``); the smoke preset's
pointnet2 ED_S takes about 0.1 MiB per sample (see docs/profile.md).

Devices: on by default for CPU tensors only. On CUDA the key would need the coordinates on
the host (a device-to-host copy and a sync per op) while the brute-force ops it saves run in
milliseconds there; ``configure(devices=("cpu", "cuda"))`` turns it on anyway (results are
then kept in GPU memory, counted against the cap).

Switches: ``RCVBENCH_OPS_CACHE=0`` in the environment, :func:`set_enabled`, or
``with rcvbench.ops.cache.disabled(): ...`` (:func:`switch`); :func:`clear` empties it and
:func:`stats` counts hits, misses and bytes.
"""

from __future__ import annotations

import hashlib
import os
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import torch

from rcvbench.errors import ConfigError, InputError
from rcvbench.ops.dispatch import env_flag

DEFAULT_MAX_MB = 1024
_ENTRY_OVERHEAD = 256  # bytes of Python bookkeeping per entry (key, tuple, tensor objects)


def _env_mb(name: str, default: int) -> int:
    value = os.environ.get(name, "").strip()
    if not value:
        return default
    try:
        mb = int(value)
    except ValueError:
        raise ConfigError(f"{name} = {value!r} must be a whole number of MiB") from None
    if mb < 0:
        raise ConfigError(f"{name} = {mb} must be >= 0 (MiB)")
    return mb


class Entry:
    """One cached result: its tensors, stored compacted, and the dtypes they were computed in."""

    __slots__ = ("tensors", "dtypes", "nbytes")

    def __init__(self, tensors: Sequence[torch.Tensor], dtypes: Sequence[torch.dtype]):
        """tensors: compacted (see :func:`_compact`), each owning its storage."""
        self.tensors = tuple(tensors)
        self.dtypes = tuple(dtypes)
        self.nbytes = _ENTRY_OVERHEAD + sum(t.numel() * t.element_size() for t in self.tensors)


class CoordinateCache:
    """An LRU of :class:`Entry` under a byte cap; thread-safe.

    ``max_bytes = 0`` keeps nothing. An entry larger than the cap is not stored.
    """

    def __init__(self, max_bytes: int):
        self.max_bytes = int(max_bytes)
        self._entries: OrderedDict[tuple, Entry] = OrderedDict()
        self.bytes = 0
        self.hits = 0
        self.misses = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._entries)

    def get(self, key: tuple) -> Entry | None:
        with self._lock:
            entry = self._entries.get(key)
            if entry is None:
                self.misses += 1
                return None
            self._entries.move_to_end(key)
            self.hits += 1
            return entry

    def put(self, key: tuple, entry: Entry) -> None:
        with self._lock:
            if entry.nbytes > self.max_bytes:
                return
            old = self._entries.pop(key, None)
            if old is not None:
                self.bytes -= old.nbytes
            self._entries[key] = entry
            self.bytes += entry.nbytes
            self._evict()

    def _evict(self) -> None:
        while self._entries and self.bytes > self.max_bytes:
            _, old = self._entries.popitem(last=False)
            self.bytes -= old.nbytes

    def resize(self, max_bytes: int) -> None:
        with self._lock:
            self.max_bytes = int(max_bytes)
            self._evict()

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()
            self.bytes = self.hits = self.misses = 0


_CACHE = CoordinateCache(_env_mb("RCVBENCH_OPS_CACHE_MB", DEFAULT_MAX_MB) * 2**20)
_state = {"enabled": env_flag("RCVBENCH_OPS_CACHE"), "devices": frozenset({"cpu"})}
_local = threading.local()  # .computing: inside a miss, nested ops bypass the cache


# --- the switches ---------------------------------------------------------------------------


def enabled() -> bool:
    """Whether the ops consult the cache (for tensors on a cached device)."""
    return bool(_state["enabled"])


def set_enabled(flag: bool) -> None:
    """Turn the cache on or off for this process (entries are kept; see :func:`clear`)."""
    _state["enabled"] = bool(flag)


@contextmanager
def switch(on: bool) -> Iterator[None]:
    """``with switch(False): ...`` (or True): the cache off (on) inside the block only."""
    before = _state["enabled"]
    _state["enabled"] = bool(on)
    try:
        yield
    finally:
        _state["enabled"] = before


def disabled():
    """``with disabled(): ...`` computes every op afresh inside the block."""
    return switch(False)


def configure(max_bytes: int | None = None, devices: Sequence[str] | None = None) -> None:
    """Set the byte cap (evicting down to it) and/or the device types that are cached."""
    if max_bytes is not None:
        if not isinstance(max_bytes, int) or isinstance(max_bytes, bool) or max_bytes < 0:
            raise InputError(f"ops.cache.configure: max_bytes = {max_bytes!r} must be an int >= 0")
        _CACHE.resize(max_bytes)
    if devices is not None:
        bad = [d for d in devices if d not in ("cpu", "cuda", "mps")]
        if bad:
            raise InputError(
                f"ops.cache.configure: devices {bad} are not device types (cpu, cuda, mps)"
            )
        _state["devices"] = frozenset(devices)


def clear() -> None:
    """Drop every entry and reset the counters."""
    _CACHE.clear()


def stats() -> dict[str, int | bool]:
    """hits, misses (per batch element), entries, bytes, max_bytes, enabled."""
    return {
        "hits": _CACHE.hits,
        "misses": _CACHE.misses,
        "entries": len(_CACHE),
        "bytes": _CACHE.bytes,
        "max_bytes": _CACHE.max_bytes,
        "enabled": enabled(),
    }


# --- keys -----------------------------------------------------------------------------------


def _active(tensors: Sequence[torch.Tensor]) -> bool:
    if not _state["enabled"] or getattr(_local, "computing", False) or _CACHE.max_bytes == 0:
        return False
    return all(t.device.type in _state["devices"] and not t.requires_grad for t in tensors)


def _digest(t: torch.Tensor) -> bytes:
    """SHA-1 of the tensor's dtype, shape and raw bytes: equal digests mean byte-equal
    tensors (up to a SHA-1 collision, which chance does not produce; -0.0 and 0.0 differ)."""
    a = t.detach()
    if a.device.type != "cpu":
        a = a.cpu()
    h = hashlib.sha1(f"{a.dtype}{tuple(a.shape)}".encode())
    if a.numel():  # as bytes: any dtype (NumPy has no bfloat16), no copy if contiguous
        h.update(a.contiguous().reshape(-1).view(torch.uint8).numpy())
    return h.digest()


def _element_keys(op: str, params: tuple, inputs: Sequence[torch.Tensor]) -> list[tuple]:
    b = inputs[0].shape[0]
    return [(op, params, *(_digest(t[i]) for t in inputs)) for i in range(b)]


def _compact(t: torch.Tensor) -> torch.Tensor:
    """int64 indices in the smallest type that holds them (one check for a whole batch);
    other tensors as they are."""
    if t.dtype == torch.long and t.numel():
        lo, hi = (int(v) for v in torch.aminmax(t))
        for small in (torch.int16, torch.int32):
            info = torch.iinfo(small)
            if info.min <= lo and hi <= info.max:
                return t.to(small)
    return t


@contextmanager
def _computing() -> Iterator[None]:
    before = getattr(_local, "computing", False)
    _local.computing = True
    try:
        yield
    finally:
        _local.computing = before


# --- the memo -------------------------------------------------------------------------------


def batched(
    op: str,
    params: tuple,
    inputs: Sequence[torch.Tensor],
    compute: Callable[..., tuple[torch.Tensor, ...]],
) -> tuple[torch.Tensor, ...]:
    """``compute(*inputs)`` through the cache, one entry per batch element.

    inputs: tensors with the batch on dim 0 (B, ...), coordinates only. ``compute`` maps
    inputs (b, ...) to a tuple of tensors (b, ...) and must treat every batch element
    independently. ``params``: everything else the result depends on (hashable).
    Returns the tuple for all B elements: the cached ones, with the misses computed in one
    call on the sub-batch they form. The returned tensors are new (the caller may write).
    """
    if not _active(inputs):
        return compute(*inputs)
    keys = _element_keys(op, params, inputs)
    found = [_CACHE.get(k) for k in keys]
    missing = [i for i, f in enumerate(found) if f is None]
    if missing:
        with _computing():
            if len(missing) == len(keys):
                out = compute(*inputs)
            else:
                pick = torch.tensor(missing, device=inputs[0].device)
                out = compute(*(t.index_select(0, pick) for t in inputs))
        dtypes = [o.dtype for o in out]
        small = [_compact(o) for o in out]
        for j, i in enumerate(missing):  # each entry owns its rows (eviction frees them)
            found[i] = Entry([t[j].clone() for t in small], dtypes)
            _CACHE.put(keys[i], found[i])
        if len(missing) == len(keys):
            return out
    dtypes = found[0].dtypes
    return tuple(torch.stack([f.tensors[n] for f in found]).to(d) for n, d in enumerate(dtypes))


def single(
    op: str,
    params: tuple,
    inputs: Sequence[torch.Tensor],
    compute: Callable[..., tuple[torch.Tensor, ...]],
) -> tuple[torch.Tensor, ...]:
    """``compute(*inputs)`` through the cache for an op without a batch axis (one entry).
    The returned tensors are new (the caller may write to them)."""
    if not _active(inputs):
        return compute(*inputs)
    key = (op, params, *(_digest(t) for t in inputs))
    entry = _CACHE.get(key)
    if entry is None:
        with _computing():
            out = compute(*inputs)
        _CACHE.put(key, Entry([_compact(o).clone() for o in out], [o.dtype for o in out]))
        return out
    return tuple(t.to(d, copy=True) for t, d in zip(entry.tensors, entry.dtypes))
