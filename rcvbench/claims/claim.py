"""What a claim is: the verdict statuses, the rule constants, :class:`ClaimError` and the
claim data classes (:class:`Claim`, :class:`PairedClaim`, :class:`RankingClaim`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from rcvbench import columns as C
from rcvbench.errors import AblationError

BOOTSTRAP_MIN_N = 10
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
CONFIDENCE = 0.95

SUPPORTED, CONTRADICTED, INCONCLUSIVE, NOT_RUN = (
    "supported",
    "contradicted",
    "inconclusive",
    "not run",
)

# Result columns that ICP leaves alone: computed before the pose is refined, or facts of the
# training. Everything else (score_*, *_icp, fps, t_icp_ms) may differ between ICP off and on.
ICP_FREE = frozenset(
    {
        "miou",
        "vcs",
        "kp_err_mm",
        "failed",
        *C.ACCURACY,  # acc_add_or_adds, auc_adds, auc_add_or_adds: before ICP in every cell
        "train_miou",
        "train_vcs",
        "train_radius_err_mm",
        "train_vcs_const",
        "train_vcs_frame_mean",
        "train_seconds",
        "converge_seconds",
        "params",
        "params_ed_s",
        "params_ed_m",
        "params_ed_sm",
        "memory_mb",
    }
)
ICP_AXIS = "eval.icp"
PAIR_KEYS = ("obj_id", "seed")


class ClaimError(AblationError):
    """A claim names an axis, a level or a metric that its matrix's results lack."""


# --- claims as data ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Claim:
    """What every claim has: where it is tested and what the paper says."""

    id: str  # stable short name, e.g. "cascade-miou"
    title: str  # the claim in our words, one line
    matrix: str  # the matrix's name (its file's stem), e.g. "cascade_vs_parallel"
    quote: str  # the paper's sentence, or the table rows it rests on
    where_in_paper: str  # section and table/figure label
    metric: str  # a results column (rcvbench.columns, ablation.METRICS)
    higher_is_better: bool = True
    minus: str | None = None  # compare ``metric - minus`` per row (e.g. test - train VCS)
    where: Mapping[str, Any] = field(default_factory=dict)  # axis values held fixed
    paper: tuple[tuple[str, str], ...] = ()  # the paper's numbers: (label, value text)
    paper_effect: str = ""  # the paper's own comparison, e.g. "91.7 vs 76.3 (+15.4)"
    note: str = ""

    @property
    def matrix_file(self) -> str:
        return f"ablations/{self.matrix}.toml"

    @property
    def quantity(self) -> str:
        return f"{self.metric} - {self.minus}" if self.minus else self.metric

    def axes_named(self) -> dict[str, list[Any]]:
        """{axis: [values]} of every axis value the claim names."""
        raise NotImplementedError


@dataclass(frozen=True)
class PairedClaim(Claim):
    """``better`` beats ``worse`` (each of several ``worse`` cells averaged within a pair)."""

    better: Mapping[str, Any] = field(default_factory=dict)
    worse: tuple[Mapping[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if isinstance(self.worse, Mapping):
            object.__setattr__(self, "worse", (self.worse,))
        keys = set(self.better)
        if not keys or any(set(w) != keys for w in self.worse) or not self.worse:
            raise ValueError(f"claim {self.id}: better and worse must name the same axes")

    def axes_named(self) -> dict[str, list[Any]]:
        out: dict[str, list[Any]] = {}
        for cell in (self.where, self.better, *self.worse):
            for k, v in cell.items():
                out.setdefault(k, []).append(v)
        return out


@dataclass(frozen=True)
class RankingClaim(Claim):
    """``best`` is among the top ``top`` of ``levels`` of ``axis``; or, with ``best`` None,
    ``levels`` are in the claimed order (best first)."""

    axis: str = ""
    levels: tuple[Any, ...] = ()
    best: Any = None
    top: int = 1

    def __post_init__(self) -> None:
        if len(self.levels) < 2 or (self.best is not None and self.best not in self.levels):
            raise ValueError(f"claim {self.id}: levels must hold best and at least two values")
        if self.best is not None and not 1 <= self.top < len(self.levels):
            raise ValueError(f"claim {self.id}: top must be in 1..{len(self.levels) - 1}")

    def axes_named(self) -> dict[str, list[Any]]:
        out = {k: [v] for k, v in self.where.items()}
        out.setdefault(self.axis, []).extend(self.levels)
        return out
