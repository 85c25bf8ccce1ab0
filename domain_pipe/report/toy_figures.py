"""Figures of the toy MDP (paper Fig. 6). Each ``*_figure`` returns the figure (tests read its
axes); each ``plot_*`` saves it. The state space is [-1, 1], so every next-state axis shows
all of it; Q axes hold 0; the error colour scale is fixed (``ERROR_SCALE``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from domain_pipe.data.batch import TransitionBatch
from domain_pipe.envs.toy import toy_mean, toy_std
from domain_pipe.report.figures import save_png

STATE_LIMITS = (-1.1, 1.1)  # the toy's state space [-1, 1], with a margin
ERROR_SCALE = (0.0, 0.5)  # Fig. 6(c)'s colour scale of |ŝ' − μ(a)|; larger errors take its top


def _holding(*values: np.ndarray) -> tuple[float, float]:
    """``STATE_LIMITS``, widened to hold every value (a learned model may leave [-1, 1])."""
    low = min([STATE_LIMITS[0], *(float(v.min()) - 0.05 for v in values if len(v))])
    high = max([STATE_LIMITS[1], *(float(v.max()) + 0.05 for v in values if len(v))])
    return low, high


def plot_toy_data(batch: TransitionBatch, path: Path, bins: int, dpi: int) -> dict:
    """``toy_data_figure`` saved. Returns summary numbers of the plotted data."""
    save_png(toy_data_figure(batch, bins), path, dpi)
    a = batch.actions[:, 0]
    inside = float(np.mean(np.abs(a) < 0.6))
    return {"action_share_abs_below_0.6": inside, "action_std": float(a.std())}


def toy_data_figure(batch: TransitionBatch, bins: int) -> Figure:
    """Fig. 6(a): the offline data (a, s') over the true mu(a) ± 2 sigma(a), and the action
    histogram of the behaviour policy; n transitions in the title."""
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
    ax_data.set(xlabel="action a", ylabel="next state s'", xlim=(-1, 1), ylim=STATE_LIMITS)
    ax_data.set_title(f"(a) offline data: n={len(a)} transitions", fontsize=9)
    ax_data.legend(loc="lower center", fontsize=7)
    counts, edges = np.histogram(a, bins=bins, range=(-1, 1))
    ax_hist.bar(edges[:-1], counts, width=np.diff(edges), align="edge", color="gray")
    ax_hist.set(xlabel="action a", ylabel="count", xlim=(-1, 1))
    ax_hist.set_title(f"behaviour actions ({bins} bins)", fontsize=9)
    fig.tight_layout()
    return fig


def plot_toy_model(table: dict[str, np.ndarray], elites: int, path: Path, dpi: int) -> None:
    """``toy_model_figure`` saved."""
    save_png(toy_model_figure(table, elites), path, dpi)


def toy_model_figure(table: dict[str, np.ndarray], elites: int) -> Figure:
    """Fig. 6(b): the model's mean of s' at s = 0 over a, ± the spread across its ``elites``
    members, against the true mu(a) ± sigma(a). ``table`` holds the columns of
    ``toy_model_table``."""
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
    label = f"model mean ± spread over {elites} elites"
    ax.fill_between(a, lo, hi, color="tab:red", alpha=0.3, label=label)
    ax.plot(a, table["model_mean"], color="tab:red", lw=1.2)
    ax.axvspan(-0.35, 0.35, color="gray", alpha=0.08, label="behaviour ±1 std")
    ax.set(xlabel="action a", ylabel="next state s' at s = 0", xlim=(-1, 1), ylim=_holding(lo, hi))
    ax.set_title("(b) learned dynamics at s = 0", fontsize=9)
    ax.legend(loc="lower center", fontsize=7)
    fig.tight_layout()
    return fig


def plot_toy_q(
    a: np.ndarray,
    curves: dict[str, list[np.ndarray]],
    halfwidth: float,
    budget: str,
    path: Path,
    dpi: int = 120,
) -> None:
    """``toy_q_figure`` saved."""
    save_png(toy_q_figure(a, curves, halfwidth, budget), path, dpi)


def toy_q_figure(
    a: np.ndarray, curves: dict[str, list[np.ndarray]], halfwidth: float, budget: str
) -> Figure:
    """Fig. 6(d): Q(0, a) per algorithm, the mean over seeds with a ±1 sample-std band where
    n ≥ 2 (n in the legend), the behaviour region shaded, the y axis holding 0 and the
    policies' ``budget`` (e.g. ``3000 steps``) in the title.

    Raises:
        ValueError: an algorithm has no seeds.
    """
    if not all(curves.values()):
        raise ValueError(f"Fig. 6(d): no seeds for {[k for k, v in curves.items() if not v]}")
    fig = Figure(figsize=(5, 3.4))
    ax = fig.subplots()
    ax.axvspan(-halfwidth, halfwidth, color="gray", alpha=0.12, label="behaviour region")
    low, high, banded = 0.0, 0.0, False
    for (algo, qs), color in zip(sorted(curves.items()), ("tab:blue", "tab:orange", "tab:green")):
        q = np.stack(qs)  # (seeds, G)
        mean = q.mean(0)
        ax.plot(a, mean, color=color, label=f"{algo.upper()} (n={len(qs)} seeds)")
        ax.axvline(a[int(np.argmax(mean))], color=color, ls="--", lw=0.8)
        low, high = min(low, float(mean.min())), max(high, float(mean.max()))
        if len(qs) > 1:
            std = q.std(0, ddof=1)
            ax.fill_between(a, mean - std, mean + std, color=color, alpha=0.25, linewidth=0)
            low, high = min(low, float((mean - std).min())), max(high, float((mean + std).max()))
            banded = True
    margin = 0.03 * (high - low or 1.0)
    ax.set(xlabel="action a", ylabel="Q(s=0, a)", xlim=(-1, 1), ylim=(low - margin, high + margin))
    ax.set_title(f"(d) Q of model data at s = 0; {budget}", fontsize=8)
    legend = "mean over n seeds" + (" ± 1 sample std" if banded else "")
    ax.legend(fontsize=7, title=legend, title_fontsize=6)
    fig.tight_layout()
    return fig


def plot_model_data_error(
    data: dict[str, np.ndarray], halfwidth: float, horizon: int, path: Path, dpi: int = 120
) -> None:
    """``model_data_error_figure`` saved."""
    save_png(model_data_error_figure(data, halfwidth, horizon), path, dpi)


def model_data_error_figure(data: dict[str, np.ndarray], halfwidth: float, horizon: int) -> Figure:
    """Fig. 6(c): model transitions (a, ŝ') of rollouts of length ``horizon``, coloured by their
    error against the true dynamics on the fixed scale ``ERROR_SCALE`` (stated on the bar).

    Raises:
        ValueError: there are no transitions.
    """
    if len(data["error"]) == 0:
        raise ValueError("Fig. 6(c): no model transitions to draw")
    fig = Figure(figsize=(5, 3.4))
    ax = fig.subplots()
    low, high = ERROR_SCALE
    points = ax.scatter(
        data["action"], data["next_state"], c=data["error"], s=3, cmap="RdYlGn_r",
        vmin=low, vmax=high,
    )  # fmt: skip
    fig.colorbar(points, ax=ax, extend="max", label=f"|ŝ' − μ(a)| (fixed scale {low:g}–{high:g})")
    ax.axvspan(-halfwidth, halfwidth, color="gray", alpha=0.08)
    ax.set(
        xlabel="action a",
        ylabel="model next state ŝ'",
        xlim=(-1, 1),
        ylim=_holding(data["next_state"]),
    )
    ax.set_title(
        f"(c) error of model data: n={len(data['error'])} transitions, H={horizon}", fontsize=8
    )
    fig.tight_layout()
    return fig
