"""Matplotlib, headless, and one way to save a figure."""

from __future__ import annotations

from pathlib import Path


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, out: str | Path, title: str | None = None, dpi: int = 80) -> Path:
    """Title, lay out, write ``fig`` to ``out`` (parents created) and close it; returns the path."""
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    fig.clf()
    pyplot().close(fig)
    return out
