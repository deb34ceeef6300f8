"""nox sessions: the README's two commands (`demo`, `tests`) plus lint, bench, ablation, report.

Virtual environments are reused between invocations (torch and open3d are large); pass
`--no-reuse-existing-virtualenvs` to rebuild one from scratch.
"""

import nox

nox.options.reuse_existing_virtualenvs = True
# Two cores: OpenMP threads that spin-wait between torch ops starve the other core's work
# (a vote measured 116-300 ms spinning vs ~7 ms passive on the 2-core machine).
THREADS_ENV = {"OMP_NUM_THREADS": "2", "OMP_WAIT_POLICY": "PASSIVE"}
nox.options.sessions = ["tests"]
PYTHON = "3.11"


def _install(session: nox.Session, extras: str = "") -> None:
    """rcvbench (editable) with only the extras this session needs: torch and open3d are
    gigabytes already, and the demo needs neither pytest, ruff nor ray."""
    session.install("-e", f".[{extras}]" if extras else ".")


@nox.session(python=PYTHON)
def tests(session: nox.Session) -> None:
    """The test suite on the `ci` preset (benchmarks are skipped; see `bench`)."""
    _install(session, "test")
    session.run("pytest", "-q", "--benchmark-skip", *session.posargs, env=THREADS_ENV)


@nox.session(python=PYTHON)
def lint(session: nox.Session) -> None:
    """ruff check and ruff format --check."""
    session.install("ruff")
    session.run("ruff", "check", ".")
    session.run("ruff", "format", "--check", ".")


@nox.session(python=PYTHON)
def bench(session: nox.Session) -> None:
    """pytest-benchmark over tests/benchmarks; JSON lands in .benchmarks/."""
    _install(session, "test")
    session.run(
        "pytest",
        "tests/benchmarks",
        "--benchmark-only",
        "--benchmark-columns=min,median,mean,max,rounds",
        "--benchmark-autosave",
        *session.posargs,
        env=THREADS_ENV,
    )


@nox.session(python=PYTHON)
def demo(session: nox.Session) -> None:
    """The main job on the built-in synthetic dataset: the easy level and preset, in demo/."""
    _install(session)
    args = session.posargs or ["--preset", "easy", "--out", "demo"]
    session.run("rcvbench", "demo", *args, env={"OMP_WAIT_POLICY": "PASSIVE"})


@nox.session(python=PYTHON)
def ablation(session: nox.Session) -> None:
    """An ablation matrix: `nox -s ablation -- ablations/X.toml [--executor ray]`."""
    _install(session, "ray")
    session.run("rcvbench", "ablate", *(session.posargs or ["ablations/demo.toml"]))


@nox.session(python=PYTHON)
def report(session: nox.Session) -> None:
    """Reports of every matrix already run (or those named): reports/<matrix>.md/.tex."""
    import pathlib

    _install(session)
    matrices = session.posargs or [
        str(p)
        for p in sorted(pathlib.Path("ablations").glob("*.toml"))
        if (pathlib.Path("runs") / p.stem / "results.parquet").exists()
    ]
    if not matrices:
        session.error("no matrix has results under runs/; run `nox -s ablation -- X.toml`")
    session.run("rcvbench", "report", *matrices)
