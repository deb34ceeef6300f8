"""Whether the CPU coordinate ops take the compiled kernels (:mod:`rcvbench.ops.compiled`).

One switch for FPS, the ball query and the max pool's forward: on where numba is
installed, off with ``RCVBENCH_OPS_COMPILED=0`` in the environment or :func:`set_compiled`
(then ``"auto"`` takes the NumPy FPS, the SciPy KD-tree and torch's max, which return the
same results, slower). :func:`env_flag` reads every ops switch from the environment.
"""

from __future__ import annotations

import importlib.util
import os

from rcvbench.errors import InputError

OFF_WORDS = ("0", "false", "off", "no")


def env_flag(name: str, default: bool = True, off: tuple[str, ...] = ()) -> bool:
    """An on/off switch from environment variable ``name``: ``default`` when it is unset or
    empty, off when it is one of :data:`OFF_WORDS` or ``off`` (any case), on otherwise."""
    value = os.environ.get(name, "").strip().lower()
    if not value:
        return default
    return value not in OFF_WORDS + off


HAS_NUMBA = importlib.util.find_spec("numba") is not None
_enabled = env_flag("RCVBENCH_OPS_COMPILED")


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
