"""Figures shared by stages and the report (matplotlib's object API: no pyplot state)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure


def save_png(fig: Figure, path: Path, dpi: int = 120) -> None:
    """Render with Agg and save without a timestamp (stable bytes for equal figures)."""
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=dpi, metadata={"Software": None})


def plot_model_error(tables: dict[str, list[dict]], path: Path) -> None:
    """Fig. 4: cumulative model error (log scale) over rollout length, one line per dataset.

    Args: tables: title -> rows with horizon, mean, std (from ``error_table``).
    """
    fig = Figure(figsize=(5, 3.4))
    ax = fig.subplots()
    for title, rows in tables.items():
        h = np.array([r["horizon"] for r in rows])
        mean, std = np.array([r["mean"] for r in rows]), np.array([r["std"] for r in rows])
        ax.errorbar(h, mean, yerr=std, marker="o", capsize=3, label=title)
    ax.set(
        xlabel="rollout length H",
        ylabel="cumulative state error",
        yscale="log",
        title="cumulative model error",
    )
    ax.set_xticks(sorted({r["horizon"] for rows in tables.values() for r in rows}))
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, path)
