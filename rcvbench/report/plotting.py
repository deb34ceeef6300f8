"""What every figure shares: its stages, readability limits, colours, legends and saving."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from rcvbench import columns as C
from rcvbench.atomic import atomic_write_bytes

STAGES = C.STAGES
# Readability limits, for every matrix however large: a legend lists at most MAX_LEGEND
# series (the rest drawn grey, counted in one entry), a bar chart holds MAX_BARS bars per
# panel in up to MAX_BAR_COLUMNS panels, and no figure is taller than MAX_HEIGHT_IN inches.
MAX_LEGEND = 16
MAX_BARS = 40
MAX_BAR_COLUMNS = 3
MAX_HEIGHT_IN = 10.0
OTHERS_COLOUR = "0.75"


def _colours(n: int) -> list[Any]:
    """n distinct colours: matplotlib's cycle up to 10, tab20 up to 20, then a colormap."""
    import matplotlib.pyplot as plt

    if n <= 10:
        return [f"C{i}" for i in range(n)]
    if n <= 20:
        return list(plt.get_cmap("tab20").colors[:n])
    return [plt.get_cmap("turbo")(i / max(n - 1, 1)) for i in range(n)]


def _legend_keys(labels: list[str]) -> tuple[list[str], int]:
    """The labels a legend lists (the first MAX_LEGEND, or MAX_LEGEND - 1 and an "others"
    entry) and how many are left out of it."""
    if len(labels) <= MAX_LEGEND:
        return labels, 0
    return labels[: MAX_LEGEND - 1], len(labels) - (MAX_LEGEND - 1)


def _variant_label(row: Any, axes: list[str]) -> str:
    return ", ".join(f"{k.split('.')[-1]}={row[k]}" for k in axes) or "all"


def save_figure(fig: Any, out: Path, name: str) -> list[Path]:
    """``out/<name>.png`` and ``.pdf`` (no timestamps in either), written atomically."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext, meta in (("png", {"Software": None}), ("pdf", {"CreationDate": None})):
        buf = io.BytesIO()
        fig.savefig(buf, format=ext, dpi=120, bbox_inches="tight", metadata=meta)
        atomic_write_bytes(out / f"{name}.{ext}", buf.getvalue())
        paths.append(out / f"{name}.{ext}")
    return paths
