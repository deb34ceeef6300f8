"""The table model shared by both renderers (:func:`build_table`: the paper's lines and
ours, best and second marked) and the two renderers, Markdown and LaTeX."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from rcvbench import columns as C
from rcvbench import paper
from rcvbench.report.layouts import Col, Layout
from rcvbench.report.ours import Stat, our_value, select, symmetric_objects


@dataclass
class Line:
    labels: list[str]
    source: str  # "paper" | "ours"
    cells: list[tuple[str, str]] = field(default_factory=list)  # (text, mark)


@dataclass
class TableText:
    layout: Layout
    header: list[str]
    lines: list[Line]
    notes: list[str] = field(default_factory=list)  # about these results (the layout's: always)


def build_table(
    lay: Layout,
    results: Any,
    base: dict[str, Any],
    benchmark: str,
    objects: list[int | None],
    synthetic: bool = True,
) -> TableText:
    """Fill ``lay`` with the paper's numbers and ours (marks included).

    objects: our obj_id under each per-object column (:func:`column_objects`).
    """
    table = paper.TABLES.get(lay.name)
    header = [*lay.header, "source"]
    symmetric = symmetric_objects(results)
    for c in lay.columns:
        if c.obj_index is not None and synthetic:
            ours = objects[c.obj_index]
            name = "-" if ours is None else f"obj_{ours}{'*' if ours in symmetric else ''}"
            header.append(f"{c.label} / ours {name}")
        else:
            header.append(c.label)
    lines: list[Line] = []
    ours_stats: list[tuple[Line, list[Stat | None], Any]] = []
    by_row: list[dict[str, Line]] = []  # each row's lines by source
    row_dfs = {i: select(results, base, r.select) for i, r in enumerate(lay.rows) if r.select}
    common, notes = _common_objects(row_dfs.values())
    for i, row in enumerate(lay.rows):
        by_row.append({})
        if row.paper is not None and table is not None:
            line = Line(list(row.labels), "paper")
            for c in lay.columns:
                v = table.rows[row.paper][c.paper]
                text = v.text + (c.paper_suffix if v.value is not None else "")
                line.cells.append((text, v.mark))
            lines.append(line)
            by_row[-1]["paper"] = line
        if row.select is not None:
            line = Line(list(row.labels), "ours")
            by_row[-1]["ours"] = line
            df = row_dfs[i]
            mean_df = df if common is None else df[df[C.OBJ_ID].isin(common)]
            stats = []
            for c in lay.columns:
                metric = c.metric or row.metric
                ok = c.benchmark in (None, benchmark) and metric is not None
                obj = None if c.obj_index is None else objects[c.obj_index]
                if c.obj_index is not None and obj is None:
                    ok = False
                stats.append(our_value(mean_df if obj is None else df, metric, obj) if ok else None)
            ours_stats.append((line, stats, row.group))
            lines.append(line)
    for j, c in enumerate(lay.columns):
        for group in dict.fromkeys(g for *_, g in ours_stats):
            members = [(line, stats) for line, stats, g in ours_stats if g == group]
            marks = _marks([stats[j] for _, stats in members], c.rank)
            for (line, stats), mark in zip(members, marks):
                line.cells.append((_format(stats[j], c), mark))
    if lay.metrics_as_rows:
        return _metrics_as_rows(lay, by_row, notes)
    return TableText(lay, header, lines, notes)


def _common_objects(row_dfs: Any) -> tuple[set[int] | None, list[str]]:
    """The objects every row of ours with results has, when the rows differ (a partial run:
    a mean over other objects would not compare), with the note saying so; else None."""
    sets = [set(int(o) for o in df[C.OBJ_ID].unique()) for df in row_dfs if len(df)]
    if not sets or all(s_ == sets[0] for s_ in sets):
        return None, []
    common = set.intersection(*sets)
    names = ", ".join(f"obj_{o}" for o in sorted(common)) or "none"
    return common, [
        f"Ours, over objects: only those every row of ours has results for ({names}); "
        "the rows have different objects (a partial run)."
    ]


def _metrics_as_rows(lay: Layout, by_row: list[dict[str, Line]], notes: list[str]) -> TableText:
    """The transpose of a filled table; marks stay as ranked among a column's rows."""
    header = [lay.header[0], "source", *(row.labels[0] for row in lay.rows)]
    levels = enumerate(lay.header[1:], 1)  # further header levels: a line each
    lines = [Line([h], "", [(row.labels[i], "") for row in lay.rows]) for i, h in levels]
    for j, c in enumerate(lay.columns):
        for source in ("paper", "ours"):
            if any(source in got for got in by_row):
                cells = [got[source].cells[j] if source in got else ("", "") for got in by_row]
                lines.append(Line([c.label], source, cells))
    return TableText(lay, header, lines, notes)


def _format(s: Stat | None, c: Col) -> str:
    if s is None or not math.isfinite(s.mean):
        return "-"
    text = f"{s.mean * c.scale:.{c.digits}f}"
    if s.n > 1:
        text += f" ± {s.half * c.scale:.{c.digits}f}"
    return text + c.suffix


