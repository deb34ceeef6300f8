"""A function run in a second Python process while this one goes on (a cascade's ED_M beside
its ED_S: ``train.side_process``).

The second process is a fresh interpreter (``python -c``), not multiprocessing's spawn,
which imports the caller's main script again: an unguarded script would start its own work
over. It imports the same rcvbench as this process, wherever ``sys.path`` found it. The
function and its arguments travel pickled (the function by reference, so it must be a
module-level one), and so do its return value or the exception it raised.

Files: a temporary folder per job (``args.pkl`` in, ``result.pkl`` out, written to a
temporary name and renamed), removed by :meth:`Aside.close`.
"""

from __future__ import annotations

import os
import pickle
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rcvbench.atomic import atomic_write_bytes

_CHILD = "import sys; from rcvbench import aside; aside._main(sys.argv[1])"


class Aside:
    """``function(*args)`` in a new Python process, started at once.

    label: names the job in the error raised when the process ends without a result.
    :meth:`result` waits for it and returns what it returned, or raises what it raised;
    :meth:`close` ends a process still running (so an interrupted caller leaves none
    behind) and removes the job's files.
    """

    def __init__(self, label: str, function: Callable[..., Any], *args: Any) -> None:
        self.label = label
        self._job = Path(tempfile.mkdtemp(prefix="rcvbench-aside-"))
        (self._job / "args.pkl").write_bytes(pickle.dumps((function, args)))
        here = str(Path(__file__).resolve().parents[1])  # the rcvbench this process imported
        path = os.pathsep.join(filter(None, [here, os.environ.get("PYTHONPATH")]))
        self._process = subprocess.Popen(
            [sys.executable, "-c", _CHILD, str(self._job)], env={**os.environ, "PYTHONPATH": path}
        )

    def result(self) -> Any:
        code = self._process.wait()
        path = self._job / "result.pkl"
        if not path.exists():
            raise RuntimeError(
                f"{self.label}: its process ended without a result (exit code {code})"
            )
        ok, payload = pickle.loads(path.read_bytes())
        if not ok:
            raise payload
        return payload

    def close(self) -> None:
        if self._process.poll() is None:
            self._process.terminate()
            self._process.wait()
        shutil.rmtree(self._job, ignore_errors=True)


def _main(job: str) -> None:
    """The second process: run the job in ``job/args.pkl``; ``job/result.pkl`` gets
    (True, its return value) or (False, the exception it raised)."""
    folder = Path(job)
    function, args = pickle.loads((folder / "args.pkl").read_bytes())
    try:
        outcome: tuple[bool, Any] = (True, function(*args))
    except Exception as err:  # handed to the caller, which raises it
        outcome = (False, err)
    atomic_write_bytes(folder / "result.pkl", pickle.dumps(outcome))
