"""The ``rcvbench claims`` verb: its arguments (:func:`add_arguments`), the run
(:func:`run`) and ``python -m rcvbench.claims`` (:func:`main`)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from rcvbench.claims.catalogue import CLAIMS
from rcvbench.claims.claim import ClaimError
from rcvbench.claims.markdown import claims_markdown, verdict_line
from rcvbench.claims.results import MatrixResults, load_results
from rcvbench.claims.verdicts import evaluate_claims
from rcvbench.errors import RcvbenchError

# --- the command -----------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``rcvbench claims`` arguments (the CLI verb calls this and :func:`run`)."""
    p.add_argument(
        "matrix",
        type=Path,
        nargs="*",
        help="matrix files (default: every matrix a claim names, ablations/<name>.toml)",
    )
    p.add_argument("--runs", type=Path, default=Path("runs"), help="run store root")
    p.add_argument("--reports", type=Path, default=Path("reports"), help="report folder")
    p.add_argument(
        "--results",
        action="append",
        default=[],
        metavar="NAME=PATH",
        help="a matrix's results file (results.parquet or <name>_results.csv), instead of "
        "the run store's or the report's",
    )
    p.add_argument("--out", type=Path, default=Path("reports/claims.md"), help="Markdown file")


def _overrides(items: Sequence[str]) -> dict[str, Path]:
    out = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise ClaimError(f"--results {item!r}: expected NAME=PATH (e.g. backends=x.csv)")
        out[name] = Path(path)
    return out


def run(args: argparse.Namespace) -> int:
    """Evaluate the claims on the named matrices' results; print and write ``args.out``."""
    from rcvbench.atomic import atomic_write_text

    overrides = _overrides(args.results)
    paths = list(args.matrix) or [Path(f) for f in dict.fromkeys(c.matrix_file for c in CLAIMS)]
    results: dict[str, MatrixResults | None] = {}
    for path in paths:
        name, res = load_results(path, args.runs, args.reports, overrides)
        results[name] = res
    unused = sorted(set(overrides) - set(results))
    if unused:
        raise ClaimError(f"--results names matrices not given: {', '.join(unused)}")
    claims = [c for c in CLAIMS if c.matrix in results]
    for name in results:
        if not any(c.matrix == name for c in claims):
            print(f"note: no claim is tested on {name}", file=sys.stderr)
    verdicts = evaluate_claims(results, claims)
    for v in verdicts:
        print(verdict_line(v))
    command = "rcvbench claims " + " ".join(
        [*(str(p) for p in args.matrix), *(f"--results {r}" for r in args.results)]
    )
    atomic_write_text(args.out, claims_markdown(verdicts, command.strip()))
    print(f"{args.out}: {len(verdicts)} claims")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rcvbench.claims [matrix ...]``; an error users cause exits 2."""
    from rcvbench import claims  # its description: the package docstring's first line

    description = claims.__doc__.splitlines()[0]
    p = argparse.ArgumentParser(prog="rcvbench claims", description=description)
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run(args)
    except RcvbenchError as e:
        print(f"rcvbench claims: error: {e}", file=sys.stderr)
        return 2
