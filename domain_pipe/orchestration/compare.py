"""``domain-pipe compare``: train-policy runs side by side, as ``dvc exp show`` and ``d3rlpy
plot`` show experiments: the parameters that differ between them and their final metrics, and
any metric of their ``eval.jsonl`` overlaid over training.

The runs are named by key (a unique prefix, or ``STAGE/KEY``, as ``show`` takes them), or as
the cells of a ``sweep-table`` artifact. (A ``train-policy`` that is still running rewrites its
``eval.jsonl`` in its scratch area after every evaluation and names that file when it starts.)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from domain_pipe.core.errors import UserError
from domain_pipe.orchestration.catalog import find
from domain_pipe.report.runs import SEED, Curve, differing_params, overlay_figure, param_value
from domain_pipe.store.store import ArtifactRef, Store

RUN_STAGE = "train-policy"
EVAL_LOG = "eval_log"  # the train-policy output holding the evaluation records
FINAL = ("final_score", "final_return", "steps", "evaluations")  # the metrics columns


@dataclass
class Comparison:
    """The runs and what tells them apart."""

    runs: list[ArtifactRef]
    differing: list[str]  # param paths whose value differs between the runs (seed included)

    def rows(self) -> list[dict]:
        """One row per run: key, node, dataset, each differing param, the final metrics."""
        out = []
        for ref in self.runs:
            m, params = ref.manifest, ref.manifest.get("params") or {}
            dataset = m.get("dataset") or {}
            row = {
                "key": ref.key,
                "node": m.get("node") or ref.stage,
                "dataset": "-".join(p for p in (dataset.get("env"), dataset.get("level")) if p),
            }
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


def resolve_runs(store: Store, keys: list[str], sweep: str | None) -> Comparison:
    """The train-policy runs named by ``keys`` and by the cells of the ``sweep`` table.

    Raises:
        UserError: no run named, a key that names nothing or another stage's artifact, or a
            sweep key that is no sweep-table.
    """
    refs = [find(store, key) for key in keys]
    if sweep is not None:
        table = find(store, sweep)
        if table.stage != "sweep-table":
            raise UserError(f"--sweep {sweep}: a {table.stage} artifact, not a sweep-table")
        cells = sorted((table.manifest.get("inputs") or {}).items())
        refs += [
            find(store, f"{i['stage']}/{i['key']}") for name, i in cells if name.startswith("cell_")
        ]
    if not refs:
        raise UserError("name the runs: compare KEY [KEY ...] or --sweep KEY")
    others = [f"{r.stage}/{r.key}" for r in refs if r.stage != RUN_STAGE]
    if others:
        raise UserError(f"compare takes train-policy runs; {others[0]} is not one")
    unique = list({r.key: r for r in refs}.values())
    return Comparison(unique, differing_params([r.manifest.get("params") or {} for r in unique]))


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


def plot(comparison: Comparison, metric: str, path: Path) -> list[str]:
    """``overlay_figure`` of ``metric`` for the runs, its title saying the profile(s), budget
    (steps), seeds and evaluation episodes. Returns: the variants drawn.

    Raises:
        UserError: no run logged ``metric`` (the message lists what the logs hold), or the
            path is not .png / .svg.
    """
    if path.suffix not in (".png", ".svg"):
        raise UserError(f"--out {path}: give a .png or .svg file")
    curves = [Curve(comparison.variant(r), eval_records(r)) for r in comparison.runs]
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
    title = (
        f"{metric} over training, {len(comparison.runs)} runs\n"
        f"profile {'/'.join(profiles)} · {'/'.join(map(str, steps))} steps · seeds "
        f"{','.join(map(str, seeds))} · episodes per evaluation: {'/'.join(map(str, episodes))}"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        return overlay_figure(curves, metric, title, path)
    except ValueError as e:
        raise UserError(f"--plot {metric}: {e}") from None
