"""The whole report: its preamble, the tables, the learning curve, the cells table, and the
files (``<name>.md``, ``.tex``, ``_results.csv``, ``_figures/``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rcvbench import columns as C
from rcvbench import paper
from rcvbench.atomic import atomic_write_text
from rcvbench.claims.markdown import matrix_section
from rcvbench.config import flatten, to_dict
from rcvbench.report import learning_curve
from rcvbench.report.figures import make_figures
from rcvbench.report.layouts import report_layouts
from rcvbench.report.ours import column_objects
from rcvbench.report.tables import build_table, table_latex, table_markdown


def cells_markdown(m: Any, results: Any) -> str:
    """Every cell: its axis values and the matrix's metrics (mean over its objects)."""
    metrics = [k for k in m.metrics if k in results.columns]
    axes = [k for k in m.axes if k in results.columns]
    if not len(results) or not metrics:
        return ""
    out = [
        "### all cells (ours; mean over each cell's objects)",
        "",
        "| cell | " + " | ".join(axes + metrics) + " |",
        "|" + "|".join("---" for _ in range(1 + len(axes) + len(metrics))) + "|",
    ]
    for cid, rows in results.groupby(C.CELL_ID, sort=False):
        vals = [str(rows.iloc[0][k]) for k in axes]
        vals += [f"{rows[k].mean():.4g}" for k in metrics]
        out.append(f"| {cid} | " + " | ".join(vals) + " |")
    return "\n".join(out) + "\n"


def header_lines(
    m: Any, results: Any, cells_total: int | None = None, committed: int = 0
) -> list[str]:
    """The report's preamble; cells_total: the matrix's cell count, to say when a run is
    partial (None: not known, nothing said); committed: how many of the cells' results come
    from the committed results CSV, not from the store (:func:`rcvbench.report.store_results`)."""
    base = m.base_config()
    objects = sorted(int(o) for o in results[C.OBJ_ID].unique()) if len(results) else []
    bench = "LM-O" if m.benchmark == "lmo" else "YCB-V"
    names = paper.LMO_OBJECTS if m.benchmark == "lmo" else paper.YCB_OBJECTS
    cells = results[C.CELL_ID].nunique() if len(results) else 0
    seeds = sorted(results[C.SEED].unique().tolist()) if len(results) else []
    compared = f"compared with the paper's {bench} numbers" if m.tables else "no paper table"
    lines = [
        f"Matrix `{m.name}` ({Path(m.path).name}): {m.description}".rstrip(": "),
        f"Preset `{base.preset}`, dataset `{m.dataset_label}`, {compared}; {cells} cells "
        f"with results, seeds {seeds}, objects {objects}.",
    ]
    if cells_total is not None and cells < cells_total:
        lines.append(
            f"**A partial run: {cells} of the matrix's {cells_total} cells have results**; "
            f"the tables show those and `-` for the rest (`rcvbench ablate {m.path}` "
            "resumes the run)."
        )
    if committed:
        lines.append(
            f"{committed} of the {cells} cells are the committed `{m.name}_results.csv`'s, not "
            "this store's (their runs are elsewhere: the training curves and snapshots show "
            "only the store's cells)."
        )
    if base.preset != "paper":
        lines.append(
            f"**These are `{base.preset}`-preset numbers** (CPU-sized networks and epochs): they "
            "exercise the pipeline, they do not reproduce the paper's experiment."
        )
    if m.tables:
        lines += _pairing_lines(m, objects, bench, names)
    lines += [
        "With several seeds ours is mean ± the 95% interval half-width (Student t).",
        f"Regenerate: `rcvbench ablate {m.path}` then `rcvbench report {m.path}`.",
    ]
    return lines


