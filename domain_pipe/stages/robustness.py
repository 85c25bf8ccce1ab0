"""Stage ``robustness``: Fig. 8's tables and figure from its ``eval-robustness`` cells.

Inputs ``cell_*``: eval-robustness artifacts (any envs and policies). Cells without an attack
form the physics table (env × gravity × friction); cells with one form the attack table
(env × attack × ε). Written as ``physics.csv``, ``attacks.csv``, ``robustness.md`` and
``fig8.png`` / ``fig8.svg``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from domain_pipe.store.stage import RunContext, StageResult, StageSpec
from domain_pipe.store.store import ArtifactRef

if TYPE_CHECKING:  # pandas: imported where a table is built
    import pandas as pd

COLUMNS = [
    "env",
    "policy",
    "gravity",
    "friction",
    "attack",
    "epsilon",
    "episodes",
    "score_mean",
    "score_std",
    "return_mean",
    "return_std",
    "policy_steps",
    "policy_seed",
    "key",
]


@dataclass(frozen=True)
class RobustnessParams:
    decimals: int = 1  # digits of the scores in robustness.md (the CSVs keep all)


def cells_table(inputs: dict[str, ArtifactRef]) -> pd.DataFrame:
    """One row per cell (columns: COLUMNS), from each cell's params and metrics."""
    import pandas as pd

    rows = []
    for _, ref in sorted(inputs.items()):
        params, metrics = ref.manifest["params"], ref.manifest["metrics"]
        rows.append(
            {
                **{k: params[k] for k in ("gravity", "friction", "attack", "epsilon")},
                **{
                    k: metrics[k]
                    for k in (
                        "env",
                        "episodes",
                        "score_mean",
                        "score_std",
                        "return_mean",
                        "return_std",
                    )
                },
                # the evaluated policy's budget and seed (absent from cells made before them)
                "policy_steps": metrics.get("policy_steps"),
                "policy_seed": metrics.get("policy_seed"),
                "policy": ref.manifest["inputs"]["policy"]["key"],
                "key": ref.key,
            }
        )
    return pd.DataFrame(rows, columns=COLUMNS).drop_duplicates("key")


def markdown(physics: pd.DataFrame, attacks: pd.DataFrame, decimals: int) -> str:
    """robustness.md: a gravity × friction table per env, then score over ε per attack (± the
    sample std over episodes; a cell of one episode says n=1)."""
    import pandas as pd

    out = []
    for env, rows in physics.groupby("env"):
        grid = rows.pivot_table(index="gravity", columns="friction", values="score_mean")
        out.append(f"### {env}: normalised score, gravity (rows) × friction (columns)\n")
        out.append("| gravity \\ friction | " + " | ".join(f"{f:g}" for f in grid.columns) + " |")
        out.append("|---" * (len(grid.columns) + 1) + "|")
        for g, values in grid.iterrows():
            out.append(f"| {g:g} | " + " | ".join(f"{v:.{decimals}f}" for v in values) + " |")
        out.append("")
    for (env, kind), rows in attacks.groupby(["env", "attack"]):
        rows = rows.sort_values("epsilon")
        out.append(
            f"### {env}, {kind.upper()} attack: normalised score (± sample std over episodes)\n"
        )
        out.append("| ε | " + " | ".join(f"{e:g}" for e in rows.epsilon) + " |")
        out.append("|---" * (len(rows) + 1) + "|")
        cells = [
            f"{m:.{decimals}f} ± {s:.{decimals}f}" if pd.notna(s) else f"{m:.{decimals}f} (n=1)"
            for m, s in zip(rows.score_mean, rows.score_std)
        ]
        out.append("| score | " + " | ".join(cells) + " |\n")
    return "\n".join(out) + "\n"


def run(ctx: RunContext) -> StageResult:
    from domain_pipe.report.robustness_figures import plot_robustness

    cells = cells_table(ctx.inputs)
    physics = cells[cells.attack == "none"]
    attacks = cells[cells.attack != "none"]
    physics.to_csv(ctx.out_dir / "physics.csv", index=False)
    attacks.to_csv(ctx.out_dir / "attacks.csv", index=False)
    (ctx.out_dir / "robustness.md").write_text(markdown(physics, attacks, ctx.params.decimals))
    figures = plot_robustness(physics, attacks, ctx.out_dir / "fig8")
    ctx.log(f"robustness: {len(physics)} physics and {len(attacks)} attack cells")
    return StageResult(
        outputs={
            "physics": "physics.csv",
            "attacks": "attacks.csv",
            "table": "robustness.md",
            **{f"figure_{name.rsplit('.', 1)[1]}": name for name in figures},
        },
        metrics={"physics_cells": len(physics), "attack_cells": len(attacks)},
    )


STAGE = StageSpec(
    name="robustness",
    params_type=RobustnessParams,
    inputs=("cell_*",),
    run=run,
    module=__name__,
)
