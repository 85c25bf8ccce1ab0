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


def save_png_svg(fig: Figure, stem: Path) -> list[str]:
    """``stem``.png (as ``save_png``) and ``stem``.svg without a date; returns the file names."""
    save_png(fig, stem.with_suffix(".png"))
    fig.savefig(stem.with_suffix(".svg"), metadata={"Date": None})
    return [stem.with_suffix(".png").name, stem.with_suffix(".svg").name]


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


def plot_learning_curve(eval_log: list[dict], path: Path, title: str, dpi: int = 120) -> None:
    """A run's learning curve: x = gradient step, y = normalised score when the records have
    one (else the mean return), with a ±std band when every plotted record has its std
    (``normalized_std`` for scores, ``return_std`` for returns).

    Args:
        eval_log: evaluation records as the trainers write them (``step``, ``return_mean``,
            ``return_std``, ``normalized_score``; ``normalized_std`` optional).
    Raises:
        ValueError: the log is empty, or no record has a return (no episodes were run).
    """
    if not eval_log:
        raise ValueError(f"learning curve {title!r}: the eval log is empty (no evaluation ran)")
    normalised = any(r.get("normalized_score") is not None for r in eval_log)
    name, std_name, label = (
        ("normalized_score", "normalized_std", "normalised score")
        if normalised
        else ("return_mean", "return_std", "return (mean over episodes)")
    )
    points = [r for r in eval_log if r.get(name) is not None]
    if not points:
        raise ValueError(
            f"learning curve {title!r}: no evaluation record has a return (no episodes were run)"
        )
    steps = np.array([r["step"] for r in points], dtype=float)
    mean = np.array([r[name] for r in points], dtype=float)
    fig = Figure(figsize=(5, 3.4))
    ax = fig.subplots()
    if all(r.get(std_name) is not None for r in points):
        std = np.array([r[std_name] for r in points], dtype=float)
        ax.fill_between(steps, mean - std, mean + std, alpha=0.25, linewidth=0, label="±1 std")
        ax.legend(fontsize=7)
    ax.plot(steps, mean, marker="o", markersize=3)
    ax.set(xlabel="gradient step", ylabel=label, title=title)
    ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
    fig.tight_layout()
    save_png(fig, path, dpi)
