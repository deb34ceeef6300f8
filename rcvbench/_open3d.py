"""open3d, imported through here so that it loads on a machine without Debian's libusb.

open3d's Linux wheel links ``libusb-1.0.so.0`` (for RealSense cameras we never use) and does
not ship it, so ``import open3d`` fails on a clean machine without the ``libusb-1.0-0``
package, and with it the synthetic dataset, the features and ICP. The ``libusb-package``
wheel (a dependency on Linux) ships that library; loading it with ``RTLD_GLOBAL`` before
open3d lets the dynamic linker resolve open3d's ``libusb-1.0.so.0`` to it (same soname). A
system libusb, when there is one, is used as it is.

Every ``import open3d`` in rcvbench goes through here::

    from rcvbench._open3d import open3d as o3d   # at first use: open3d takes seconds

Importing this module is cheap: open3d itself loads on first access of ``open3d``.
"""

from __future__ import annotations

import ctypes
import sys
from typing import Any

LIBUSB_SONAME = "libusb-1.0.so.0"
_preloaded: str | None = None


def preload_libusb() -> str | None:
    """Make ``libusb-1.0.so.0`` loadable for open3d; the library used (None: not needed or
    not found, e.g. not Linux). Idempotent."""
    global _preloaded
    if _preloaded is not None or not sys.platform.startswith("linux"):
        return _preloaded
    try:
        ctypes.CDLL(LIBUSB_SONAME, mode=ctypes.RTLD_GLOBAL)  # the system's, if installed
        _preloaded = LIBUSB_SONAME
    except OSError:
        bundled = _bundled_libusb()
        if bundled is not None:
            ctypes.CDLL(bundled, mode=ctypes.RTLD_GLOBAL)
            _preloaded = bundled
    return _preloaded


def _bundled_libusb() -> str | None:
    """The libusb shipped in the ``libusb-package`` wheel, or None when it is absent."""
    try:
        import libusb_package
    except ImportError:
        return None
    path = libusb_package.get_library_path()
    return None if path is None else str(path)


def __getattr__(name: str) -> Any:
    if name == "open3d":
        preload_libusb()
        try:
            import open3d
        except ImportError as e:
            if "libusb" not in str(e):
                raise
            raise ImportError(
                f"{e} (open3d needs libusb: pip install libusb-package, or on Debian "
                "apt install libusb-1.0-0)"
            ) from e
        return open3d
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["preload_libusb", "LIBUSB_SONAME"]
