"""Tables 5 and 44: DOMAIN over λ × H and the λ and H analyses, ours / the paper's, from the
sweep-table artifacts' cells."""

from __future__ import annotations

import numpy as np
import pandas as pd

from domain_pipe.report import paper_numbers as paper
from domain_pipe.report.section import ReportContext, Section, artifact_list
from domain_pipe.report.tables import Table, fmt, rounded, to_markdown


# -- Tables 5 and 44 ------------------------------------------------------------------------
def sweep_cells(ctx: ReportContext, target: str) -> pd.DataFrame:
    """The cells.csv of the target's sweep-table artifact (empty when it is missing)."""
    tables = [r for r in ctx.found.get(target, {}).values() if r.stage == "sweep-table"]
    if not tables:
        return pd.DataFrame(
            columns=["dataset", "cql_lambda", "rollout_length", "final_score", "key"]
        )
    return pd.read_csv(tables[0].file("cells_csv")).drop_duplicates("key")


def _mean_score(cells: pd.DataFrame, dataset: str, lam: float, h: int) -> float | None:
    """The rounded mean final score of the dataset's (λ, H) cell, or None without runs."""
    sel = cells[cells.dataset == dataset]
    sel = sel[np.isclose(sel.cql_lambda.astype(float), lam)]
    scores = sel[sel.rollout_length.astype(int) == h].final_score.dropna().to_numpy(float)
    return rounded(scores.mean()) if len(scores) else None


def table5_section(ctx: ReportContext) -> Section:
    """DOMAIN's score over λ × H per dataset, ours / the paper's."""
    cells = sweep_cells(ctx, "table5")
    numbers: dict = {"ours": {}, "paper": {}}
    rows = []
    for d in paper.DATASETS:
        row: list = [d]
        for lam, h in paper.TABLE5_CELLS:
            mean, published = _mean_score(cells, d, lam, h), paper.TABLE5[d][(lam, h)]
            numbers["ours"].setdefault(d, {})[f"{lam:g},{h}"] = mean
            numbers["paper"].setdefault(d, {})[f"{lam:g},{h}"] = published
            row.append(f"{fmt(mean)} / {fmt(published, 2)}")
        rows.append(row)
    header = ["dataset", *(f"λ={lam:g} H={h}" for lam, h in paper.TABLE5_CELLS)]
    note = "Each cell: ours (mean over seeds) / the paper's (printed with two decimals)."
    table = Table("table5", header, rows, [note], title="Table 5: λ × H")
    md = (
        to_markdown(table)
        + "\n"
        + ctx.missing_note("table5")
        + artifact_list(ctx.found.get("table5", {}).values())
    )
    keys = sorted(cells.key) if len(cells) else []
    return Section(table.title, md, [table], numbers, {"keys": keys}, built=bool(len(cells)))


def table44_section(ctx: ReportContext) -> Section:
    """λ at the dataset's H and H at the dataset's λ, ours / the paper's."""
    cells = sweep_cells(ctx, "table44")
    numbers: dict = {"ours_lambda": {}, "ours_horizon": {}, "paper_lambda": {}, "paper_horizon": {}}
    rows = [_table44_row(cells, d, numbers) for d in paper.DATASETS]
    header = [
        "dataset",
        "H",
        *(f"λ={x:g}" for x in paper.TABLE44_LAMBDAS),
        "λ",
        *(f"H={h}" for h in paper.TABLE44_HORIZONS),
    ]
    note = "Each cell: ours (mean over seeds) / the paper's."
    table = Table("table44", header, rows, [note], title="Table 44: λ and H analyses")
    md = (
        "λ at the dataset's H, and H at the dataset's λ (paper §5.1).\n\n"
        + to_markdown(table)
        + "\n"
        + ctx.missing_note("table44")
        + artifact_list(ctx.found.get("table44", {}).values())
    )
    return Section(table.title, md, [table], numbers, built=bool(len(cells)))


def _table44_row(cells: pd.DataFrame, d: str, numbers: dict) -> list:
    """The dataset's row: its H, "ours / paper" over λ, its λ, "ours / paper" over H; fills
    ``numbers`` (ours_lambda, paper_lambda, ours_horizon, paper_horizon) on the way."""
    h_fixed, by_lam = paper.TABLE44_LAMBDA[d]
    lam_fixed, by_h = paper.TABLE44_HORIZON[d]
    row: list = [d, h_fixed]
    for lam in paper.TABLE44_LAMBDAS:
        mean = _mean_score(cells, d, lam, h_fixed)
        numbers["ours_lambda"].setdefault(d, {})[f"{lam:g}"] = mean
        numbers["paper_lambda"].setdefault(d, {})[f"{lam:g}"] = by_lam[lam]
        row.append(f"{fmt(mean)} / {fmt(by_lam[lam])}")
    row.append(f"{lam_fixed:g}")
    for h in paper.TABLE44_HORIZONS:
        mean = _mean_score(cells, d, lam_fixed, h)
        numbers["ours_horizon"].setdefault(d, {})[str(h)] = mean
        numbers["paper_horizon"].setdefault(d, {})[str(h)] = by_h[h]
        row.append(f"{fmt(mean)} / {fmt(by_h[h])}")
    return row
