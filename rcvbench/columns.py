"""The names of the pose-accuracy columns, declared once: evaluate writes them (summary.json),
ablation gathers them (results.parquet, ``score_*``), report and paper read them.

Two errors are easy to confuse and so are their AUCs:

- ADD(S): ADD for an object without symmetry, ADD-S for a symmetric one (the paper's and
  the YCB-V/LM-O tables' "ADD(S)"); spelled ``add_or_adds`` in every key.
- ADD-S: the symmetric error (closest model point) for every object; spelled ``adds``.

Keys once were ``add_s_auc`` (ADD(S)) beside ``adds_auc`` (ADD-S): one underscore apart.
Now each key starts with what it is (``acc_`` accuracy at 10 % of the diameter, ``auc_``
area under the accuracy-threshold curve up to 10 cm; both in %), then the error, then
``_icp`` when measured after ICP. Files written under the old names are read through
:func:`upgrade` (results CSV/parquet, summary.json); a matrix naming an old key is
refused with the new name (:func:`renamed`).
"""

from __future__ import annotations

from typing import Any

ADD_OR_ADDS = "add_or_adds"  # ADD(S): ADD, or ADD-S for a symmetric object
ADDS = "adds"  # ADD-S, for every object
ICP = "_icp"  # suffix: after ICP refinement

ACC_ADD_OR_ADDS = f"acc_{ADD_OR_ADDS}"  # % of rows whose ADD(S) < 10 % of the diameter
AUC_ADD_OR_ADDS = f"auc_{ADD_OR_ADDS}"  # ADD(S) AUC, %
AUC_ADDS = f"auc_{ADDS}"  # ADD-S AUC, %

# Per-object summary keys (summary.json), before ICP then after it.
ACCURACY = (ACC_ADD_OR_ADDS, AUC_ADDS, AUC_ADD_OR_ADDS)
SUMMARY_ACCURACY = (*ACCURACY, *(k + ICP for k in ACCURACY))

SCORE = "score_"  # ablation results: the cell's own ICP setting applied


def score(key: str) -> str:
    """The ablation results column of ``key`` with the cell's ICP setting: ``score_<key>``."""
    return SCORE + key


SCORE_ACC_ADD_OR_ADDS = score(ACC_ADD_OR_ADDS)
SCORE_AUC_ADD_OR_ADDS = score(AUC_ADD_OR_ADDS)
SCORE_AUC_ADDS = score(AUC_ADDS)
SCORES = tuple(score(k) for k in ACCURACY)

# What the old names mean now.
LEGACY = {
    "add_s_acc": ACC_ADD_OR_ADDS,
    "adds_auc": AUC_ADDS,
    "add_s_auc": AUC_ADD_OR_ADDS,
    **{
        f"{old}{ICP}": f"{new}{ICP}"
        for old, new in (
            ("add_s_acc", ACC_ADD_OR_ADDS),
            ("adds_auc", AUC_ADDS),
            ("add_s_auc", AUC_ADD_OR_ADDS),
        )
    },
    "score_add_s": SCORE_ACC_ADD_OR_ADDS,
    "score_adds_auc": SCORE_AUC_ADDS,
    "score_add_s_auc": SCORE_AUC_ADD_OR_ADDS,
}


def renamed(name: str) -> str | None:
    """The current name of an old accuracy key, or None when ``name`` is not one."""
    return LEGACY.get(name)


def upgrade(values: dict[str, Any]) -> dict[str, Any]:
    """``values`` (a summary's per-object metrics) with old keys under their new names; a
    key present under both keeps the new one's value."""
    out = {k: v for k, v in values.items() if k not in LEGACY}
    for old, new in LEGACY.items():
        if old in values and new not in values:
            out[new] = values[old]
    return out


def upgrade_frame(df: Any) -> Any:
    """A results DataFrame (CSV or parquet of an older rcvbench) with the current column
    names; one already current is returned as it is. A column present under both names
    keeps the current one."""
    present = [old for old in LEGACY if old in df.columns]
    if not present:
        return df
    stale = [old for old in present if LEGACY[old] in df.columns]
    df = df.drop(columns=stale) if stale else df
    return df.rename(columns={old: LEGACY[old] for old in present if old not in stale})


__all__ = [
    "ADD_OR_ADDS",
    "ADDS",
    "ICP",
    "ACC_ADD_OR_ADDS",
    "AUC_ADD_OR_ADDS",
    "AUC_ADDS",
    "ACCURACY",
    "SUMMARY_ACCURACY",
    "SCORE",
    "score",
    "SCORES",
    "SCORE_ACC_ADD_OR_ADDS",
    "SCORE_AUC_ADD_OR_ADDS",
    "SCORE_AUC_ADDS",
    "LEGACY",
    "renamed",
    "upgrade",
    "upgrade_frame",
]
