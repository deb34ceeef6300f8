"""Verdicts: a claim checked against its matrix's results (:func:`evaluate_claim`,
:func:`evaluate_claims`): cells selected and paired, each comparison's interval, the
paired and ranking rules."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from rcvbench.claims.catalogue import CLAIMS
from rcvbench.claims.claim import (
    BOOTSTRAP_RESAMPLES,
    BOOTSTRAP_SEED,
    CONFIDENCE,
    CONTRADICTED,
    ICP_AXIS,
    ICP_FREE,
    INCONCLUSIVE,
    NOT_RUN,
    PAIR_KEYS,
    SUPPORTED,
    Claim,
    ClaimError,
    PairedClaim,
    RankingClaim,
)
from rcvbench.claims.intervals import Interval, mean_interval, side
from rcvbench.claims.results import MatrixResults, from_frame

# --- verdicts ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Comparison:
    """One paired comparison: ``better`` (claimed) minus ``worse`` over ``interval.n`` pairs."""

    better: str
    worse: str
    interval: Interval
    mean_better: float | None  # our means over the paired units
    mean_worse: float | None
    unpaired: int  # units on either side without a partner or without a value
    side: int  # +1 significant as claimed, -1 significantly reversed, 0 neither


@dataclass(frozen=True)
class Verdict:
    """A claim's verdict on one matrix's results."""

    claim: Claim
    status: str  # supported | contradicted | inconclusive | not run
    reason: str
    source: str | None = None  # the results file
    comparisons: tuple[Comparison, ...] = ()
    share: float | None = None  # ranking: share of bootstrap resamples where the claim holds
    units: int = 0  # ranking: units having every level
    means: tuple[tuple[str, float | None], ...] = ()  # ranking: our mean per level
    notes: tuple[str, ...] = ()


def _norm(v: Any) -> Any:
    """An axis value as results tables store it: lists as JSON text, numpy as Python."""
    if isinstance(v, list | tuple):
        return json.dumps(list(v))
    return v.item() if hasattr(v, "item") else v


def same_level(x: Any, y: Any) -> bool:
    """Whether two axis values are the same level (floats to rounding, bools only as bools)."""
    x, y = _norm(x), _norm(y)
    if isinstance(x, bool) or isinstance(y, bool):
        return isinstance(x, bool) and isinstance(y, bool) and x == y
    if isinstance(x, int | float) and isinstance(y, int | float):
        return math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-15)
    return x == y


def _label(cell: Mapping[str, Any]) -> str:
    return ", ".join(f"{k} = {_norm(v)}" for k, v in cell.items())


def _rows(frame: Any, cell: Mapping[str, Any]) -> Any:
    mask = None
    for key, value in cell.items():
        m = frame[key].map(lambda x, v=value: same_level(x, v)).astype(bool)
        mask = m if mask is None else mask & m
    return frame if mask is None else frame[mask]


def _check(claim: Claim, r: MatrixResults) -> str | None:
    """Raise ClaimError for what the claim names and the matrix lacks; the reason the claim
    cannot be evaluated yet (cells not run), or None."""
    where = f"claim {claim.id} ({r.matrix_file})"
    for key, values in claim.axes_named().items():
        if key not in r.axes:
            raise ClaimError(
                f"{where}: {key!r} is not an axis of the matrix (axes: {', '.join(r.axes)})"
            )
        for v in values:
            if not any(same_level(v, lv) for lv in r.axes[key]):
                levels = ", ".join(str(_norm(lv)) for lv in r.axes[key])
                raise ClaimError(
                    f"{where}: the matrix has no cell with {key} = {_norm(v)!r} (its levels: "
                    f"{levels})"
                )
    for metric in filter(None, (claim.metric, claim.minus)):
        if metric not in r.frame.columns:
            raise ClaimError(f"{where}: the results {r.source} have no column {metric!r}")
    missing = []
    for key, values in claim.axes_named().items():
        if key not in r.frame.columns:
            return f"the results {r.source} predate the axis {key}"
        missing += [f"{key} = {_norm(v)}" for v in values if not len(_rows(r.frame, {key: v}))]
    if missing:
        return f"cells not run yet: {'; '.join(dict.fromkeys(missing))}"
    return None


def _prepare(claim: Claim, r: MatrixResults, compared: set[str]) -> tuple[Any, list[str], list]:
    """(rows, pairing keys, notes): ``where`` applied, the ICP-free rule, the quantity."""
    notes: list[str] = []
    frame = _rows(r.frame, claim.where)
    named = set(claim.axes_named())
    metrics = {claim.metric, *filter(None, [claim.minus])}
    if ICP_AXIS in frame.columns and ICP_AXIS not in named and metrics <= ICP_FREE:
        levels = list(frame[ICP_AXIS].drop_duplicates())
        keep = False if any(same_level(lv, False) for lv in levels) else levels[0]
        frame = _rows(frame, {ICP_AXIS: keep})
        notes.append(
            f"ICP does not change {claim.quantity}: compared on the {ICP_AXIS} = {keep} cells "
            "only, each network and frame once"
        )
    frame = frame.assign(
        _q=frame[claim.metric] - frame[claim.minus] if claim.minus else frame[claim.metric]
    )
    keys = [c for c in frame.columns if "." in c and c not in compared]
    keys += [k for k in PAIR_KEYS if k in frame.columns and k not in keys]
    return frame, keys, notes


def _per_unit(frame: Any, cell: Mapping[str, Any], keys: list[str]) -> Any:
    """The quantity of ``cell``'s rows, one value per pairing unit (a Series on ``keys``)."""
    rows = _rows(frame, cell)
    return rows.groupby(keys, dropna=False, sort=True)["_q"].mean()


