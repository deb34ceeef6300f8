"""The shared numba decorator (rcvbench.jit) of the compiled kernels."""

from __future__ import annotations

import pytest

jit_module = pytest.importorskip("rcvbench.jit", reason="numba is not installed")


def test_the_kernels_compile_where_numba_cannot_cache_them(monkeypatch):
    # A read-only install without a writable home: numba refuses cache=True at decoration.
    real_njit = jit_module.numba.njit

    def njit(*args, cache=False, **kwargs):
        if cache:
            raise RuntimeError("cannot cache function 'f': no locator available for file")
        return real_njit(*args, **kwargs)

    monkeypatch.setattr(jit_module.numba, "njit", njit)

    def plus_one(x):
        return x + 1

    assert jit_module.jit(plus_one)(1) == 2
    assert jit_module.jit(fastmath=True)(plus_one)(2.0) == 3.0
