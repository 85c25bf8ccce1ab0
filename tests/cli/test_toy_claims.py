"""The toy's claim lines (`repro toy`, `cli/show.py: toy_claims`), from fake manifests: first
DOMAIN against ω uniform on the same engine (toy-ablation's claim, 5 seeds a side, Welch's
interval), then DOMAIN against COMBO as published (toy-q-analysis, 3 seeds, means only) with what
differs between them, then the model-error claim; a clear line where the first is not built.
And the graph's node toy-omega: the full ablation's runs and params, so the same numbers."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from domain_pipe.cli.show import DEFAULT_VARIANT, NOT_BUILT, toy_claims
from domain_pipe.stages.toy_ablation import ToyAblationParams, summarise

# known seed values: Welch's 95 % interval of the difference computed by hand (scipy's t at the
# Welch-Satterthwaite dof): Q accurate +3.00 [+2.03, +3.97], selective +0.85 [+0.57, +1.13]
DOMAIN_Q = [19.0, 18.0, 20.0, 19.5, 18.5]
UNIFORM_Q = [16.0, 16.5, 15.5, 16.2, 15.8]
DOMAIN_SEL = [1.5, 1.9, 1.7, 2.1, 1.8]
UNIFORM_SEL = [0.95, 1.0, 0.9, 0.97, 0.93]
CONFIG = {
    "algo": "domain",
    "omega_at": "state",
    "penalty_states": "model",
    "next_actions": 0,
    "cql_lambda": 5.0,
    "backup": "entropy",
    "disc_normalize": False,
}


def _outcome(stage: str, metrics: dict, inputs: dict | None = None, node: str = "n"):
    manifest = {"metrics": metrics, "inputs": inputs or {}}
    return SimpleNamespace(
        node=node, cached=False, ref=SimpleNamespace(stage=stage, manifest=manifest)
    )


def _rows(variant: str, q: list, sel: list, **config) -> list[dict]:
    return [
        {
            "variant": variant,
            "seed": seed,
            **{**CONFIG, **config},
            "q_accurate": qa,
            "selective": s,
            "q_in_support": qa,
            "argmax_a": 0.0,
            "argmax_inside": True,
        }
        for seed, (qa, s) in enumerate(zip(q, sel, strict=True))
    ]


def _ablation(extra: list[dict] = (), domain_seeds: int = 5, node: str = "toy-omega"):
    """A toy-ablation outcome whose claims the stage's own ``summarise`` made of known values."""
    rows = _rows(
        DEFAULT_VARIANT,
        DOMAIN_Q[:domain_seeds],
        DOMAIN_SEL[:domain_seeds],
        omega="kl",
        omega_at="batch",
    )
    rows += _rows("uniform-state", UNIFORM_Q, UNIFORM_SEL, omega="uniform") + list(extra)
    _, claims = summarise(pd.DataFrame(rows), ToyAblationParams())
    model = {"verdict": "holds", "error_inside": 0.0135, "error_outside": 0.0254}
    inputs = {"dataset": {}, "model": {}}
    inputs.update({f"run_{r['variant']}-s{r['seed']}": {} for r in rows})
    return _outcome("toy-ablation", {"model": model, "variants": claims}, inputs, node)


def _analysis(seeds: int = 3):
    def algo(q: float) -> dict:
        return {"argmax_a": [0.0] * seeds, "mean_q_accurate_in_distribution_mean": q}

    metrics = {
        "domain": algo(19.70),
        "combo": algo(11.80),
        "domain_less_conservative": True,
        "model_data_error_inside_mean": 0.0262,
        "model_data_error_outside_mean": 0.0397,
    }
    return _outcome("toy-q-analysis", metrics, node="toy-fig6cd")


def test_the_first_line_is_omega_alone_with_welch_intervals_then_combo_then_model_error():
    lines = toy_claims([_analysis(), _ablation()])
    assert len(lines) == 3  # toy-omega's one comparison is the first line, not repeated
    assert lines[0] == (
        "claim 1, ω alone (5 seeds a side, Welch's t interval): DOMAIN (ω kl over the batch's "
        "pairs, the default) against ω uniform at state (COMBO's penalty on DOMAIN's engine, "
        "uniform-state): less conservative on accurate actions holds (+3.00, 95% [+2.03, +3.97]); "
        "more selective holds (+0.85, 95% [+0.57, +1.13])"
    )
    assert lines[1].startswith(
        "claim 1 against COMBO as published (3 seeds a side, means only, no interval): DOMAIN's "
        "mean Q on accurate in-distribution actions is higher than COMBO's (19.70 vs 11.80)"
    )
    # what differs between DOMAIN and published COMBO, beside ω
    for named in ("not ω alone", "deterministic", "entropy", "penalty's states", "π(·|s′)"):
        assert named in lines[1]
    assert (
        lines[2]
        == "claim 2, model error lower inside the behaviour region: held (0.0262 vs 0.0397)"
    )


