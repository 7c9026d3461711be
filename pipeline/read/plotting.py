"""Figure plumbing shared by every figure: an Agg canvas and deterministic PNG/PDF files."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from tasks.atomic import write_bytes_atomic

DPI = 150  # PNG resolution; with MIN_WIDTH_IN every PNG is >= 960 px wide
MIN_WIDTH_IN = 6.4


def new_figure(width: float, height: float) -> Any:
    """A Figure on the Agg canvas (no pyplot, no global state), at least MIN_WIDTH_IN
    inches wide (a title and a legend need the room even for one panel)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(max(width, MIN_WIDTH_IN), height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Any, stem: Path) -> list[Path]:
    """Write stem.png and stem.pdf atomically, without timestamps (deterministic bytes)."""
    paths = []
    for fmt, metadata in (("png", {"Software": None}),
                          ("pdf", {"CreationDate": None, "ModDate": None, "Producer": None})):
        buffer = io.BytesIO()
        fig.savefig(buffer, format=fmt, dpi=DPI, metadata=metadata)
        path = stem.with_suffix(f".{fmt}")
        write_bytes_atomic(path, buffer.getvalue())
        paths.append(path)
    return paths
