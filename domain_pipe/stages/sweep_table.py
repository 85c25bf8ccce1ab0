"""Stage ``sweep-table``: the tidy table of a sweep, one row per train-policy cell.

Inputs ``cell_*``: finished train-policy artifacts (a grid's cells, from ``domain-pipe sweep``
or a named grid of stages.yaml). Each row holds the cell's parameters (dataset, algo, λ, H, ω,
seed, then every other parameter that differs between the cells, e.g. a ``--grid`` field, as
a column named by its dotted path), its final score and return (the mean of its last
evaluations, never the best), its steps, the wall time of its last build segment and its key.
Written as ``cells.csv`` and ``cells.parquet``, with ``summary.csv`` / ``summary.md``: mean ±
the sample std (ddof 1; none for one seed) over the seeds of each parameter combination (a run
that two cells share, e.g. Table 44's λ and H analyses at the dataset's own λ and H, counts
once).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from domain_pipe.report.runs import differing_params, param_value
from domain_pipe.store.stage import RunContext, StageResult, StageSpec
from domain_pipe.store.store import ArtifactRef

if TYPE_CHECKING:  # pandas: imported where a table is built
    import pandas as pd

PARAMS = ["dataset", "algo", "cql_lambda", "rollout_length", "omega", "omega_at"]
# the params paths PARAMS and the seed come from (never an extra column)
NAMED = {"seed", "method.algo", "method.cql_lambda", "method.rollout_length", "method.omega",
         "method.omega_at"}  # fmt: skip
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
    """One row per ``cell_*`` input, in input-name order (columns: COLUMNS, with every
    ``differing_params`` path after ``omega_at``)."""
    import pandas as pd

    named = sorted(inputs.items())
    params = [ref.manifest["params"] for _, ref in named]
    extra = differing_params(params, skip=NAMED)
    rows = [
        {**cell_row(name, ref), **{path: param_value(p, path) for path in extra}}
        for (name, ref), p in zip(named, params, strict=True)
    ]
    at = COLUMNS.index("omega_at") + 1
    return pd.DataFrame(rows, columns=[*COLUMNS[:at], *extra, *COLUMNS[at:]])


def summary_table(cells: pd.DataFrame) -> pd.DataFrame:
    """Mean, the sample std (ddof 1; NaN for one seed) and count over seeds of each parameter
    combination (PARAMS and any differing param; the score, else the return where a cell has
    no normalised score); a run two cells share counts once."""
    cells = cells.drop_duplicates("key")
    groups = [*PARAMS, *(c for c in cells.columns if c not in COLUMNS)]  # + differing params
    value = cells["final_score"].where(cells["final_score"].notna(), cells["final_return"])
    frame = cells[groups].astype(object)
    frame = frame.where(frame.notna(), "-").assign(value=value.astype(float))  # "-": no ω
    grouped = frame.groupby(groups, sort=False)["value"]
    return grouped.agg(mean="mean", std=lambda v: v.std(ddof=1), seeds="count").reset_index()


def markdown(summary: pd.DataFrame, decimals: int) -> str:
    """summary.md: one row per parameter combination, mean ± the sample std over its seeds
    (the mean alone where there is one seed)."""
    from domain_pipe.report.tables import Table, to_markdown

    extra = [c for c in summary.columns if c not in (*PARAMS, "mean", "std", "seeds")]
    header = ["dataset", "algo", "λ", "H", "ω", "ω at", *extra, "score (mean ± std)", "seeds"]
    rows = []
    for row in summary.to_dict("records"):
        spread = "" if row["seeds"] < 2 else f" ± {row['std']:.{decimals}f}"  # n = 1: no std
        rows.append(
            [
                *(str(row[c]) for c in (*PARAMS, *extra)),
                f"{row['mean']:.{decimals}f}{spread}",
                int(row["seeds"]),
            ]
        )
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
