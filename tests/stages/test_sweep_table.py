"""sweep-table: one row per cell from the cells' manifests; mean ± std (ddof 0) over seeds per
parameter combination, a run two cells share counted once."""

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
    assert summary["std"].tolist() == pytest.approx([np.std([10.0, 30.0]), 0.0])
    assert summary.seeds.tolist() == [2, 1]
    text = markdown(summary, 2)
    assert "| hopper-medium-replay | domain | 0.5 | 5 | kl | batch | 20.00 ± 10.00 | 2 |" in text


def test_a_cell_without_a_normalised_score_is_summarised_by_its_return():
    summary = summary_table(cells_table({"cell_a": cell("k1", 1.0, 0, None, ret=7.5)}))
    assert summary["mean"].tolist() == [7.5]
