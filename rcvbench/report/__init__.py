"""Reports: an ablation's results laid out like the paper's tables, beside the paper's numbers.

:func:`render` turns a matrix and its ``results.parquet`` (one row per cell and object, see
:func:`rcvbench.ablation.gather`; read by :func:`store_results`) into Markdown and LaTeX
text; :func:`write_report` writes ``reports/<matrix>.md``, ``reports/<matrix>.tex``, the
results it was built from as ``reports/<matrix>_results.csv`` (``runs/`` is local to the
machine that ran the matrix; the CSV keeps every number, unrounded, beside the tables) and
the figures in ``reports/<matrix>_figures/`` (PNG and PDF): per-object bars, training
curves, the runtime breakdown, the votes curve, and viewer snapshots of a good and a failed
frame when the cells were recorded.

How a table is filled (our decisions where the paper is silent):

- Every paper table has a :class:`Layout`: its row header columns, its value columns (each
  naming the paper column and our result column), and its rows (each naming the paper row
  key and the config values that select our cells). A row prints as a ``paper`` line (the
  published numbers with the paper's own bold/underline) and an ``ours`` line. Where the
  paper prints metrics as rows (geoLoss), ``Layout.metrics_as_rows`` prints the transpose:
  a paper and an ours line per metric, a column per row, marks ranked along each line.
- Our value of a row and column: the matching result rows, averaged over objects per seed
  (per-object columns: that object), then over seeds: the mean, and with several seeds the
  95% interval half-width of the mean (Student t), printed ``mean ± half``.
- Best and second best among our lines are marked as the paper marks them: bold and
  underline (Markdown ``**x**`` and ``<u>x</u>``); a column with fewer than two distinct
  values is not marked.
- Per-object columns: our objects are not LM-O's or YCB-V's. Column i holds our i-th object
  (sorted obj_ids) beside the paper's i-th object, for layout only; the header says so.
  A ``*`` marks symmetric objects (ADD-S): after the paper's name the paper's, after our
  obj_id ours (the gathered ``symmetric`` column).
- A partial run (fewer cells with results than the matrix has) says so in the header;
  its missing cells print ``-``, and where a table's rows of ours have results for
  different objects, its means over objects take only the objects they all have (a note
  under the table names them): a mean over other objects would not compare.
- A column of the other benchmark (YCB columns on an LM-O run) shows ``-`` for ours.
- "ADD(S)" means our ``score_acc_add_or_adds``: ADD(S) accuracy at 10% of the diameter
  with the cell's ICP setting; AUC columns likewise (``score_auc_add_or_adds`` ADD(S),
  ``score_auc_adds`` ADD-S: names from :mod:`rcvbench.columns`). Results of an older
  rcvbench, under the old names, are read through :func:`read_results`. "train" mIoU/VCS
  are the best epoch's validation on held-out frames of the training split. Memory is the
  training process's peak (CUDA max allocated on a GPU, else CPU peak RSS), the paper's is
  GPU memory.

Modules: :mod:`~rcvbench.report.layouts` (the paper's tables as layouts),
:mod:`~rcvbench.report.ours` (our numbers from a store's results), :mod:`~rcvbench.report.tables`
(the table model, Markdown and LaTeX), :mod:`~rcvbench.report.document` (the whole report and
its files), :mod:`~rcvbench.report.figures` with :mod:`~rcvbench.report.plotting`,
:mod:`~rcvbench.report.training` and :mod:`~rcvbench.report.snapshots`, and
:mod:`~rcvbench.report.learning_curve` (the learning-curve section and figure).
"""

from rcvbench.report import learning_curve
from rcvbench.report.document import (
    ReportFiles,
    cells_markdown,
    header_lines,
    render,
    report_files,
    write_report,
)
from rcvbench.report.figures import (
    fig_per_object,
    fig_runtime,
    fig_votes,
    make_figures,
    per_object_figure,
    per_object_series,
    runtime_figure,
    runtime_series,
)
from rcvbench.report.layouts import LAYOUTS, Col, Layout, Row, layout, report_layouts
from rcvbench.report.ours import (
    Stat,
    StoreResults,
    ci95,
    column_objects,
    our_value,
    read_results,
    select,
    store_results,
    symmetric_objects,
    with_committed,
)
from rcvbench.report.plotting import MAX_BAR_COLUMNS, MAX_BARS, MAX_HEIGHT_IN, MAX_LEGEND
from rcvbench.report.snapshots import snapshot_picks, snapshots
from rcvbench.report.tables import (
    Line,
    TableText,
    build_table,
    table_latex,
    table_markdown,
    tex_escape,
)
from rcvbench.report.training import (
    fig_training,
    training_figure,
    training_series,
    training_variants,
)

__all__ = [
    "read_results",
    "store_results",
    "with_committed",
    "StoreResults",
    "Col",
    "Row",
    "Layout",
    "LAYOUTS",
    "layout",
    "Stat",
    "ci95",
    "select",
    "our_value",
    "column_objects",
    "symmetric_objects",
    "Line",
    "TableText",
    "build_table",
    "table_markdown",
    "table_latex",
    "cells_markdown",
    "header_lines",
    "render",
    "report_files",
    "write_report",
    "ReportFiles",
    "make_figures",
    "fig_per_object",
    "fig_runtime",
    "fig_votes",
    "fig_training",
    "training_variants",
    "training_series",
    "training_figure",
    "per_object_figure",
    "per_object_series",
    "runtime_series",
    "runtime_figure",
    "snapshot_picks",
    "snapshots",
    "report_layouts",
    "tex_escape",
    "learning_curve",
    "MAX_LEGEND",
    "MAX_BARS",
    "MAX_BAR_COLUMNS",
    "MAX_HEIGHT_IN",
]