def _per_training(diffs: Any, keys: list[str]) -> Any:
    """Pair differences (a Series on ``keys``) averaged over the keys that only evaluate (an
    ``eval``-scope axis such as ICP): those pairs share their networks, so they are one
    unit of the interval, not several."""
    from rcvbench.config import EVAL, scopes_of

    trained = [k for k in keys if scopes_of(k) != (EVAL,)]
    if len(trained) == len(keys) or not len(diffs):
        return diffs
    if not trained:
        return diffs.groupby(lambda _: 0).mean()
    return diffs.groupby(level=trained, dropna=False, sort=True).mean()


def _compare(
    frame: Any,
    keys: list[str],
    better: Mapping[str, Any],
    worse: Sequence[Mapping[str, Any]],
    higher_is_better: bool,
    confidence: float = CONFIDENCE,
    labels: tuple[str, str] | None = None,
) -> Comparison:
    import pandas as pd

    a = _per_unit(frame, better, keys)
    bs = [_per_unit(frame, w, keys) for w in worse]
    table = pd.concat([a.rename("a"), *(b.rename(f"b{i}") for i, b in enumerate(bs))], axis=1)
    paired = table.dropna()
    b_mean = paired[[f"b{i}" for i in range(len(bs))]].mean(axis=1)
    iv = mean_interval(_per_training(paired["a"] - b_mean, keys).to_numpy(), confidence)
    better_label, worse_label = labels or (
        _label(better),
        " | ".join(_label(w) for w in worse),
    )
    return Comparison(
        better=better_label,
        worse=worse_label,
        interval=iv,
        mean_better=float(paired["a"].mean()) if len(paired) else None,
        mean_worse=float(b_mean.mean()) if len(paired) else None,
        unpaired=len(table) - len(paired),
        side=side(iv, higher_is_better),
    )


def _fmt(x: float | None, signed: bool = False) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    sign = "+" if signed else ""
    return f"{x:{sign},.0f}" if abs(x) >= 1000 else f"{x:{sign}.2f}"


def _interval_text(iv: Interval) -> str:
    if iv.mean is None:
        return "no pairs"
    if iv.lo is None:
        return f"{_fmt(iv.mean, True)} (n = 1, no interval)"
    return (
        f"{_fmt(iv.mean, True)} [{_fmt(iv.lo, True)}, {_fmt(iv.hi, True)}] "
        f"({iv.method}, n = {iv.n})"
    )


def _evaluate_paired(claim: PairedClaim, r: MatrixResults) -> Verdict:
    frame, keys, notes = _prepare(claim, r, set(claim.better))
    cmp = _compare(frame, keys, claim.better, claim.worse, claim.higher_is_better)
    if cmp.unpaired:
        notes.append(f"{cmp.unpaired} units without a partner or a value left out")
    iv = cmp.interval
    status = {1: SUPPORTED, -1: CONTRADICTED, 0: INCONCLUSIVE}[cmp.side]
    better = "higher" if claim.higher_is_better else "lower"
    if iv.n == 0:
        reason = "no pair has a value on both sides"
    elif iv.n == 1:
        reason = f"one pair ({_fmt(iv.mean, True)}): no interval (more objects or seeds)"
    elif status == INCONCLUSIVE:
        reason = f"the interval holds 0: {_interval_text(iv)}"
    else:
        on = "the claimed" if status == SUPPORTED else "the other"
        reason = f"the interval excludes 0 on {on} side ({better} is better): {_interval_text(iv)}"
    return Verdict(claim, status, reason, r.source, (cmp,), notes=tuple([*r.notes, *notes]))


