"""Stage ``sweep-table``: the tidy table of a sweep, one row per train-policy cell.

Inputs ``cell_*``: finished train-policy artifacts (a grid's cells, from ``domain-pipe sweep``
or a named grid of stages.yaml). Each row holds the cell's parameters (dataset, algo, λ, H, ω,
seed), its final score and return (the mean of its last evaluations, never the best), its
steps, the wall time of its last build segment and its key. Written as ``cells.csv`` and
``cells.parquet``, with ``summary.csv`` / ``summary.md``: mean ± std (ddof 0) over the seeds of
each parameter combination (a run that two cells share, e.g. Table 44's λ and H analyses at
the dataset's own λ and H, counts once).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from domain_pipe.store.stage import RunContext, StageResult, StageSpec
from domain_pipe.store.store import ArtifactRef

if TYPE_CHECKING:  # pandas: imported where a table is built
    import pandas as pd

PARAMS = ["dataset", "algo", "cql_lambda", "rollout_length", "omega", "omega_at"]
COLUMNS = [
    "cell",
    *PARAMS,
    "seed",
    "final_score",
    "final_return",
    "steps",
    "wall_s",
    "key",
]


@dataclass(frozen=True)
class SweepTableParams:
    decimals: int = 2  # digits of the scores in summary.md (the CSV and Parquet keep all)


def cell_row(name: str, ref: ArtifactRef) -> dict:
    """One cell's row: its parameters, as planned, and its result, from its manifest."""
    manifest = ref.manifest
    method = manifest["params"]["method"]
    dataset = manifest.get("dataset") or {}
    label = "-".join(p for p in (dataset.get("env"), dataset.get("level")) if p)
    metrics = manifest.get("metrics", {})
    resolved = manifest.get("resolved", {})  # ω and where it weighs, defaults resolved
    return {
        "cell": name,
        "dataset": label or dataset.get("source"),
        "algo": method["algo"],
        "cql_lambda": method["cql_lambda"],
        "rollout_length": method["rollout_length"],
        "omega": resolved.get("omega"),
        "omega_at": resolved.get("omega_at"),
        "seed": manifest["params"]["seed"],
        "final_score": metrics.get("final_score"),
        "final_return": metrics.get("final_return"),
        "steps": metrics.get("steps"),
        "wall_s": manifest.get("timing", {}).get("wall_s"),
        "key": ref.key,
    }


def cells_table(inputs: dict[str, ArtifactRef]) -> pd.DataFrame:
    """One row per ``cell_*`` input, in input-name order (columns: COLUMNS)."""
    import pandas as pd

    rows = [cell_row(name, ref) for name, ref in sorted(inputs.items())]
    return pd.DataFrame(rows, columns=COLUMNS)


def summary_table(cells: pd.DataFrame) -> pd.DataFrame:
    """Mean, std (ddof 0) and count over seeds of each parameter combination (score, else
    return where a cell has no normalised score); a run two cells share counts once."""
    cells = cells.drop_duplicates("key")
    value = cells["final_score"].where(cells["final_score"].notna(), cells["final_return"])
    frame = cells[PARAMS].fillna("-").assign(value=value.astype(float))
    grouped = frame.groupby(PARAMS, sort=False)["value"]
    out = grouped.agg(mean="mean", std=lambda v: v.std(ddof=0), seeds="count").reset_index()
    return out


def markdown(summary: pd.DataFrame, decimals: int) -> str:
    """summary.md: one row per parameter combination, mean ± std over seeds."""
    from domain_pipe.report.tables import Table, to_markdown

    header = ["dataset", "algo", "λ", "H", "ω", "ω at", "score (mean ± std)", "seeds"]
    rows = [
        [
            str(row.dataset),
            str(row.algo),
            str(row.cql_lambda),
            str(row.rollout_length),
            str(row.omega),
            str(row.omega_at),
            f"{row.mean:.{decimals}f} ± {row.std:.{decimals}f}",
            int(row.seeds),
        ]
        for row in summary.itertuples(index=False)
    ]
    return to_markdown(Table("sweep-summary", header, rows)) + "\n"


def run(ctx: RunContext) -> StageResult:
    cells = cells_table(ctx.inputs)
    summary = summary_table(cells)
    cells.to_csv(ctx.out_dir / "cells.csv", index=False)
    cells.to_parquet(ctx.out_dir / "cells.parquet", index=False)
    summary.to_csv(ctx.out_dir / "summary.csv", index=False)
    (ctx.out_dir / "summary.md").write_text(markdown(summary, ctx.params.decimals))
    ctx.log(f"sweep-table: {len(cells)} cells, {len(summary)} parameter combinations")
    return StageResult(
        outputs={
            "cells_csv": "cells.csv",
            "cells_parquet": "cells.parquet",
            "summary_csv": "summary.csv",
            "summary": "summary.md",
        },
        metrics={"cells": len(cells), "combinations": len(summary)},
    )


STAGE = StageSpec(
    name="sweep-table",
    params_type=SweepTableParams,
    inputs=("cell_*",),
    run=run,
    module=__name__,
)
