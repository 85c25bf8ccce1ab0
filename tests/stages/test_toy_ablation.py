"""toy-ablation's statistics: per-variant summaries, bootstrap intervals and the verdicts."""

from __future__ import annotations

import pandas as pd
import pytest

from domain_pipe.stages.toy_ablation import ToyAblationParams, comparisons, markdown, summarise


def _rows(variant: str, algo: str, q: list[float], selective: list[float], **extra) -> list[dict]:
    return [
        {
            "variant": variant,
            "seed": i,
            "algo": algo,
            "omega": extra.get("omega", "kl" if algo == "domain" else "uniform"),
            "omega_at": "state",
            "penalty_states": extra.get("penalty_states", "model"),
            "next_actions": extra.get("next_actions", 0),
            "cql_lambda": 5.0,
            "backup": extra.get("backup", "entropy"),
            "disc_normalize": False,
            "q_accurate": qa,
            "q_inaccurate": qa - s,
            "selective": s,
            "q_in_support": qa,
            "argmax_a": extra.get("argmax", 0.0),
            "argmax_inside": abs(extra.get("argmax", 0.0)) < 0.35,
        }
        for i, (qa, s) in enumerate(zip(q, selective))
    ]


def test_summary_uses_ddof_1_and_claims_against_the_same_backup_baseline() -> None:
    """The baseline is COMBO's penalty on DOMAIN's engine (ω uniform at state, model states,
    no π(·|s′) actions) with the same backup; published COMBO is a variant measured against it."""
    uniform = {"omega": "uniform"}
    rows = pd.DataFrame(
        _rows("uniform-state", "domain", [1.0, 1.2, 0.8], [0.1, 0.0, 0.2], **uniform)
        + _rows(
            "uniform-state-det",
            "domain",
            [5.0, 5.0, 5.0],
            [0.0, 0.0, 0.0],
            backup="deterministic",
            **uniform,
        )
        + _rows("domain-a", "domain", [3.0, 3.1, 2.9], [0.1, 0.1, 0.1])  # above, same selectivity
        + _rows("domain-b", "domain", [0.1, 0.2, 0.0], [1.0, 1.1, 0.9], argmax=0.6)
        + _rows("domain-det", "domain", [1.0, 9.0, 1.0], [0.0, 0.0, 0.0], backup="deterministic")
        + _rows(
            "combo",
            "combo",
            [8.0, 8.1, 7.9],
            [0.0, 0.0, 0.0],
            backup="deterministic",
            penalty_states="mix",
            next_actions=10,
        )
    )
    summary, claims = summarise(rows, ToyAblationParams())
    baseline = summary.set_index("variant").loc["uniform-state"]
    assert baseline["q_accurate_mean"] == pytest.approx(1.0)
    assert baseline["q_accurate_std"] == pytest.approx(0.2)  # ddof = 1 (ddof 0 gives 0.163)
    assert set(claims) == {"domain-a", "domain-b", "domain-det", "combo"}
    assert claims["domain-a"]["baseline"] == "uniform-state"
    assert claims["domain-a"]["q_accurate"]["verdict"] == "holds"
    assert claims["domain-a"]["selective"]["verdict"] == "inconclusive"
    assert claims["domain-b"]["q_accurate"]["verdict"] == "does not hold"
    assert claims["domain-b"]["selective"]["verdict"] == "holds"
    assert claims["domain-b"]["argmax_a"]["verdict"] == "does not hold"
    assert claims["domain-det"]["baseline"] == "uniform-state-det"
    assert claims["domain-det"]["q_accurate"]["verdict"] == "inconclusive"  # one wild seed
    assert claims["combo"]["baseline"] == "uniform-state-det"  # published COMBO: det backup
    assert claims["combo"]["q_accurate"]["verdict"] == "holds"
    text = markdown(
        summary,
        claims,
        {
            "error_inside": 0.01,
            "error_outside": 0.05,
            "verdict": "holds",
            "accurate_actions_in_support": 0.8,
        },
    )
    assert "| domain-a | 3 | 3.00 ± 0.10 |" in text and "holds (+2.00" in text
    # Welch's t interval at the stated level; how many comparisons the verdicts rest on
    found = claims["domain-a"]["q_accurate"]
    assert found["level"] == 0.95 and found["interval"][0] < 2.0 < found["interval"][1]
    assert comparisons(claims) == 8
    assert "Welch's t interval" in text and "8 comparisons" in text