def _pairing_lines(m: Any, objects: list[int], bench: str, names: tuple[str, ...]) -> list[str]:
    """How our objects and rows sit beside the paper's."""
    if m.dataset == "synthetic":
        mapped = ", ".join(f"obj_{o} beside {n}" for o, n in zip(objects, names))
        pairing = (
            f"Our objects are the synthetic dataset's (ours: obj_1..obj_"
            f"{m.base_config().synth.n_objects}), NOT {bench}'s: per-object columns pair them "
            f"by position for layout only ({mapped or 'none'})."
        )
        if any(lay.per_object for lay in report_layouts(m)):
            pairing += (
                " In their headers `*` marks a symmetric object (scored with ADD-S): the "
                "paper's after its name, ours after our obj_id."
            )
    else:
        pairing = f"Per-object columns hold the paper's objects by their BOP ids in {bench}."
    return [
        pairing,
        "Each row shows the paper's published numbers (its own bold = best, underline = "
        "second) and ours; among ours, bold = best and underline = second best.",
    ]


def render(
    m: Any, results: Any, cells_total: int | None = None, committed: int = 0
) -> tuple[str, str]:
    """(Markdown, LaTeX) of the matrix's tables for ``results`` (pure: no files);
    cells_total, committed: see :func:`header_lines`."""
    base = flatten(to_dict(m.base_config()))
    objects = column_objects(m, results)
    synthetic = m.dataset == "synthetic"
    tables = [
        build_table(lay, results, base, m.benchmark, objects, synthetic)
        for lay in report_layouts(m)
    ]
    head = header_lines(m, results, cells_total, committed)
    md = [f"# {m.name}", "", *[f"{line}  " for line in head], ""]
    md += [table_markdown(t) for t in tables]
    if learning_curve.is_learning_curve(results):
        md += [learning_curve.curve_markdown(results)]
    claims = matrix_section(m.name, str(m.path), results, m.axes) if len(results) else None
    md += [claims] if claims else []
    md += [cells_markdown(m, results)]
    tex = [
        r"% generated by rcvbench report; needs \usepackage{graphicx}",
        *[f"% {line}" for line in head],
        r"\providecommand{\xmark}{$\times$}",
        r"\providecommand{\checkmark}{$\surd$}",
        "",
    ]
    tex += [table_latex(t, m.name) for t in tables]
    return "\n".join(md), "\n".join(tex)


@dataclass
class ReportFiles:
    markdown: Path
    latex: Path
    results: Path
    figures: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def report_files(name: str, out_dir: str | Path = "reports") -> ReportFiles:
    """Where matrix ``name``'s report goes in ``out_dir`` (its figures not yet listed)."""
    out_dir = Path(out_dir)
    return ReportFiles(
        out_dir / f"{name}.md", out_dir / f"{name}.tex", out_dir / f"{name}_results.csv"
    )


def write_report(
    m: Any,
    results: Any,
    out_dir: str | Path = "reports",
    store_root: str | Path | None = None,
    figures: bool = True,
    cells_total: int | None = None,
    committed: int = 0,
) -> ReportFiles:
    """Write ``<out_dir>/<name>.md``, ``.tex``, ``_results.csv`` (``results``, one row per
    cell and object; :func:`report_files` names them) and figures in
    ``<out_dir>/<name>_figures/``. cells_total, committed: see :func:`header_lines`.

    The figure folder ends up holding exactly this report's figures: files an earlier
    report made that this one does not (a snapshot no longer drawn) are removed.
    """
    out_dir = Path(out_dir)
    md, tex = render(m, results, cells_total, committed)
    files = report_files(m.name, out_dir)
    if figures and len(results):
        fig_dir = out_dir / f"{m.name}_figures"
        files.figures, files.notes = make_figures(m, results, fig_dir, store_root)
        _remove_stale_figures(fig_dir, files.figures)
        md += "\n## Figures\n\n"
        md += "".join(
            f"![{p.stem}]({fig_dir.name}/{p.name})\n\n" for p in files.figures if p.suffix == ".png"
        )
        md += "".join(f"- {note}\n" for note in files.notes)
    atomic_write_text(files.results, results.to_csv(index=False))
    atomic_write_text(files.markdown, md)
    atomic_write_text(files.latex, tex)
    return files


def _remove_stale_figures(fig_dir: Path, keep: list[Path]) -> None:
    """Delete the PNG/PDF files in fig_dir that are not in keep (written before the report
    text, so a report never points at a removed file)."""
    kept = {p.name for p in keep}
    for p in fig_dir.glob("*"):
        if p.suffix in (".png", ".pdf") and p.name not in kept:
            p.unlink(missing_ok=True)
