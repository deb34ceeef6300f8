"""The report: ``reports/claims.md`` (:func:`claims_markdown`, with the rules as
:data:`RULES`), a matrix report's section on its own claims (:func:`matrix_section`) and
the terminal's one line per verdict (:func:`verdict_line`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from rcvbench.claims.catalogue import CLAIMS
from rcvbench.claims.claim import (
    BOOTSTRAP_MIN_N,
    BOOTSTRAP_RESAMPLES,
    BOOTSTRAP_SEED,
    CONTRADICTED,
    INCONCLUSIVE,
    NOT_RUN,
    SUPPORTED,
    Claim,
    ClaimError,
    PairedClaim,
    RankingClaim,
)
from rcvbench.claims.results import MatrixResults
from rcvbench.claims.verdicts import (
    Verdict,
    _fmt,
    _interval_text,
    _label,
    _norm,
    evaluate_claims,
)

# --- the report ---------------------------------------------------------------------------------

RULES = f"""\
- **Pairs.** A claim compares cells of one matrix by their axis values. Rows are paired
  when they agree on every other axis, on the object and on the seed; the effect is the
  mean over pairs of (claimed better − claimed worse), in the metric's units. Metrics ICP
  does not change (mIoU, VCS, training facts) are compared on the ICP-off cells only, so
  a network and its frames count once. Pairs that differ only in an evaluation setting
  (ICP on / off, voting's rho) share their networks: their differences are averaged into
  one unit of the interval.
- **Interval.** 95 %: a percentile bootstrap of the pairs ({BOOTSTRAP_RESAMPLES} resamples,
  generator seed {BOOTSTRAP_SEED}) from {BOOTSTRAP_MIN_N} pairs on, a paired Student-t
  interval for 2-{BOOTSTRAP_MIN_N - 1} pairs, none for one pair.
- **Paired verdict.** *supported*: the interval lies wholly on the claimed side of 0;
  *contradicted*: wholly on the other; *inconclusive*: it holds 0 (every pair tied counts
  as holding 0) or there is no interval.
- **Ranking verdict.** The claimed level against each other level (an order: every pair),
  each interval at 1 − 0.05 / m for m comparisons (Bonferroni). Top k of L levels:
  *contradicted* when k or more levels beat it significantly, *supported* when it beats
  at least L − k significantly. Order: *contradicted* when a pair is significantly
  reversed, *supported* when every adjacent pair is significantly in order. "share": the
  share of {BOOTSTRAP_RESAMPLES} bootstrap resamples of the units that have every level
  in which the claim holds on the means (ties count against it).
- **not run**: the matrix has no results yet, or the claimed cells have not run.
"""


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _ours_text(v: Verdict) -> str:
    """The effect in one line (the summary's "ours" column)."""
    if v.status == NOT_RUN or not v.comparisons:
        return "-"
    if isinstance(v.claim, PairedClaim):
        return _interval_text(v.comparisons[0].interval)
    share = "-" if v.share is None else f"{v.share:.2f}"
    return f"{v.reason.split(' (')[0]}; share {share} ({v.units} units)"


def _summary_rows(verdicts: Sequence[Verdict], link: str = "") -> list[str]:
    lines = [
        "| # | claim | matrix | verdict | paper | ours (effect [95 % interval], n) | results |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for i, v in enumerate(verdicts, 1):
        c = v.claim
        lines.append(
            f"| {i} | [{_md_cell(c.title)}]({link}#{c.id}) | `{c.matrix}` | **{v.status}** | "
            f"{_md_cell(c.paper_effect or '-')} | {_md_cell(_ours_text(v))} | "
            f"{'`' + v.source + '`' if v.source else '-'} |"
        )
    return lines


def _checked_line(c: Claim) -> str:
    better = "higher" if c.higher_is_better else "lower"
    held = f"; held fixed: {_label(c.where)}" if c.where else ""
    if isinstance(c, PairedClaim):
        worse = " and ".join(f"`{_label(w)}`" for w in c.worse)
        mean = " (their mean)" if len(c.worse) > 1 else ""
        what = f"`{_label(c.better)}` against {worse}{mean}"
    else:
        assert isinstance(c, RankingClaim)
        levels = ", ".join(str(_norm(v)) for v in c.levels)
        what = (
            f"`{c.axis}` = {_norm(c.best)} among the top {c.top} of {levels}"
            if c.best is not None
            else f"`{c.axis}` in the order {levels}"
        )
    return f"- Checked: {what}, by `{c.quantity}` ({better} is better){held}."


def _comparison_table(v: Verdict) -> list[str]:
    if not v.comparisons:
        return []
    lines = [
        "",
        "  | better (claimed) | worse | ours: better / worse | difference [interval] | n | "
        "unpaired |",
        "  | --- | --- | --- | --- | --- | --- |",
    ]
    for cmp in v.comparisons:
        iv = cmp.interval
        ci = "-" if iv.lo is None else f"[{_fmt(iv.lo, True)}, {_fmt(iv.hi, True)}]"
        mark = {1: " ✓", -1: " ✗", 0: ""}[cmp.side]
        lines.append(
            f"  | {_md_cell(cmp.better)} | {_md_cell(cmp.worse)} | {_fmt(cmp.mean_better)} / "
            f"{_fmt(cmp.mean_worse)} | {_fmt(iv.mean, True)} {ci}{mark} | {iv.n} | "
            f"{cmp.unpaired} |"
        )
    iv = v.comparisons[0].interval
    lines.append(
        f"\n  Intervals at {100 * iv.confidence:.4g} %: {iv.method}"
        + ("" if len(v.comparisons) == 1 else " (each row by its own n)")
        + ". ✓ significant as claimed, ✗ significantly reversed."
    )
    return lines


def _claim_section(i: int, v: Verdict) -> list[str]:
    c = v.claim
    lines = [
        f'<a id="{c.id}"></a>',
        f"### {i}. {c.title}",
        "",
        f"> {c.quote}",
        "",
        f"— {c.where_in_paper} · claim `{c.id}` · matrix `{c.matrix_file}`",
        "",
        f"- **Verdict: {v.status}**: {v.reason}.",
        _checked_line(c),
        f"- Paper: {c.paper_effect or '-'}.",
        "- The paper's numbers: "
        + ("; ".join(f"{label} {value}" for label, value in c.paper) or "-")
        + ".",
    ]
    if v.means:
        ours = ", ".join(f"{label} {_fmt(m)}" for label, m in v.means)
        share = "" if v.share is None else f"; claim holds in {v.share:.2f} of resamples"
        lines.append(f"- Ours (means over units): {ours} ({v.units} complete units{share}).")
    lines += _comparison_table(v)
    if v.source:
        lines.append(f"- Results: `{v.source}`.")
    lines += [f"- Note: {n}." for n in v.notes]
    if c.note:
        lines.append(f"- About the claim: {c.note}")
    return [*lines, ""]


def claims_markdown(verdicts: Sequence[Verdict], command: str = "rcvbench claims") -> str:
    """``reports/claims.md``: the rules, a summary table, then each claim with the paper's
    sentence, its numbers, our verdict, effect, interval, n and results file."""
    counts = {
        s: sum(v.status == s for v in verdicts)
        for s in (SUPPORTED, CONTRADICTED, INCONCLUSIVE, NOT_RUN)
    }
    sources = sorted({v.source for v in verdicts if v.source})
    lines = [
        "# The paper's claims, checked",
        "",
        f"Generated by `{command}` (`rcvbench.claims`) from the ablation results; do not "
        "edit by hand. Each claim is a sentence or table of the paper "
        "(`shared/paper/rcvpose3d.tex`) tested on one matrix's results.",
        "",
        f"{len(verdicts)} claims: "
        + ", ".join(f"{n} {s}" for s, n in counts.items())
        + ". Results read: "
        + (", ".join(f"`{s}`" for s in sources) if sources else "none")
        + ".",
        "",
        "## How a verdict is reached",
        "",
        RULES,
        "## Summary",
        "",
        *_summary_rows(verdicts),
        "",
        "## The claims",
        "",
    ]
    for i, v in enumerate(verdicts, 1):
        lines += _claim_section(i, v)
    return "\n".join(lines).rstrip() + "\n"


def matrix_section(
    name: str, matrix_file: str, frame: Any, axes: Mapping[str, Sequence[Any]]
) -> str | None:
    """A matrix report's section: the claims tested on this matrix, judged on ``frame`` (its
    results, one row per cell and object) by the rules of ``reports/claims.md``, where each
    has its full entry (linked, as a report sits beside it); None when no claim names it."""
    claims = [c for c in CLAIMS if c.matrix == name]
    if not claims:
        return None
    r = MatrixResults(name, matrix_file, frame, "this report's results", dict(axes))
    verdicts, errors = [], []
    for claim in claims:  # a claim these results cannot judge must not cost the report
        try:
            verdicts += evaluate_claims({name: r}, [claim])
        except ClaimError as e:
            errors.append(f"- not judged: {e}")
    lines = [
        "## The paper's claims on these results",
        "",
        "Each claim paired over objects and seeds with a 95 % interval (the rules, the paper's "
        "sentences and every matrix's claims: `rcvbench claims`, `reports/claims.md`).",
        "",
        *_summary_rows(verdicts, link="claims.md"),
    ]
    notes = [f"- {i}: {n}" for i, v in enumerate(verdicts, 1) for n in v.notes] + errors
    lines += ["", *notes] if notes else []
    return "\n".join(lines) + "\n"


def verdict_line(v: Verdict) -> str:
    """One line per verdict, for the terminal."""
    return f"{v.status:>12}  {v.claim.id:<28} {v.reason}"
