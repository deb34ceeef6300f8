"""The ``rcvbench`` command.

Each subcommand is a pair of functions: ``_args_<name>(parser)`` declares its arguments and
``_run_<name>(args)`` does the work, importing the stage it needs only when it runs (so
``--help`` is fast and a run without recording never imports rerun). Errors a user can
cause are :class:`~rcvbench.errors.RcvbenchError`: printed on one line, exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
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
    p.add_argument("--preset", default="easy", help="size preset: ci | easy | medium | lmo | paper")
    p.add_argument("--level", help="easy | medium | lmo (default: the preset's synth.level)")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same files)")
    p.add_argument("--no-noise", action="store_true", help="exact ray-cast depth, no sensor model")
    p.add_argument("--train-scenes", type=int, help="train scenes (default: the preset's)")
    p.add_argument("--test-scenes", type=int, help="test scenes (default: the preset's)")
    p.add_argument("--test-frames", type=int, help="frames per test scene (default: the preset's)")
    p.add_argument(
        "--train-like-test",
        type=float,
        help="share of training scenes in the test split's style, 0-1 (synth.train_like_test)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


# synth options that set a SynthConfig field of the same meaning
_SYNTH_SIZES = {
    "train_scenes": "train_scenes",
    "test_scenes": "test_scenes",
    "test_frames": "test_frames_per_scene",
}


@command("synth", "generate the built-in synthetic BOP dataset", _args_synth)
def _run_synth(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from rcvbench.config import preset, validate
    from rcvbench.data import synth
    from rcvbench.errors import ConfigError

    cfg = preset(args.preset).synth
    if args.level:
        cfg = replace(cfg, level=synth.level(args.level).name)
    if args.no_noise:
        cfg = replace(cfg, noise=False)
    for option, field in _SYNTH_SIZES.items():
        value = getattr(args, option)
        if value is None:
            continue
        least = 0 if option == "train_scenes" else 1  # a test split needs a scene
        if value < least:
            flag = "--" + option.replace("_", "-")
            raise ConfigError(f"{flag}: expected a count >= {least}, got {value}")
        cfg = replace(cfg, **{field: value})
    if args.train_like_test is not None:
        cfg = replace(cfg, train_like_test=args.train_like_test)
        validate(replace(preset(args.preset), synth=cfg), "--train-like-test")
    report = synth.generate(args.out, cfg, seed=args.seed, progress=not args.quiet)
    print(synth.format_report(report))
    return 0


# --- info ----------------------------------------------------------------------------------


def _args_info(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path, help="BOP dataset root")


@command(
    "info", "objects, splits, frame counts and visibility statistics of a BOP dataset", _args_info
)
def _run_info(args: argparse.Namespace) -> int:
    from rcvbench.data import bop

    dataset = bop.BopDataset(args.dataset)
    print(bop.format_info(dataset.info()))
    n, bad = bop.truncated_pngs(dataset)
    if bad:
        from rcvbench.errors import DatasetError

        raise DatasetError(
            f"{bad[0]}: truncated PNG (it does not end with a PNG IEND chunk); {len(bad)} of "
            f"the {n} depth and mask PNGs under {dataset.root} are (training would stop there)"
        )
    print(f"\nimages: {n} depth and mask PNGs, each complete")
    return 0


# --- view / rrd-summary / snapshot (rcvbench.recording) ------------------------------------


def _args_view(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", type=Path, help="run directory (holding recording.rrd) or an .rrd file")
    p.add_argument("--web", action="store_true", help="open the web viewer instead of a window")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address the viewer's servers listen on (default 127.0.0.1: this machine only; "
        "0.0.0.0 to let other machines connect)",
    )


@command("view", "open a run's recording in the Rerun viewer", _args_view)
def _run_view(args: argparse.Namespace) -> int:
    from rcvbench import recording

    return recording.view(args.run, web=args.web, host=args.host)


def _args_rrd_summary(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path, help="an .rrd file or a run directory")


@command(
    "rrd-summary", "entity paths, component types and row counts of a recording", _args_rrd_summary
)
def _run_rrd_summary(args: argparse.Namespace) -> int:
    from rcvbench import recording

    path = recording.resolve_recording(args.file)
    print(recording.format_rrd_summary(path, recording.rrd_summary(path)))
    return 0


def _args_snapshot(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", type=Path, help="run directory (holding recording.rrd) or an .rrd file")
    p.add_argument("--frame", type=int, required=True, help="frame index to show")
    p.add_argument("--out", type=Path, required=True, help="PNG file to write")
    p.add_argument("--size", default="1600x900", help="viewer window WIDTHxHEIGHT (points)")


@command(
    "snapshot",
    "render the viewer at one frame to a PNG, headless (Vulkan, CPU is fine)",
    _args_snapshot,
)
def _run_snapshot(args: argparse.Namespace) -> int:
    from rcvbench import recording
    from rcvbench.errors import InputError

    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise InputError(f"--size {args.size!r}: expected WIDTHxHEIGHT, e.g. 1600x900") from None
    shot = recording.snapshot(args.run, args.frame, args.out, width=width, height=height)
    for report in shot.reports:
        print(f"viewer: {report}", file=sys.stderr)
    print(f"{shot.png}: frame {shot.frame}")
    return 0


# --- train ---------------------------------------------------------------------------------


def _args_train(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, help="TOML config (names a preset, overrides fields)")
    p.add_argument(
        "--preset",
        help="ci | easy | medium | lmo | paper: the preset to start from (replaces "
        "the config file's; without --config, the preset alone)",
    )
    p.add_argument("--out", type=Path, help="run directory (default runs/<config name>)")
    p.add_argument(
        "--no-resume",
        action="store_true",
        help="start over, deleting this run's checkpoints (default: resume)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _train_config(args: argparse.Namespace):
    import tomllib

    from rcvbench.config import PRESETS, from_dict, load, preset
    from rcvbench.errors import ConfigError

    if args.preset is not None and args.preset not in PRESETS:
        raise ConfigError(f"train: --preset {args.preset!r} is not one of {', '.join(PRESETS)}")
    if args.config is None:
        if args.preset is None:
            raise ConfigError("train: give --config FILE or --preset NAME")
        return preset(args.preset)
    if args.preset is None:
        return load(args.config)
    load(args.config)  # a missing or malformed file is reported as such
    d = tomllib.loads(args.config.read_text())
    return from_dict({**d, "preset": args.preset}, str(args.config))


@command("train", "train the networks of a config (resumes an interrupted run)", _args_train)
def _run_train(args: argparse.Namespace) -> int:
    from rcvbench import train, validation

    cfg = _train_config(args)
    out = args.out or Path("runs") / cfg.name
    with _undo_on_refusal(out):
        result = train.train(cfg, out, resume=not args.no_resume, progress=not args.quiet)
    for obj_id, nets in result.history.items():
        for network, rows in nets.items():
            best = validation.best_row(rows)
            if best is not None:
                print(
                    f"obj {obj_id} {network}: best epoch {best['epoch']} "
                    f"score {best['score']:.3f} val_loss {best['val_loss']:.4f}"
                )
    print(f"trained in {result.seconds:.1f} s -> {out}")
    return 0


@contextlib.contextmanager
def _undo_on_refusal(run_dir: Path):
    """A training refused before its first checkpoint (a missing dataset, an object absent
    from the split) leaves nothing behind: not the config.toml it wrote first, not the run
    directory it created. A run that had trained anything is left as it is."""
    created_dir = not run_dir.exists()
    had_config = (run_dir / "config.toml").exists()
    try:
        yield
    except RcvbenchError:
        if not any((run_dir / "checkpoints").glob("*/*.pt")):
            if not had_config:
                (run_dir / "config.toml").unlink(missing_ok=True)
            if created_dir:
                for leftover in ("checkpoints", "history.json", "cache"):
                    _remove(run_dir / leftover)
                with contextlib.suppress(OSError):
                    run_dir.rmdir()  # only if nothing else is in it
        raise


def _remove(path: Path) -> None:
    import shutil

    if path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


# --- backends ------------------------------------------------------------------------------


def _args_backends(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--size", default="ci", help="backend width: ci | smoke | paper (standard: dgcnn only)"
    )
    p.add_argument(
        "--n-points",
        type=int,
        default=4096,
        help="points per cloud for the forward timing (default 4096)",
    )
    p.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="timed forward passes per backend after one warm-up; the median is shown",
    )
    p.add_argument(
        "--backend",
        action="append",
        metavar="NAME",
        help="time only this backend (repeatable; default: all six)",
    )
    p.add_argument(
        "--out-channels",
        type=int,
        default=4,
        help="output channels, as the parallel ED_SM head (1 score + K = 3 radii)",
    )
    p.add_argument("--threads", type=int, help="torch intra-op threads (default: torch's)")


@command(
    "backends",
    "the six feature backends: parameters (ours beside the paper's) and forward ms on this CPU",
    _args_backends,
)
def _run_backends(args: argparse.Namespace) -> int:
    from rcvbench.backends import REGISTRY, SIZES, timing
    from rcvbench.errors import ConfigError

    names = args.backend or list(REGISTRY)
    unknown = [n for n in names if n not in REGISTRY]
    if unknown:
        raise ConfigError(f"backends: --backend {unknown[0]!r} is not one of {', '.join(REGISTRY)}")
    if args.size not in (*SIZES, "standard"):
        raise ConfigError(
            f"backends: --size {args.size!r} is not one of {', '.join(SIZES)}, standard"
        )
    if args.size == "standard" and names != ["dgcnn"]:
        raise ConfigError("backends: --size standard exists only for dgcnn (add --backend dgcnn)")
    for option, value in (
        ("--n-points", args.n_points),
        ("--repeats", args.repeats),
        ("--out-channels", args.out_channels),
        ("--threads", args.threads),
    ):
        if value is not None and value < 1:
            raise ConfigError(f"backends: {option} = {value} must be >= 1")
    lines = timing.forward_table(
        names, args.size, args.n_points, args.repeats, args.out_channels, args.threads
    )
    for line in lines:
        print(line)
    return 0


# --- eval ----------------------------------------------------------------------------------


def _args_eval(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", type=Path, help="run directory written by `rcvbench train`")
    p.add_argument(
        "--oracle",
        action="store_true",
        help="GT foreground and GT radii into voting + fit (no network)",
    )
    p.add_argument(
        "--oracle-noise-mm",
        type=float,
        default=0.0,
        help="with --oracle: Gaussian noise (sigma, mm) on the GT radii",
    )
    p.add_argument("--no-icp", action="store_true", help="skip the ICP refinement")
    p.add_argument(
        "--data",
        type=Path,
        help="evaluate on this BOP dataset's test split instead of the run's (needs --out)",
    )
    p.add_argument("--out", type=Path, help="where the results go (default: the run directory)")
    p.add_argument(
        "--seg-threshold", type=float, help="ED_S foreground probability (default: the run's)"
    )
    p.add_argument(
        "--fg-gate",
        type=float,
        help="voters and ICP only from the foreground within this many object diameters of "
        "its densest part (0: no gate; default: the run's eval.fg_gate)",
    )
    p.add_argument(
        "--seg-min-points",
        type=int,
        help="at least this many foreground points, the most probable, where fewer pass the "
        "threshold (0: the thresholded ones only; default: the run's eval.seg_min_points)",
    )
    from rcvbench.config import CHECKPOINTS  # light: no torch

    p.add_argument(
        "--checkpoint", choices=CHECKPOINTS, help="which epoch of each network (default: best)"
    )
    p.add_argument(
        "--no-record",
        action="store_true",
        help="leave recording.rrd as it is (default: its evaluation is replaced by this one)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


@command(
    "eval",
    "evaluate a trained run on its test split (results.parquet, summary.json, bop_results.csv)",
    _args_eval,
)
def _run_eval(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from rcvbench import config, evaluate
    from rcvbench.data.bop import BopDataset
    from rcvbench.errors import CheckpointError, ConfigError
    from rcvbench.pipeline import record_history, run_id
    from rcvbench.recording import open_recorder
    from rcvbench.runs import load_history

    if not args.run.is_dir():
        raise CheckpointError(
            f"{args.run}: no such run directory (train one with `rcvbench train`)"
        )
    if not (args.run / "config.toml").is_file():
        raise CheckpointError(
            f"{args.run}: not a run directory (no config.toml; `rcvbench train --out "
            f"{args.run}` makes one)"
        )
    cfg = config.load(args.run / "config.toml")
    if args.no_icp:
        cfg = replace(cfg, eval=replace(cfg.eval, icp=False))
    if args.seg_threshold is not None:
        cfg = replace(cfg, eval=replace(cfg.eval, seg_threshold=args.seg_threshold))
        cfg = config.validate(cfg, "--seg-threshold")
    if args.fg_gate is not None:
        cfg = replace(cfg, eval=replace(cfg.eval, fg_gate=args.fg_gate))
        cfg = config.validate(cfg, "--fg-gate")
    if args.seg_min_points is not None:
        cfg = replace(cfg, eval=replace(cfg.eval, seg_min_points=args.seg_min_points))
        cfg = config.validate(cfg, "--seg-min-points")
    if args.checkpoint is not None:
        cfg = replace(cfg, eval=replace(cfg.eval, checkpoint=args.checkpoint))
    dataset = None
    if args.data is not None:  # the run's own results stay those of its own test split
        if args.out is None:
            raise ConfigError(f"--data {args.data}: needs --out (where its results go)")
        dataset = BopDataset(args.data)
    out = args.out or args.run
    out.mkdir(parents=True, exist_ok=True)
    rec = open_recorder(  # the run's training stays in it; this evaluation replaces the last
        out / "recording.rrd",
        run_id(cfg),
        config=cfg.record,
        enabled=not args.no_record,
        keep_training=True,
    )
    with rec:
        record_history(rec, load_history(args.run))
        summary = evaluate.evaluate(
            args.run,
            cfg,
            dataset=dataset,
            oracle=args.oracle,
            recorder=rec,
            progress=not args.quiet,
            out_dir=out,
            cache_dir=None if dataset is None else out / "cache",
            oracle_noise=args.oracle_noise_mm / 1000.0,
        )
    print(evaluate.format_summary(summary))
    print(f"results -> {out}/results.parquet, summary.json, bop_results.csv")
    return 0


# --- demo ----------------------------------------------------------------------------------


def _args_demo(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--preset",
        default="easy",
        help="ci (seconds) | easy (~13 min on 2 cores) | medium | lmo | paper",
    )
    p.add_argument("--out", type=Path, default=Path("demo"), help="everything goes here")
    p.add_argument("--seed", type=int, default=0, help="run seed (dataset and training)")
    p.add_argument("--no-record", action="store_true", help="no recording.rrd")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--threads", type=int, default=0, help="torch threads (default 0: one per core)")
    p.add_argument(
        "--seg-precision",
        help="ED_S's dense layers: float32 (the preset's) | bfloat16 (model.seg_precision: "
        "~1.5x faster training on a CPU with AVX512-BF16 or AMX, slower on one without)",
    )


@command("demo", "synthetic dataset -> cascade with pointnet2 -> evaluation -> summary", _args_demo)
def _run_demo(args: argparse.Namespace) -> int:
    import time
    from dataclasses import replace

    from rcvbench import config, evaluate, pipeline
    from rcvbench.data import synth
    from rcvbench.data.bop import BopDataset

    cfg = replace(config.preset(args.preset), name="demo", seed=args.seed)
    cfg = replace(cfg, model=replace(cfg.model, architecture="cascade", backend="pointnet2"))
    cfg = config.validate(replace(cfg, train=replace(cfg.train, threads=args.threads)), "--threads")
    if args.seg_precision:
        cfg = replace(cfg, model=replace(cfg.model, seg_precision=args.seg_precision))
        cfg = config.validate(cfg, "--seg-precision")
    start = time.perf_counter()
    root = args.out / "dataset"
    print(f"[1/3] synthetic BOP dataset -> {root}")
    report = synth.ensure(root, cfg.synth, seed=cfg.seed, progress=not args.quiet)
    print(synth.format_report(report) if report else "      (already there)")
    dataset = BopDataset(root)
    cfg = replace(cfg, data=replace(cfg.data, root=str(root.resolve())))
    print(
        f"[2/3] train the cascade (ED_S, ED_M; pointnet2, {args.preset} preset) "
        f"and [3/3] evaluate on the test split -> {args.out / 'run'}"
    )
    summary = pipeline.run(
        cfg, args.out / "run", dataset=dataset, record=not args.no_record, progress=not args.quiet
    )
    print(evaluate.format_summary(summary))
    print(
        f"done in {time.perf_counter() - start:.0f} s; results, checkpoints and "
        f"recording.rrd in {args.out / 'run'}"
    )
    return 0


# --- ablate / report (rcvbench.ablation, rcvbench.report) ----------------------------------


def _args_ablate(p: argparse.ArgumentParser) -> None:
    p.add_argument("matrix", type=Path, help="matrix file, e.g. ablations/backends.toml")
    p.add_argument("--executor", default="local", help="local (process pool) | ray")
    p.add_argument("--address", help="Ray cluster address (default: start or join a local Ray)")
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="local executor: processes (0 runs the jobs in this process)",
    )
    p.add_argument("--threads", type=int, default=1, help="torch threads per job")
    p.add_argument("--runs", type=Path, default=Path("runs"), help="run store root")
    p.add_argument("--dataset", help="BOP root instead of the matrix's dataset")
    p.add_argument("--benchmark", help="lmo | ycbv: the paper columns ours sit beside")
    p.add_argument("--list", action="store_true", help="list the cells and exit")
    p.add_argument(
        "--only",
        action="append",
        metavar="AXIS=VALUES",
        help="run only the cells with one of these values of an axis (TOML: seed=0, "
        "'data.objects=[[1], [2]]'); repeat it for several axes",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--no-share",
        action="store_true",
        help="train every group here: adopt no finished training from the other stores in --runs",
    )


@command("ablate", "run an ablation matrix (resumes; local pool or Ray)", _args_ablate)
def _run_ablate(args: argparse.Namespace) -> int:
    from rcvbench import ablation

    m = ablation.load_matrix(args.matrix, dataset=args.dataset, benchmark=args.benchmark)
    only = _parse_only(m, args.only or [])
    if args.list:
        for cell in ablation.select_cells(m, ablation.expand(m), only):
            print(f"{cell.cell_id}  group {cell.group}  {cell.values}")
        return 0
    report = ablation.run_matrix(
        m,
        runs=args.runs,
        executor=args.executor,
        workers=args.workers,
        threads=args.threads,
        address=args.address,
        progress=not args.quiet,
        share=not args.no_share,
        only=only,
    )
    print(ablation.format_run(report))
    return 0


def _parse_only(m, texts: list[str]) -> dict[str, list]:
    """``--only AXIS=VALUES`` -> {axis: [values]}: VALUES is TOML, one of the axis's values
    or a list of them (``data.objects=[1]`` is the one value [1])."""
    import tomllib

    from rcvbench.errors import ConfigError

    only: dict[str, list] = {}
    for text in texts:
        key, sep, raw = text.partition("=")
        key = key.strip()
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"] if sep else None
        except tomllib.TOMLDecodeError:
            value = None
        if value is None:
            raise ConfigError(f"--only {text}: expected AXIS=VALUES with TOML values")
        axis = m.axes.get(key, [])
        values = [value] if value in axis or not isinstance(value, list) else value
        only[key] = only.get(key, []) + values
    return only


def _args_claims(p: argparse.ArgumentParser) -> None:
    from rcvbench import claims

    claims.add_arguments(p)


@command(
    "claims",
    "the paper's claims on the matrices' results: supported / contradicted / inconclusive",
    _args_claims,
)
def _run_claims(args: argparse.Namespace) -> int:
    from rcvbench import claims

    return claims.run(args)


def _args_report(p: argparse.ArgumentParser) -> None:
    p.add_argument("matrix", type=Path, nargs="+", help="matrix file(s) already run by ablate")
    p.add_argument("--runs", type=Path, default=Path("runs"), help="run store root")
    p.add_argument("--out", type=Path, default=Path("reports"), help="report folder")
    p.add_argument("--dataset", help="as given to ablate")
    p.add_argument("--benchmark", help="as given to ablate")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    p.add_argument(
        "--store-only",
        action="store_true",
        help="only the store's results: drop the cells that only the report's committed "
        "<matrix>_results.csv has (by default they are kept)",
    )


@command(
    "report", "paper tables (Markdown, LaTeX) and figures from an ablation's results", _args_report
)
def _run_report(args: argparse.Namespace) -> int:
    from rcvbench import ablation, report

    for path in args.matrix:
        m = ablation.load_matrix(path, dataset=args.dataset, benchmark=args.benchmark)
        committed = None if args.store_only else report.report_files(m.name, args.out).results
        ours = report.store_results(m, args.runs, committed)
        if ours.stale:  # the matrix was edited since the run: its results no longer name them
            print(
                f"note: {ours.store.results}: left out {len(ours.stale)} cells that "
                f"{path} no longer has ({', '.join(ours.stale)})",
                file=sys.stderr,
            )
        files = report.write_report(
            m,
            ours.results,
            args.out,
            store_root=ours.store.root if ours.store.root.exists() else None,
            figures=not args.no_figures,
            cells_total=ours.cells_total,
            committed=len(ours.committed),
        )
        if ours.committed:
            print(
                f"note: {len(ours.committed)} cells kept from {committed} (not in "
                f"{ours.store.root}; --store-only drops them)",
                file=sys.stderr,
            )
        print(
            f"{files.markdown}, {files.latex}, {files.results}, {len(files.figures)} figure files"
        )
        for note in files.notes:
            print(f"note: {note}", file=sys.stderr)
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


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that files being written are finished or
    removed (``with`` blocks and ``finally`` run) instead of left as temporaries."""


def _on_sigterm(signum: int, frame: object) -> None:
    raise Terminated()


def main(argv: list[str] | None = None) -> int:
    import signal
    import threading

    args = build_parser().parse_args(argv)
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return int(args._run(args) or 0)
    except RcvbenchError as e:
        print(f"rcvbench {args.command}: error: {e}", file=sys.stderr)
        return 2
    except Terminated:
        print(f"rcvbench {args.command}: terminated", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"rcvbench {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
