"""The viewer without a display: a PNG of one frame (:func:`snapshot`), on Vulkan (Mesa's
lavapipe is enough on a CPU-only machine: :func:`vulkan_missing` says what is absent)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from rcvbench.atomic import atomic_write_bytes
from rcvbench.errors import InputError, RecordingError
from rcvbench.recording.reader import timeline_range
from rcvbench.recording.viewer import _env, rerun_binary, resolve_recording

# --- Vulkan, for the headless viewer -------------------------------------------------------


def vulkan_icd_dirs() -> list[Path]:
    """Where the Vulkan loader looks for driver manifests (ICD json files) on Linux, in its
    order: $XDG_CONFIG_DIRS, /etc, $XDG_DATA_HOME, $XDG_DATA_DIRS (each + vulkan/icd.d)."""
    home = Path.home()
    config_dirs = os.environ.get("XDG_CONFIG_DIRS") or "/etc/xdg"
    data_home = os.environ.get("XDG_DATA_HOME") or str(home / ".local" / "share")
    data_dirs = os.environ.get("XDG_DATA_DIRS") or "/usr/local/share:/usr/share"
    roots = [*config_dirs.split(":"), "/usr/local/etc", "/etc", data_home, *data_dirs.split(":")]
    return list(dict.fromkeys(Path(r) / "vulkan" / "icd.d" for r in roots if r))


def vulkan_drivers() -> list[Path]:
    """The Vulkan driver manifests the loader would use whose driver library exists.

    ``VK_DRIVER_FILES`` / ``VK_ICD_FILENAMES`` (files or folders, ``:``-separated) replace
    the search, as they do for the loader (``VK_ICD_FILENAMES=/nonexistent``: no driver).
    Empty on a machine without one (on Debian: ``apt install mesa-vulkan-drivers``); the
    headless snapshot cannot render there.
    """
    override = os.environ.get("VK_DRIVER_FILES") or os.environ.get("VK_ICD_FILENAMES")
    if override is not None:
        candidates = []
        for entry in filter(None, override.split(os.pathsep)):
            p = Path(entry)
            candidates += sorted(p.glob("*.json")) if p.is_dir() else [p]
    else:
        candidates = [j for d in vulkan_icd_dirs() if d.is_dir() for j in sorted(d.glob("*.json"))]
    return [j for j in candidates if _icd_library_exists(j)]


def vulkan_missing() -> str | None:
    """Why the headless viewer cannot get a Vulkan device here, or None when it should."""
    import ctypes

    try:
        ctypes.CDLL("libvulkan.so.1" if sys.platform.startswith("linux") else "vulkan-1")
    except OSError:
        return "no Vulkan loader (libvulkan.so.1; on Debian: apt install mesa-vulkan-drivers)"
    if sys.platform.startswith("linux") and not vulkan_drivers():
        where = os.environ.get("VK_DRIVER_FILES") or os.environ.get("VK_ICD_FILENAMES")
        looked = where or ", ".join(str(d) for d in vulkan_icd_dirs())
        return (
            f"no Vulkan driver (no ICD manifest with its library in {looked}; "
            "on Debian: apt install mesa-vulkan-drivers)"
        )
    return None


def _icd_library_exists(manifest: Path) -> bool:
    import ctypes.util
    import json

    try:
        lib = json.loads(manifest.read_text())["ICD"]["library_path"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    if "/" in lib:  # absolute, or relative to the manifest
        return (manifest.parent / lib).is_file()
    return ctypes.util.find_library(lib.removeprefix("lib").split(".so")[0]) is not None


@dataclass(frozen=True)
class Snapshot:
    """What :func:`snapshot` rendered: the PNG and the viewer's own problem reports per view."""

    png: Path
    frame: int
    reports: tuple[str, ...]  # "view name: severity: summary", empty when every view is fine


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def snapshot(
    path: str | os.PathLike[str],
    frame: int,
    out_png: str | os.PathLike[str],
    *,
    width: int = 1600,
    height: int = 900,
    timeout: float = 120.0,
) -> Snapshot:
    """Render the viewer at ``frame`` to ``out_png``, headless (no display, no GPU needed).

    Starts the shipped viewer with ``--headless --renderer vulkan`` on a free local port,
    opens the recording, moves the time cursor to ``frame`` on the ``frame`` timeline and
    saves a screenshot (rerun's ``ViewerClient``). On a CPU-only Linux machine Vulkan comes
    from Mesa's lavapipe (Debian package ``mesa-vulkan-drivers``); without any Vulkan
    adapter the viewer cannot start and a RecordingError says so.
    """
    from rerun.experimental import ViewerClient

    rrd = resolve_recording(path).resolve()
    out_png = Path(out_png)
    if out_png.is_dir():
        raise InputError(
            f"{out_png}: is a directory (expected the PNG file to write, e.g. "
            f"{out_png / f'frame_{frame}.png'})"
        )
    frames = timeline_range(rrd, "frame")
    if frames is None or not frames[0] <= frame <= frames[1]:
        have = "no evaluated frames" if frames is None else f"frames {frames[0]}..{frames[1]}"
        raise RecordingError(f"{rrd}: --frame {frame} is not recorded ({have})")
    port = _free_port()
    log = tempfile.TemporaryFile(mode="w+")
    cmd = [
        str(rerun_binary()),
        "--headless",
        "--renderer",
        "vulkan",
        "--bind",
        "127.0.0.1",
        "--port",
        str(port),
        "--window-size",
        f"{width}x{height}",
        "--hide-welcome-screen",
    ]
    # RUST_LOG=error keeps informational toasts out of the picture.
    viewer = subprocess.Popen(
        cmd,
        stdout=log,
        stderr=subprocess.STDOUT,
        env=_env(RUST_LOG=os.environ.get("RCVBENCH_RERUN_LOG", "error")),
    )
    deadline = time.monotonic() + timeout

    def fail(why: str) -> RecordingError:
        log.seek(0)
        tail = " | ".join(line.strip() for line in log.read().splitlines()[-4:])
        viewer_said = f" (viewer: {tail})" if tail else ""
        return RecordingError(f"{rrd}: snapshot failed: {why}{viewer_said}")

    try:
        client = None
        while client is None:
            if viewer.poll() is not None:
                missing = vulkan_missing()
                raise fail(
                    f"the headless viewer exited with status {viewer.returncode}; "
                    + (missing or "it needs a working Vulkan driver")
                )
            if time.monotonic() > deadline:
                raise fail(f"the headless viewer did not answer within {timeout:.0f} s")
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                client.get_state()
            except Exception:  # not listening yet
                client = None
                time.sleep(0.2)
        client.open(str(rrd))
        state = client.get_state()
        while state.loading and time.monotonic() < deadline:
            time.sleep(0.2)
            state = client.get_state()
        client.set_time("frame", sequence=int(frame), play_state="paused")
        # The catalog streams chunks in on demand: repaint until two pictures agree.
        png, previous = b"", None
        while png != previous and time.monotonic() < deadline:
            time.sleep(0.5)
            previous, png = png, client.take_screenshot()
        if not png:
            raise fail("the viewer returned an empty screenshot")
        # Views report their problems (e.g. a 2D entity without a pinhole) once drawn.
        reports = tuple(
            f"{v.name}: {r.severity}: {r.summary}"
            for v in client.get_state().views
            for r in v.reports
        )
        atomic_write_bytes(out_png, png)
        return Snapshot(out_png, int(frame), reports)
    except RecordingError:
        raise
    except Exception as e:  # the viewer's control API: a timeout or a refused request
        raise fail(f"{type(e).__name__}: {e}") from None
    finally:
        viewer.terminate()
        try:
            viewer.wait(10)
        except subprocess.TimeoutExpired:
            viewer.kill()
            viewer.wait()
        log.close()