def test_the_interval_is_welchs_of_the_seed_values():
    """The line's numbers are Welch's interval of the seeds (by hand here, not the stage's code)."""
    from scipy import stats

    a, b = np.array(DOMAIN_Q), np.array(UNIFORM_Q)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    dof = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    half = stats.t.ppf(0.975, dof) * np.sqrt(va + vb)
    diff = a.mean() - b.mean()
    text = f"({diff:+.2f}, 95% [{diff - half:+.2f}, {diff + half:+.2f}])"
    assert text == "(+3.00, 95% [+2.03, +3.97])"
    assert text in toy_claims([_analysis(), _ablation()])[0]


def test_a_missing_ablation_says_so_and_how_to_build_it():
    lines = toy_claims([_analysis()])
    assert lines[0] == NOT_BUILT
    assert "NOT BUILT" in lines[0] and "`domain-pipe repro toy-ablation`" in lines[0]
    assert lines[1].startswith("claim 1 against COMBO as published")
    assert lines[2].startswith("claim 2, model error")


def test_unequal_seed_counts_are_said():
    lines = toy_claims([_analysis(), _ablation(domain_seeds=4)])
    assert lines[0].startswith("claim 1, ω alone (4 and 5 seeds, Welch's t interval)")


def test_the_full_ablation_gives_the_first_line_and_then_its_own():
    state = _rows("domain-state-kl", [16.5] * 5, [1.0, 1.2, 1.1, 1.0, 1.2], omega="kl")
    full = _ablation(state, node="toy-ablation")
    lines = toy_claims([_analysis(), full])
    assert lines[0].startswith("claim 1, ω alone (5 seeds a side")
    assert lines[3].startswith("model more accurate inside the behaviour region: holds")
    assert lines[4].startswith(f"{DEFAULT_VARIANT} vs uniform-state: less conservative")
    assert lines[5].startswith("domain-state-kl vs uniform-state: less conservative")
    # `repro toy-ablation` alone: its lines as before, no toy claims
    alone = toy_claims([full])
    assert alone == lines[3:]


def test_toy_omega_reads_the_ablations_runs_at_its_params(tmp_path):
    """The toy target's toy-omega is the full ablation's comparison: the same run keys for the
    default and the baseline, the same stage and params, so its claim is the ablation's."""
    from domain_pipe.core.graph_file import find_graph
    from domain_pipe.store.pipeline import Pipeline, load_pipeline
    from domain_pipe.store.store import Store

    pipeline = Pipeline(load_pipeline(find_graph()), Store(tmp_path / "S"))
    toy = {p.node: p for p in pipeline.plan("toy", "cpu")}
    ablation = {p.node: p for p in pipeline.plan("toy-ablation", "cpu")}
    omega, full = toy["toy-omega"], ablation["toy-ablation"]
    assert omega.stage.name == full.stage.name == "toy-ablation"
    assert omega.params == full.params

    def run_keys(planned, nodes) -> dict[str, str]:
        return {
            name: nodes[up].key
            for name, up in planned.inputs.items()
            if name.startswith(("run_domain-batch-kl-", "run_uniform-state-s"))
        }

    keys = run_keys(omega, toy)
    assert sorted(keys) == [
        f"run_{v}-s{s}" for v in (DEFAULT_VARIANT, "uniform-state") for s in range(5)
    ]
    assert keys == run_keys(full, ablation)
    assert {n for n in omega.inputs if n.startswith("run_")} == set(keys)
    # seeds 0-2 of the default are the toy target's own DOMAIN runs (built once)
    assert [omega.inputs[f"run_{DEFAULT_VARIANT}-s{s}"] for s in range(3)] == [
        f"toy-domain-s{s}" for s in range(3)
    ]


@pytest.mark.parametrize("old", [True, False])
def test_an_old_ablation_with_a_bootstrap_interval_still_prints(old):
    outcome = _ablation()
    found = outcome.ref.manifest["metrics"]["variants"][DEFAULT_VARIANT]["q_accurate"]
    if old:  # before issue 33: "ci95", no level
        found["ci95"] = found.pop("interval")
        found.pop("level")
    line = toy_claims([_analysis(), outcome])[0]
    assert "less conservative on accurate actions holds (+3.00, 95% [+2.03, +3.97])" in line
