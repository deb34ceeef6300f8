"""The one numba decorator of the compiled kernels (voting's search, the ops' FPS and ball
query): ``njit``, cached on disk, releasing the GIL. Imported only by those modules, which
need numba anyway."""

from __future__ import annotations

import numba


def jit(fn=None, fastmath=False):
    """numba.njit, compiled once and cached on disk (seconds the first time, then loaded;
    where numba finds no writable cache location, compiled in every process instead).
    ``fastmath`` only where the results need no exact float order (bounds with margins)."""
    if fn is None:
        return lambda f: jit(f, fastmath)
    try:
        return numba.njit(cache=True, nogil=True, fastmath=fastmath)(fn)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return numba.njit(nogil=True, fastmath=fastmath)(fn)
