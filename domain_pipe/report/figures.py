"""Figures shared by stages and the report (matplotlib's object API: no pyplot state)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure


def save_png(fig: Figure, path: Path, dpi: int = 120) -> None:
    """Render with Agg and save without a timestamp (stable bytes for equal figures)."""
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=dpi, metadata={"Software": None})


def save_svg(fig: Figure, path: Path) -> None:
    """Save as SVG without a date and with fixed element ids (matplotlib salts them with a
    random value per process unless ``svg.hashsalt`` is set): stable bytes for equal figures."""
    from matplotlib import rc_context

    with rc_context({"svg.hashsalt": "domain-pipe"}):
        fig.savefig(path, metadata={"Date": None})


def save_png_svg(fig: Figure, stem: Path) -> list[str]:
    """``stem``.png and ``stem``.svg (as ``save_png``, ``save_svg``); returns the file names."""
    save_png(fig, stem.with_suffix(".png"))
    save_svg(fig, stem.with_suffix(".svg"))
    return [stem.with_suffix(".png").name, stem.with_suffix(".svg").name]


def plot_model_error(tables: dict[str, list[dict]], path: Path) -> None:
    """Fig. 4: cumulative model error (log scale: it grows by orders of magnitude over H) over
    rollout length, one line per dataset, ± std over the start states (their n in the title).

    Args: tables: title -> rows with horizon, mean, std, starts (from ``error_table``).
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
    )
    counts = sorted({r["starts"] for rows in tables.values() for r in rows})
    n = f"{counts[0]}–{counts[-1]}" if len(counts) > 1 else "/".join(map(str, counts))
    ax.set_title(f"cumulative model error (± std over n={n} start states)", fontsize=9)
    ax.set_xticks(sorted({r["horizon"] for rows in tables.values() for r in rows}))
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, path)


def plot_learning_curve(
    eval_log: list[dict],
    path: Path,
    title: str,
    score: Callable[[float], float] | None = None,
    dpi: int = 120,
) -> None:
    """``learning_curve_figure`` saved as a PNG."""
    save_png(learning_curve_figure(eval_log, title, score), path, dpi)


def learning_curve_figure(
    eval_log: list[dict], title: str, score: Callable[[float], float] | None = None
) -> Figure:
    """A run's learning curve: x = gradient step, y = the mean over each evaluation's episodes
    of the normalised score (``score`` maps a return to it) or, without ``score``, of the return;
    a ±1 sample-std band over episodes where every plotted evaluation ran at least 2 (n in the
    legend). The y axis holds 0 and, for scores, 0–100.

    Args:
        eval_log: evaluation records as the trainers write them (``step``, ``returns``: the
            episodes' returns, empty or absent when no episode ran).
    Raises:
        ValueError: the log is empty, or no record has a return (no episodes were run).
    """
    if not eval_log:
        raise ValueError(f"learning curve {title!r}: the eval log is empty (no evaluation ran)")
    points = [r for r in eval_log if r.get("returns")]
    if not points:
        raise ValueError(
            f"learning curve {title!r}: no evaluation record has a return (no episodes were run)"
        )
    values = [np.array([score(x) if score else x for x in r["returns"]], float) for r in points]
    steps = np.array([r["step"] for r in points], dtype=float)
    mean = np.array([v.mean() for v in values])
    episodes = sorted({len(v) for v in values})
    fig = Figure(figsize=(5, 3.4))
    ax = fig.subplots()
    n = "/".join(map(str, episodes))
    ax.plot(steps, mean, marker="o", markersize=3, label=f"mean over n={n} episodes")
    low, high = min(0.0, float(mean.min())), max(100.0 if score else 0.0, float(mean.max()))
    if episodes[0] >= 2:
        std = np.array([v.std(ddof=1) for v in values])
        ax.fill_between(
            steps, mean - std, mean + std, alpha=0.25, linewidth=0, label="±1 sample std"
        )
        low, high = min(low, float((mean - std).min())), max(high, float((mean + std).max()))
    margin = 0.02 * (high - low or 1.0)
    ax.set(
        xlabel="gradient step",
        ylabel="normalised score" if score else "return",
        ylim=(low - margin, high + margin),
    )
    ax.set_title(title, fontsize=8)
    ax.legend(fontsize=7)
    ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
    fig.tight_layout()
    return fig
