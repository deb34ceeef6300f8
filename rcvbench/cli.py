"""The ``rcvbench`` command.

Each subcommand is a pair of functions: ``_args_<name>(parser)`` declares its arguments and
``_run_<name>(args)`` does the work, importing the stage it needs only when it runs (so
``--help`` is fast and a run without recording never imports rerun). Errors a user can
cause are :class:`~rcvbench.errors.RcvbenchError`: printed on one line, exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

from rcvbench.errors import RcvbenchError

Command = tuple[str, str, Callable[[argparse.ArgumentParser], None], Callable[..., int | None]]
COMMANDS: list[Command] = []


def command(name: str, help: str, add_args: Callable[[argparse.ArgumentParser], None]):
    """Register the decorated ``_run_<name>(args)`` as subcommand ``name``."""

    def wrap(run: Callable[..., int | None]) -> Callable[..., int | None]:
        COMMANDS.append((name, help, add_args, run))
        return run

    return wrap


# --- synth ---------------------------------------------------------------------------------

def _args_synth(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, type=Path, help="dataset root to write")
    p.add_argument("--preset", default="smoke", help="size preset: ci | smoke | paper")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same files)")
    p.add_argument("--no-noise", action="store_true", help="exact ray-cast depth, no sensor model")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


@command("synth", "generate the built-in synthetic BOP dataset", _args_synth)
def _run_synth(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from rcvbench.config import preset
    from rcvbench.data import synth

    cfg = preset(args.preset).synth
    if args.no_noise:
        cfg = replace(cfg, noise=False)
    report = synth.generate(args.out, cfg, seed=args.seed, progress=not args.quiet)
    print(synth.format_report(report))
    return 0


# --- info ----------------------------------------------------------------------------------

def _args_info(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path, help="BOP dataset root")


@command("info", "objects, splits, frame counts and visibility statistics of a BOP dataset",
         _args_info)
def _run_info(args: argparse.Namespace) -> int:
    from rcvbench.data import bop

    print(bop.format_info(bop.BopDataset(args.dataset).info()))
    return 0


# --- entry point ---------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rcvbench",
        description="Benchmarks and ablations for RCVPose3D keypoint cascade voting.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, help, add_args, run in COMMANDS:
        p = sub.add_parser(name, help=help, description=help)
        add_args(p)
        p.set_defaults(_run=run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except RcvbenchError as e:
        print(f"rcvbench {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"rcvbench {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
