"""Fig. 8: physics heatmaps (gravity × friction) and observation-attack curves."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from domain_pipe.report.figures import save_png_svg

ATTACK_TITLES = {"ra": "RA (random δ)", "ad": "AD (max Jeffreys divergence)"}


def plot_robustness(physics: pd.DataFrame, attacks: pd.DataFrame, stem: Path) -> list[str]:
    """Fig. 8 as ``stem``.png and .svg: one heatmap per env of the physics cells (normalised
    score over gravity × friction), then one panel per attack: score over ε, one line per env,
    shaded ± std over episodes.

    Args:
        physics: rows env, gravity, friction, score_mean (attack none).
        attacks: rows env, attack, epsilon, score_mean, score_std.
    Returns: the file names written.
    """
    envs = sorted(physics.env.unique()) if len(physics) else []
    kinds = [k for k in ATTACK_TITLES if len(attacks) and k in set(attacks.attack)]
    panels = len(envs) + len(kinds)
    if panels == 0:
        raise ValueError("Fig. 8 needs at least one physics or attack cell")
    fig = Figure(figsize=(4.2 * panels, 3.6))
    axes = np.atleast_1d(fig.subplots(1, panels))
    letter = iter("abcdefgh")
    for ax, env in zip(axes, envs):
        grid = physics[physics.env == env].pivot_table(
            index="gravity", columns="friction", values="score_mean"
        )
        image = ax.imshow(grid.values, origin="lower", aspect="auto", cmap="viridis")
        ax.set_xticks(range(len(grid.columns)), [f"{f:g}" for f in grid.columns])
        ax.set_yticks(range(len(grid.index)), [f"{g:g}" for g in grid.index])
        for (i, j), v in np.ndenumerate(grid.values):
            ax.text(j, i, f"{v:.1f}", ha="center", va="center", color="w", fontsize=7)
        ax.set(xlabel="friction × default", ylabel="gravity × default")
        ax.set_title(f"({next(letter)}) {env}: physics", fontsize=9)
        fig.colorbar(image, ax=ax, label="normalised score")
    for ax, kind in zip(axes[len(envs) :], kinds):
        for env, rows in attacks[attacks.attack == kind].groupby("env"):
            rows = rows.sort_values("epsilon")
            eps, mean, std = rows.epsilon.values, rows.score_mean.values, rows.score_std.values
            ax.plot(eps, mean, marker="o", label=env)
            ax.fill_between(eps, mean - std, mean + std, alpha=0.2)
        ax.set(xlabel="attack scale ε (× observation std)", ylabel="normalised score")
        ax.set_title(f"({next(letter)}) {ATTACK_TITLES[kind]}", fontsize=9)
        ax.legend(fontsize=7, title="± std over episodes", title_fontsize=6)
    fig.tight_layout()
    return save_png_svg(fig, stem)
