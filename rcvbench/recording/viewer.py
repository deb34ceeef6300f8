"""Opening a recording in the Rerun viewer shipped with the pinned rerun-sdk wheel."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from rcvbench.errors import RecordingError
from rcvbench.recording.layout import RECORDING_FILE


def rerun_binary() -> Path:
    """The ``rerun`` executable shipped in the pinned rerun-sdk wheel."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
    if not exe.is_file():
        found = shutil.which("rerun")
        if found is None:
            raise RecordingError(
                f"{exe}: the rerun viewer binary is missing (pip install rerun-sdk==0.41.0)"
            )
        exe = Path(found)
    return exe


def _env(**extra: str) -> dict[str, str]:
    return {**os.environ, **extra}


def _run_rerun(args: list[str], timeout: float = 300) -> str:
    proc = subprocess.run(
        [str(rerun_binary()), *args], capture_output=True, text=True, env=_env(), timeout=timeout
    )
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        raise RecordingError(
            f"rerun {' '.join(args)} failed ({proc.returncode}): " + " | ".join(tail)
        )
    return proc.stdout


def resolve_recording(path: str | os.PathLike[str]) -> Path:
    """A run directory or an .rrd file -> the .rrd file (RecordingError if missing)."""
    path = Path(path)
    if path.is_dir():
        path = path / RECORDING_FILE
    if not path.is_file():
        raise RecordingError(
            f"{path}: no such recording (expected a run directory holding "
            f"{RECORDING_FILE}, or an .rrd file)"
        )
    return path


def viewer_command(
    path: str | os.PathLike[str], web: bool = False, host: str = "127.0.0.1"
) -> list[str]:
    """The command line that opens ``path`` in the Rerun viewer (native, or web with ``web``).

    host: the address its servers listen on (rerun's default is every interface, 0.0.0.0);
    this machine only unless asked."""
    cmd = [str(rerun_binary()), str(resolve_recording(path)), "--bind", host]
    return cmd + ["--web-viewer"] if web else cmd


def view(path: str | os.PathLike[str], web: bool = False, host: str = "127.0.0.1") -> int:
    """Open a recording in the Rerun viewer and wait for it to close; its exit status."""
    cmd = viewer_command(path, web, host)
    if (
        sys.platform.startswith("linux")
        and not web
        and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    ):
        raise RecordingError(
            f"{cmd[1]}: no display (DISPLAY/WAYLAND_DISPLAY unset) for the "
            "native viewer; use --web, or `rcvbench snapshot` for a PNG"
        )
    return subprocess.call(cmd, env=_env())