def _ranking_share(frame: Any, claim: RankingClaim, keys: list[str]) -> tuple[float | None, int]:
    """(share of bootstrap resamples of the complete units in which the claim holds on the
    means, ties against it; the number of complete units)."""
    import numpy as np
    import pandas as pd

    per = [_per_unit(frame, {claim.axis: lv}, keys).rename(i) for i, lv in enumerate(claim.levels)]
    units = pd.concat(per, axis=1).dropna().to_numpy(dtype=np.float64)
    n = len(units)
    if n < 2:
        return None, n
    sign = 1.0 if claim.higher_is_better else -1.0
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    means = sign * units[rng.integers(0, n, size=(BOOTSTRAP_RESAMPLES, n))].mean(axis=1)
    if claim.best is None:
        holds = np.all(means[:, :-1] > means[:, 1:], axis=1)
    else:
        c = claim.levels.index(claim.best)
        rivals = np.delete(means, c, axis=1) >= means[:, c : c + 1]
        holds = rivals.sum(axis=1) < claim.top
    return float(holds.mean()), n


def _evaluate_ranking(claim: RankingClaim, r: MatrixResults) -> Verdict:
    frame, keys, notes = _prepare(claim, r, {claim.axis})
    lv = claim.levels
    L = len(lv)
    if claim.best is None:
        pairs = [(i, j) for i in range(L) for j in range(i + 1, L)]
    else:
        c = lv.index(claim.best)
        pairs = [(c, j) for j in range(L) if j != c]
    confidence = 1.0 - (1.0 - CONFIDENCE) / len(pairs)
    comps = tuple(
        _compare(
            frame,
            keys,
            {claim.axis: lv[i]},
            [{claim.axis: lv[j]}],
            claim.higher_is_better,
            confidence,
            labels=(str(_norm(lv[i])), str(_norm(lv[j]))),
        )
        for i, j in pairs
    )
    share, units = _ranking_share(frame, claim, keys)
    means = tuple(
        (str(_norm(v)), _finite_mean(_per_unit(frame, {claim.axis: v}, keys))) for v in lv
    )
    beats = sum(cmp.side == 1 for cmp in comps)
    beaten = sum(cmp.side == -1 for cmp in comps)
    rule = f"{len(pairs)} comparisons, each at {100 * confidence:.4g} % (Bonferroni)"
    if claim.best is None:
        adjacent = [cmp for (i, j), cmp in zip(pairs, comps) if j == i + 1]
        if beaten:
            status, reason = CONTRADICTED, f"{beaten} pair(s) significantly reversed ({rule})"
        elif all(cmp.side == 1 for cmp in adjacent):
            status, reason = SUPPORTED, f"every adjacent pair significantly in order ({rule})"
        else:
            n_in = sum(cmp.side == 1 for cmp in adjacent)
            status = INCONCLUSIVE
            reason = f"{n_in} of {len(adjacent)} adjacent pairs significantly in order ({rule})"
    else:
        k = claim.top
        counts = f"beats {beats} of {L - 1} significantly, beaten by {beaten} ({rule})"
        if beaten >= k:
            status = CONTRADICTED
        elif beats >= L - k:
            status = SUPPORTED
        else:
            status = INCONCLUSIVE
        reason = counts
    return Verdict(
        claim,
        status,
        reason,
        r.source,
        comps,
        share=share,
        units=units,
        means=means,
        notes=tuple([*r.notes, *notes]),
    )


def _finite_mean(s: Any) -> float | None:
    s = s.dropna()
    return float(s.mean()) if len(s) else None


def evaluate_claim(claim: Claim, results: MatrixResults | None) -> Verdict:
    """The verdict of ``claim`` on its matrix's ``results`` (None: not run)."""
    if results is None:
        return Verdict(
            claim,
            NOT_RUN,
            f"no results yet: run `rcvbench ablate {claim.matrix_file}`",
        )
    pending = _check(claim, results)
    if pending:
        return Verdict(claim, NOT_RUN, pending, results.source, notes=results.notes)
    if isinstance(claim, PairedClaim):
        return _evaluate_paired(claim, results)
    if isinstance(claim, RankingClaim):
        return _evaluate_ranking(claim, results)
    raise TypeError(f"claim {claim.id}: unknown kind {type(claim).__name__}")


def evaluate_claims(
    results_by_matrix: Mapping[str, MatrixResults | Any | None],
    claims: Sequence[Claim] = CLAIMS,
) -> list[Verdict]:
    """Every claim's verdict. ``results_by_matrix``: matrix name -> its results
    (:class:`MatrixResults`, a bare results DataFrame, or None when not run; a matrix not
    in the mapping is not run either)."""
    out = []
    for claim in claims:
        r = results_by_matrix.get(claim.matrix)
        if r is not None and not isinstance(r, MatrixResults):
            r = from_frame(claim.matrix, r)
        out.append(evaluate_claim(claim, r))
    return out
