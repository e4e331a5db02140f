"""Figure plumbing: the non-interactive Agg backend, one look for every validation figure."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display, safe on CI and in worker threads
import matplotlib.pyplot as plt  # noqa: E402  (after the backend choice)

DPI = 110


def new_figure(rows: int, cols: int = 1, *, size: tuple[float, float] = (9.0, 7.0), **kw):
    fig, axes = plt.subplots(rows, cols, figsize=size, **kw)
    return fig, axes


def save(fig, directory: Path, filename: str) -> Path:
    """Write ``fig`` as ``directory/filename`` (directories created) and close it."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / filename
    for ax in fig.axes:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path
