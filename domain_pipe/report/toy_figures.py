"""Figures of the toy MDP (paper Fig. 6)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from domain_pipe.data.batch import TransitionBatch
from domain_pipe.envs.toy import toy_mean, toy_std
from domain_pipe.report.figures import save_png


def plot_toy_data(batch: TransitionBatch, path: Path, bins: int, dpi: int) -> dict:
    """Fig. 6(a): the offline data (a, s') over the true mu(a) +- sigma(a), and the action
    histogram of the behaviour policy. Returns summary numbers of the plotted data."""
    a = batch.actions[:, 0]
    s_next = batch.next_observations[:, 0]
    grid = np.linspace(-1, 1, 401)
    fig = Figure(figsize=(8, 3.2))
    ax_data, ax_hist = fig.subplots(1, 2)
    mu, sigma = toy_mean(grid), toy_std(grid)
    ax_data.fill_between(
        grid,
        mu - 2 * sigma,
        mu + 2 * sigma,
        color="tab:blue",
        alpha=0.25,
        label="true $\\mu(a) \\pm 2\\sigma(a)$",
    )
    ax_data.plot(grid, mu, color="tab:blue", lw=1)
    ax_data.scatter(a, s_next, s=4, color="black", alpha=0.5, label="offline data")
    ax_data.set(xlabel="action a", ylabel="next state s'", xlim=(-1, 1), title="(a) offline data")
    ax_data.legend(loc="lower center", fontsize=7)
    counts, edges = np.histogram(a, bins=bins, range=(-1, 1))
    ax_hist.bar(edges[:-1], counts, width=np.diff(edges), align="edge", color="gray")
    ax_hist.set(xlabel="action a", ylabel="count", xlim=(-1, 1), title="behaviour actions")
    fig.tight_layout()
    save_png(fig, path, dpi)
    inside = float(np.mean(np.abs(a) < 0.6))
    return {"action_share_abs_below_0.6": inside, "action_std": float(a.std())}


def plot_toy_model(table: dict[str, np.ndarray], path: Path, dpi: int) -> None:
    """Fig. 6(b): the model's mean of s' at s = 0 over a, ± the spread across elites, against the
    true mu(a) ± sigma(a). ``table`` holds the columns of ``toy_model_table``."""
    a = table["action"]
    fig = Figure(figsize=(5, 3.4))
    ax = fig.subplots()
    ax.fill_between(
        a,
        table["true_mean"] - table["true_std"],
        table["true_mean"] + table["true_std"],
        color="tab:blue",
        alpha=0.25,
        label="true $\\mu(a) \\pm \\sigma(a)$",
    )
    ax.plot(a, table["true_mean"], color="tab:blue", lw=1)
    lo, hi = (
        table["model_mean"] - table["model_spread"],
        table["model_mean"] + table["model_spread"],
    )
    ax.fill_between(a, lo, hi, color="tab:red", alpha=0.3, label="model mean ± elite spread")
    ax.plot(a, table["model_mean"], color="tab:red", lw=1.2)
    ax.axvspan(-0.35, 0.35, color="gray", alpha=0.08, label="behaviour ±1 std")
    ax.set(
        xlabel="action a",
        ylabel="next state s' at s = 0",
        xlim=(-1, 1),
        title="(b) learned dynamics at s = 0",
    )
    ax.legend(loc="lower center", fontsize=7)
    fig.tight_layout()
    save_png(fig, path, dpi)


def plot_toy_q(
    a: np.ndarray, curves: dict[str, list[np.ndarray]], halfwidth: float, path: Path, dpi: int = 120
) -> None:
    """Fig. 6(d): Q(0, a), mean ± std over seeds per algorithm, behaviour region shaded."""
    fig = Figure(figsize=(5, 3.4))
    ax = fig.subplots()
    ax.axvspan(-halfwidth, halfwidth, color="gray", alpha=0.12, label="behaviour region")
    for (algo, qs), color in zip(sorted(curves.items()), ("tab:blue", "tab:orange", "tab:green")):
        q = np.stack(qs)  # (seeds, G)
        mean, std = q.mean(0), q.std(0)
        ax.fill_between(a, mean - std, mean + std, color=color, alpha=0.25)
        ax.plot(a, mean, color=color, label=f"{algo.upper()} ({len(qs)} seeds)")
        ax.axvline(a[int(np.argmax(mean))], color=color, ls="--", lw=0.8)
    ax.set(
        xlabel="action a", ylabel="Q(s=0, a)", xlim=(-1, 1), title="(d) Q of model data at s = 0"
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, path, dpi)


def plot_model_data_error(
    data: dict[str, np.ndarray], halfwidth: float, path: Path, dpi: int = 120
) -> None:
    """Fig. 6(c): model transitions (a, ŝ') coloured by their error against the true dynamics."""
    fig = Figure(figsize=(5, 3.4))
    ax = fig.subplots()
    points = ax.scatter(
        data["action"],
        data["next_state"],
        c=data["error"],
        s=3,
        cmap="RdYlGn_r",
        vmin=0,
        vmax=float(np.quantile(data["error"], 0.98)) or 1.0,
    )
    fig.colorbar(points, ax=ax, label="|ŝ' − μ(a)|")
    ax.axvspan(-halfwidth, halfwidth, color="gray", alpha=0.08)
    ax.set(
        xlabel="action a",
        ylabel="model next state ŝ'",
        xlim=(-1, 1),
        title="(c) error of model data",
    )
    fig.tight_layout()
    save_png(fig, path, dpi)
