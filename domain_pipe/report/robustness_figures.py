"""Fig. 8: physics heatmaps (gravity × friction) and observation-attack curves."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from domain_pipe.report.figures import save_png_svg

ATTACK_TITLES = {"ra": "RA (random δ)", "ad": "AD (max Jeffreys divergence)"}


def plot_robustness(physics: pd.DataFrame, attacks: pd.DataFrame, stem: Path) -> list[str]:
    """``robustness_figure`` as ``stem``.png and .svg. Returns: the file names written."""
    return save_png_svg(robustness_figure(physics, attacks), stem)


def robustness_figure(physics: pd.DataFrame, attacks: pd.DataFrame) -> Figure:
    """Fig. 8: one heatmap per env of the physics cells (normalised
    score over gravity × friction, on one colour scale fixed from 0 to 100, or wider when a
    value lies outside, stated on the bar), then one panel per attack: score over ε, one line
    per env, a ±1 sample-std band over episodes where a cell ran at least 2, on the 0–100 axis.
    The title says the episodes per cell and the policies evaluated (seed, training steps).

    Args:
        physics: rows env, policy, gravity, friction, episodes, score_mean (attack none).
        attacks: rows env, policy, attack, epsilon, episodes, score_mean, score_std.
        Both may carry policy_steps and policy_seed (the robustness stage's COLUMNS).
    """
    envs = sorted(physics.env.unique()) if len(physics) else []
    kinds = [k for k in ATTACK_TITLES if len(attacks) and k in set(attacks.attack)]
    panels = len(envs) + len(kinds)
    if panels == 0:
        raise ValueError("Fig. 8 needs at least one physics or attack cell")
    cells = pd.concat([physics, attacks])
    scores = cells.score_mean.astype(float)
    low, high = min(0.0, float(scores.min())), max(100.0, float(scores.max()))
    fig = Figure(figsize=(4.2 * panels, 3.9))
    axes = np.atleast_1d(fig.subplots(1, panels))
    letter = iter("abcdefgh")
    for ax, env in zip(axes, envs):
        grid = physics[physics.env == env].pivot_table(
            index="gravity", columns="friction", values="score_mean"
        )
        image = ax.imshow(
            grid.values, origin="lower", aspect="auto", cmap="viridis", vmin=low, vmax=high
        )
        ax.set_xticks(range(len(grid.columns)), [f"{f:g}" for f in grid.columns])
        ax.set_yticks(range(len(grid.index)), [f"{g:g}" for g in grid.index])
        for (i, j), v in np.ndenumerate(grid.values):
            shade = "k" if v > low + 0.6 * (high - low) else "w"
            ax.text(j, i, f"{v:.1f}", ha="center", va="center", color=shade, fontsize=7)
        ax.set(xlabel="friction × default", ylabel="gravity × default")
        ax.set_title(f"({next(letter)}) {env}: physics", fontsize=9)
        fig.colorbar(image, ax=ax, label=f"normalised score (fixed scale {low:g}–{high:g})")
    for ax, kind in zip(axes[len(envs) :], kinds):
        banded = False
        for env, rows in attacks[attacks.attack == kind].groupby("env"):
            rows = rows.sort_values("epsilon")
            eps, mean, std = rows.epsilon.values, rows.score_mean.values, rows.score_std.values
            n = int(rows.episodes.min())
            ax.plot(eps, mean, marker="o", label=f"{env} (n={n} episodes)")
            if n >= 2:
                ax.fill_between(eps, mean - std, mean + std, alpha=0.2)
                banded = True
        ax.set(xlabel="attack scale ε (× observation std)", ylabel="normalised score")
        ax.set_ylim(low - 2, high + 2)
        ax.set_title(f"({next(letter)}) {ATTACK_TITLES[kind]}", fontsize=9)
        ax.legend(fontsize=7, title="± 1 std over episodes" if banded else None, title_fontsize=6)
    episodes = "/".join(str(int(e)) for e in sorted(set(cells.episodes)))
    fig.suptitle(
        f"normalised score of policy {_policies(cells)}; {episodes} episode(s) per cell",
        fontsize=9,
    )
    fig.tight_layout()
    return fig


def _policies(cells: pd.DataFrame) -> str:
    """``abcd1234 (seed 0, 20000 training steps)`` per policy of the cells; the budget is left
    out for cells made before eval-robustness recorded it."""
    out = []
    for key, rows in cells.groupby("policy", sort=True):
        first = rows.iloc[0]
        steps, seed = first.get("policy_steps"), first.get("policy_seed")
        known = steps is not None and pd.notna(steps)
        budget = f" (seed {int(seed)}, {int(steps)} training steps)" if known else ""
        out.append(f"{str(key)[:8]}{budget}")
    return ", ".join(out)
