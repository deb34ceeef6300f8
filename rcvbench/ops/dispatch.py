"""Whether the CPU coordinate ops take the compiled kernels (:mod:`rcvbench.ops.compiled`).

One switch for FPS and the ball query: on where numba is installed, off with
``RCVBENCH_OPS_COMPILED=0`` in the environment or :func:`set_compiled` (then ``"auto"``
takes the NumPy FPS and the SciPy KD-tree, which return the same results, slower).
"""

from __future__ import annotations

import importlib.util
import os

from rcvbench.errors import InputError

HAS_NUMBA = importlib.util.find_spec("numba") is not None
_OFF = ("0", "false", "off", "no")
_enabled = os.environ.get("RCVBENCH_OPS_COMPILED", "").strip().lower() not in _OFF


def compiled() -> bool:
    """True when ``impl="auto"`` takes the compiled kernels on CPU."""
    return HAS_NUMBA and _enabled


def set_compiled(on: bool) -> bool:
    """Turn the compiled kernels on or off for ``impl="auto"``; returns the previous setting."""
    global _enabled
    previous, _enabled = _enabled, bool(on)
    return previous


def check_impl(op: str, impl: str) -> None:
    """An explicit ``impl="compiled"`` needs numba: an InputError naming ``op`` otherwise."""
    if impl == "compiled" and not HAS_NUMBA:
        raise InputError(f"{op}: impl = 'compiled' needs numba, which is not installed")
