"""``domain-pipe compare``: train-policy runs side by side, as ``dvc exp show`` and ``d3rlpy
plot`` show experiments: the parameters that differ between them and their final metrics, and
any metric of their ``eval.jsonl`` overlaid over training.

The runs are named by key (a unique prefix, or ``STAGE/KEY``, as ``show`` takes them), or as
the cells of a ``sweep-table`` artifact. (A ``train-policy`` that is still running rewrites its
``eval.jsonl`` in its scratch area after every evaluation and names that file when it starts.)
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from domain_pipe.core.errors import UserError
from domain_pipe.orchestration.catalog import dataset_label, find, short_value
from domain_pipe.report.runs import (
    SEED,
    Curve,
    as_number,
    differing_params,
    overlay_figure,
    param_value,
)
from domain_pipe.store.store import ArtifactRef, Store

RUN_STAGE = "train-policy"
TABLE_STAGE = "sweep-table"
EVAL_LOG = "eval_log"  # the train-policy output holding the evaluation records
# the metrics columns: the final score and return, the budget, and where the penalty went
FINAL = (
    "final_score",
    "final_return",
    "steps",
    "evaluations",
    "penalty_states_effective",
    "g_floor_share",
)


@dataclass
class Comparison:
    """The runs and what tells them apart."""

    runs: list[ArtifactRef]
    differing: list[str]  # param paths whose value differs between the runs (seed included)
    tables: list[ArtifactRef] = field(default_factory=list)  # the sweep tables named

    def rows(self) -> list[dict]:
        """One row per run: key, node, dataset, each differing param, the final metrics."""
        out = []
        for ref in self.runs:
            m, params = ref.manifest, ref.manifest.get("params") or {}
            row = {"key": ref.key, "node": m.get("node") or ref.stage, "dataset": dataset_label(m)}
            row.update({path: param_value(params, path) for path in self.differing})
            row.update({name: (m.get("metrics") or {}).get(name) for name in FINAL})
            out.append(row)
        return out

    def variant(self, ref: ArtifactRef) -> str:
        """What a run's differing params other than the seed say (``omega_at=state``), or
        "all" when only seeds differ."""
        params = ref.manifest.get("params") or {}
        named = [
            f"{path.rsplit('.', 1)[-1]}={param_value(params, path)}"
            for path in self.differing
            if path != SEED
        ]
        return " ".join(named) or "all"


def resolve_runs(store: Store, keys: list[str], sweep: str | None = None) -> Comparison:
    """The train-policy runs named by ``keys`` (a sweep-table's key names its cells) and by
    the cells of the ``sweep`` table.

    Raises:
        UserError: no run named, a key that names nothing or another stage's artifact, or a
            sweep key that is no sweep-table.
    """
    refs = [find(store, key) for key in keys]
    if sweep is not None:
        table = find(store, sweep)
        if table.stage != TABLE_STAGE:
            raise UserError(f"--sweep {sweep}: a {table.stage} artifact, not a sweep-table")
        refs.append(table)
    runs = [
        cell
        for ref in refs
        for cell in (sweep_cells(store, ref) if ref.stage == TABLE_STAGE else [ref])
    ]
    if not runs:
        raise UserError("name the runs: compare KEY [KEY ...] or --sweep KEY")
    others = [f"{r.stage}/{r.key}" for r in runs if r.stage != RUN_STAGE]
    if others:
        raise UserError(f"takes train-policy runs and sweep tables; {others[0]} is neither")
    unique = list({r.key: r for r in runs}.values())
    tables = [r for r in refs if r.stage == TABLE_STAGE]
    params = [r.manifest.get("params") or {} for r in unique]
    return Comparison(unique, differing_params(params), list({t.key: t for t in tables}.values()))


def sweep_cells(store: Store, table: ArtifactRef) -> list[ArtifactRef]:
    """The train-policy cells a sweep-table was made from, in cell order."""
    cells = sorted((table.manifest.get("inputs") or {}).items())
    return [
        find(store, f"{i['stage']}/{i['key']}") for name, i in cells if name.startswith("cell_")
    ]


def user_runs(store: Store) -> list[str]:
    """``STAGE/KEY`` of every train-policy run and sweep table a user's command made
    (``report --all-runs``), oldest first."""
    made = store.user_commands()
    refs = [r for r in store.artifacts() if r.key in made and r.stage in (RUN_STAGE, TABLE_STAGE)]
    refs.sort(key=lambda r: (r.manifest.get("timing") or {}).get("finished") or 0.0)
    return [f"{r.stage}/{r.key}" for r in refs]


def sort_rows(rows: list[dict], column: str | None) -> list[dict]:
    """Rows by ``column`` (numbers high first, then text; None last); None keeps the order.

    Raises:
        UserError: no such column.
    """
    if column is None:
        return rows
    if rows and column not in rows[0]:
        raise UserError(f"--sort {column}: no such column (columns: {', '.join(rows[0])})")
    numbers = [r for r in rows if isinstance(r.get(column), (int, float))]
    rest = [r for r in rows if not isinstance(r.get(column), (int, float))]
    numbers.sort(key=lambda r: -r[column])
    return numbers + sorted(rest, key=lambda r: str(r.get(column)))


def eval_records(ref: ArtifactRef) -> list[dict]:
    """A run's evaluation records (``eval.jsonl``)."""
    path = ref.file(EVAL_LOG)
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def curves_of(comparison: Comparison) -> list[Curve]:
    """Each run's evaluation records, named by its variant (read once per run)."""
    return [Curve(comparison.variant(r), eval_records(r)) for r in comparison.runs]


def plot(
    comparison: Comparison, metric: str, path: Path, curves: list[Curve] | None = None
) -> list[str]:
    """``overlay_figure`` of ``metric`` for the runs, its title saying the dataset(s),
    profile(s), budget (steps), seeds and evaluation episodes. Returns: the variants drawn.

    Args:
        curves: the runs' ``curves_of`` when the caller has read them already.
    Raises:
        UserError: no run logged ``metric`` (the message lists what the logs hold), or the
            path is not .png / .svg.
    """
    if path.suffix not in (".png", ".svg"):
        raise UserError(f"--out {path}: give a .png or .svg file")
    curves = curves if curves is not None else curves_of(comparison)
    known = sorted({k for c in curves for r in c.records for k in r} - {"step", "returns"})
    if metric not in known:
        raise UserError(
            f"--plot {metric}: no run logged it (their eval.jsonl has: {', '.join(known)})"
        )
    methods = [(r.manifest.get("params") or {}).get("method") or {} for r in comparison.runs]
    profiles = sorted({str(r.manifest.get("profile")) for r in comparison.runs})
    steps = sorted({m.get("total_steps") for m in methods}, key=str)
    episodes = sorted({m.get("eval_episodes") for m in methods}, key=str)
    seeds = sorted({(r.manifest.get("params") or {}).get(SEED) for r in comparison.runs}, key=str)
    datasets = sorted({dataset_label(r.manifest) or "?" for r in comparison.runs})
    title = (
        f"{metric} over training on {', '.join(datasets)}, {len(comparison.runs)} runs\n"
        f"profile {'/'.join(profiles)} · {'/'.join(map(str, steps))} steps · seeds "
        f"{','.join(map(str, seeds))} · episodes per evaluation: {'/'.join(map(str, episodes))}"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        return overlay_figure(curves, metric, title, path)
    except ValueError as e:
        raise UserError(f"--plot {metric}: {e}") from None


def runs_report(comparison: Comparison, out: Path) -> list[str]:
    """A report of a user's own runs in ``out``: ``runs.md`` / ``runs.csv`` (each run's
    differing params and final metrics), one overlay figure per dataset of the score (the
    return where no run has one) over training, and each sweep table's ``summary.md``.

    Returns: the files written, relative to ``out``.
    """
    import pandas as pd

    from domain_pipe.report.tables import Table, to_markdown

    out.mkdir(parents=True, exist_ok=True)
    rows = comparison.rows()
    pd.DataFrame(rows).to_csv(out / "runs.csv", index=False)
    header = list(rows[0])
    table = Table("runs", header, [[short_value(r[c]) for c in header] for r in rows])
    written = ["runs.csv", "runs.md"]
    (out / "runs.md").write_text(to_markdown(table) + "\n")
    by_dataset: dict[str, list[ArtifactRef]] = {}
    for ref, row in zip(comparison.runs, rows, strict=True):
        by_dataset.setdefault(row["dataset"] or "dataset", []).append(ref)
    for dataset, refs in by_dataset.items():
        part = Comparison(refs, comparison.differing)
        curves = curves_of(part)
        records = [r for curve in curves for r in curve.records]
        logged = {m for m in ("normalized_score", "return_mean")
                  if any(as_number(r.get(m)) is not None for r in records)}  # fmt: skip
        if not logged:
            continue  # no evaluation ran (a budget below eval_every)
        name = f"curves-{dataset}.png"
        plot(part, "normalized_score" if "normalized_score" in logged else "return_mean",
             out / name, curves)  # fmt: skip
        written.append(name)
    for ref in comparison.tables:
        name = f"sweep-{ref.key[:8]}.md"
        (out / name).write_text(ref.file("summary").read_text())
        written.append(name)
    index = [
        "# Runs",
        "",
        f"{len(comparison.runs)} train-policy runs; what differs between "
        f"them: {', '.join(comparison.differing) or 'nothing'}.",
        "",
    ]
    index += [f"- [{name}]({name})" for name in written]
    (out / "README.md").write_text("\n".join(index) + "\n")
    return ["README.md", *written]
