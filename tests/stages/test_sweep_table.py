"""sweep-table: one row per cell from the cells' manifests (with a column for every other
parameter that differs between the cells); mean ± the sample std (ddof 1) over seeds per
parameter combination, a run two cells share counted once, no std for one seed."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from domain_pipe.stages.sweep_table import COLUMNS, cells_table, markdown, summary_table


def cell(key: str, lam: float, seed: int, score: float | None, ret: float = 1.0):
    manifest = {
        "params": {
            "seed": seed,
            "method": {"algo": "domain", "cql_lambda": lam, "rollout_length": 5},
        },
        "dataset": {"env": "hopper", "level": "medium-replay"},
        "resolved": {"omega": "kl", "omega_at": "batch"},
        "metrics": {"final_score": score, "final_return": ret, "steps": 300},
        "timing": {"wall_s": 2.5},
    }
    return SimpleNamespace(key=key, manifest=manifest)


def test_rows_and_summary():
    inputs = {
        "cell_b": cell("k2", 0.5, 1, 30.0),
        "cell_a": cell("k1", 0.5, 0, 10.0),
        "cell_c": cell("k3", 5.0, 0, 50.0),
        "cell_d": cell("k3", 5.0, 0, 50.0),  # the same run, wired twice
    }
    cells = cells_table(inputs)
    assert list(cells.columns) == COLUMNS
    assert list(cells.cell) == ["cell_a", "cell_b", "cell_c", "cell_d"]
    assert set(cells.dataset) == {"hopper-medium-replay"} and set(cells.omega_at) == {"batch"}
    summary = summary_table(cells)
    assert list(summary.cql_lambda) == [0.5, 5.0]
    assert summary["mean"].tolist() == [20.0, 50.0]
    assert summary["std"].tolist()[0] == pytest.approx(np.std([10.0, 30.0], ddof=1))
    assert np.isnan(summary["std"].tolist()[1])  # one seed: no spread
    assert summary.seeds.tolist() == [2, 1]
    text = markdown(summary, 2)
    assert "| hopper-medium-replay | domain | 0.5 | 5 | kl | batch | 20.00 ± 14.14 | 2 |" in text
    assert "| hopper-medium-replay | domain | 5.0 | 5 | kl | batch | 50.00 | 1 |" in text


def test_a_swept_field_is_a_column_and_splits_the_summary():
    """Cells that differ in a field the fixed columns do not show (a ``--grid`` field) get a
    column for it, named by its path, and are never averaged together."""
    inputs = {}
    for i, (hidden, seed, score) in enumerate([(32, 0, 1.0), (32, 1, 3.0), (64, 0, 10.0)]):
        c = cell(f"k{i}", 5.0, seed, score)
        c.manifest["params"]["method"]["disc_hidden"] = hidden
        c.manifest["params"]["method"]["sac"] = {"critic_hidden": [64, 64]}  # the same in all
        inputs[f"cell_{i}"] = c
    cells = cells_table(inputs)
    assert list(cells.columns) == [*COLUMNS[:7], "method.disc_hidden", *COLUMNS[7:]]
    assert cells["method.disc_hidden"].tolist() == [32, 32, 64]
    summary = summary_table(cells)
    assert summary["method.disc_hidden"].tolist() == [32, 64]
    assert summary["mean"].tolist() == [2.0, 10.0] and summary.seeds.tolist() == [2, 1]
    assert "| method.disc_hidden |" in markdown(summary, 2).splitlines()[0]


def test_a_cell_without_a_normalised_score_is_summarised_by_its_return():
    summary = summary_table(cells_table({"cell_a": cell("k1", 1.0, 0, None, ret=7.5)}))
    assert summary["mean"].tolist() == [7.5]