def _marks(stats: list[Stat | None], rank: int) -> list[str]:
    """Marks "best" / "second" for the top two distinct values; "" elsewhere."""
    values = [round(s.mean, 6) if s is not None and math.isfinite(s.mean) else None for s in stats]
    distinct = sorted({v for v in values if v is not None}, reverse=rank > 0)
    if rank == 0 or len(distinct) < 2:
        return [""] * len(stats)
    return ["best" if v == distinct[0] else "second" if v == distinct[1] else "" for v in values]


def _n_labels(t: TableText) -> int:
    """Header cells before the value columns (row labels and source)."""
    return 2 if t.layout.metrics_as_rows else len(t.layout.header) + 1


def _header_spans(t: TableText) -> list[tuple[str, int]]:
    """Header cells and their widths: equal neighbouring value headers are one spanning cell."""
    n = _n_labels(t)
    spans = [(h, 1) for h in t.header[:n]]
    for h in t.header[n:]:
        if len(spans) > n and spans[-1][0] == h:
            spans[-1] = (h, spans[-1][1] + 1)
        else:
            spans.append((h, 1))
    return spans


def _blank_repeats(lines: list[Line]) -> list[list[str]]:
    """Row labels with leading repeats blanked, like the paper's multirow cells."""
    out, prev = [], None
    for line in lines:
        labels = list(line.labels)
        if prev is not None:
            for i, (a, b) in enumerate(zip(labels, prev)):
                if a != b:
                    break
                labels[i] = ""
        out.append(labels)
        prev = line.labels
    return out


# --- Markdown ---------------------------------------------------------------------------------


def _md_mark(text: str, mark: str) -> str:
    return f"**{text}**" if mark == "best" else f"<u>{text}</u>" if mark == "second" else text


def table_markdown(t: TableText) -> str:
    out = [f"### {t.layout.name}: {t.layout.title}", ""]
    for note in (*t.layout.notes, *t.notes):
        out += [f"_{note}_", ""]
    header = [cell for h, n in _header_spans(t) for cell in (h, *[""] * (n - 1))]
    out.append("| " + " | ".join(header) + " |")
    out.append("|" + "|".join("---" for _ in t.header) + "|")
    for labels, line in zip(_blank_repeats(t.lines), t.lines):
        cells = [_md_mark(text, mark) for text, mark in line.cells]
        out.append("| " + " | ".join([*labels, line.source, *cells]) + " |")
    return "\n".join(out) + "\n"


# --- LaTeX ------------------------------------------------------------------------------------

_TEX_ESCAPES = {
    "&": r"\&",
    "%": r"\%",
    "_": r"\_",
    "#": r"\#",
    "$": r"\$",
    "^": r"\^{}",
    "✓": r"\checkmark",
    "✗": r"\xmark",
    "±": r"$\pm$",
}
_TEX_LOSSES = {
    "L_s": r"$\mathcal{L}_{s}$",
    "L_r + L_bce": r"$\mathcal{L}_{r}+\mathcal{L}_{bce}$",
    "L_eps + L_bce": r"$\mathcal{L}_{\epsilon}+\mathcal{L}_{bce}$",
    "L_r, L_bce": r"$\mathcal{L}_{r}$, $\mathcal{L}_{bce}$",
}


def tex_escape(text: str) -> str:
    if text in _TEX_LOSSES:
        return _TEX_LOSSES[text]
    return "".join(_TEX_ESCAPES.get(ch, ch) for ch in text)


def _tex_mark(text: str, mark: str) -> str:
    text = tex_escape(text)
    return (
        rf"\textbf{{{text}}}"
        if mark == "best"
        else rf"\underline{{{text}}}"
        if mark == "second"
        else text
    )


def table_latex(t: TableText, matrix_name: str) -> str:
    n_labels = _n_labels(t)
    spec = "|".join(["l"] * n_labels + ["c"] * (len(t.header) - n_labels))
    spans = _header_spans(t)
    header = []
    for i, (h, n) in enumerate(spans):
        rule = "|" if i + 1 < len(spans) else ""
        header.append(
            tex_escape(h) if n == 1 else rf"\multicolumn{{{n}}}{{c{rule}}}{{{tex_escape(h)}}}"
        )
    caption = tex_escape(f"{t.layout.title} (ours, {matrix_name}, beside the paper's numbers)")
    label = paper.TABLES[t.layout.name].label if t.layout.name in paper.TABLES else "fig:NoofVotes"
    out = [
        rf"% {t.layout.name}: regenerated beside the paper's \ref{{{label}}}",
        *[f"% {note}" for note in t.notes],
        r"\begin{table}[t]",
        r"\centering",
        r"\resizebox{\linewidth}{!}{",
        rf"\begin{{tabular}}{{{spec}}}",
        r"\hline",
        " & ".join(header) + r" \\ \hline\hline",
    ]
    blanked = _blank_repeats(t.lines)
    for i, (labels, line) in enumerate(zip(blanked, t.lines)):
        cells = [_tex_mark(text, mark) for text, mark in line.cells]
        end = r" \\ \hline" if i + 1 == len(t.lines) or blanked[i + 1][0] else r" \\"
        out.append(" & ".join([*map(tex_escape, labels), line.source, *cells]) + end)
    out += [
        r"\end{tabular}}",
        rf"\caption{{{caption}}}",
        rf"\label{{tab:ours-{matrix_name}-{t.layout.name}}}",
        r"\end{table}",
    ]
    return "\n".join(out) + "\n"
