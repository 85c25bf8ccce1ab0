"""The flattening rule (report/flattening.py; docs/design.md §7.2): the slope of a known line,
a dataset is flat only when every method is, and the sentences say "early learning" otherwise."""

from __future__ import annotations

import json

import numpy as np
import pytest

from domain_pipe.report import flattening


def _run(dataset: str, group: str, seed: int, per_1000: float, noise: float = 0.0) -> dict:
    rng = np.random.default_rng(seed)
    curve = [(s, 10.0 + per_1000 * s / 1000 + noise * rng.standard_normal())
             for s in range(1000, 16001, 1000)]  # fmt: skip
    return {"dataset": dataset, "group": group, "seed": seed, "curve": curve}


def test_the_slope_of_a_line_is_its_gradient_per_1000_steps_with_no_error() -> None:
    steps = np.arange(9000, 16001, 1000)
    b, se = flattening.slope(steps, 3.0 + 0.25 * steps / 1000)
    assert b == pytest.approx(0.25) and se == pytest.approx(0.0, abs=1e-9)
    assert np.isnan(flattening.slope(steps[:2], steps[:2])[0])


def test_a_dataset_is_flat_only_when_every_method_is() -> None:
    runs = [_run("a", "DOMAIN", s, 0.1, noise=0.2) for s in range(3)]
    runs += [_run("a", "MOPO", s, 0.2) for s in range(3)]
    runs += [_run("b", "DOMAIN", s, 0.1) for s in range(3)]
    runs += [_run("b", "COMBO", s, 1.5) for s in range(3)]  # still rising
    result = flattening.measure(runs)
    assert result["datasets"]["a"]["flat"] and not result["datasets"]["b"]["flat"]
    assert result["datasets"]["b"]["groups"]["COMBO"]["slope"] == pytest.approx(1.5)
    assert result["datasets"]["b"]["step"] == 16000 and flattening.early_learning(result) == ["b"]
    text = flattening.sentence(result)
    assert text.startswith("**Early learning at 16000 steps** by docs/design.md §7.2's rule")
    assert "b not flattened at 16000 steps (steepest: COMBO +1.50" in text
    flat = flattening.sentence(flattening.measure(runs[:6]))
    assert flat.startswith("**Scored where the curves have flattened**")


def test_a_runs_curve_is_read_from_its_eval_log(tmp_path) -> None:
    log = tmp_path / "eval.jsonl"
    rows = [{"step": 1000, "normalized_score": 3.5}, {"step": 2000, "normalized_score": None}]
    log.write_text("".join(json.dumps(r) + "\n" for r in rows))

    class Ref:
        def file(self, name: str):
            return log if name == "eval_log" else None

    assert flattening.read_curve(Ref()) == [(1000, 3.5)]
