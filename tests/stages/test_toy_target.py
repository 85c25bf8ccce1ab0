"""The README's main job, `repro toy`: Fig. 6(a, b) from the toy MDP and its model,
Fig. 6(c, d) with the paper's two claims recorded from DOMAIN vs COMBO over 3 seeds, and
toy-omega, DOMAIN's default against ω uniform on the same engine over 5 seeds (the first claim
line).

The policies here run 150 iterations instead of the graph's 3000 (the test checks the pipeline,
not the claims; the README reports the full run)."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from domain_pipe.cli.show import toy_claims
from domain_pipe.core.graph_file import find_graph
from domain_pipe.store.pipeline import Pipeline, load_pipeline
from domain_pipe.store.store import Store

# The target's toy model (fit to early stopping) and 13 short policies: ~3 min on 2 cores.
pytestmark = pytest.mark.slow

POLICIES = [f"toy-{algo}-s{seed}" for algo in ("domain", "combo") for seed in range(3)]
# toy-omega's other runs: the default's seeds 3-4 and the toy ablation's baseline (COMBO's
# penalty on DOMAIN's engine), 5 seeds
OMEGA_RUNS = [f"toy-abl-domain-batch-kl-s{seed}" for seed in (3, 4)] + [
    f"toy-abl-uniform-state-s{seed}" for seed in range(5)
]
BASELINES = OMEGA_RUNS[2:5]
SHORT = {
    "method.total_steps": 150,
    "method.rollout_every": 50,
    "method.eval_every": 50,
    "method.checkpoint_every": 50,
    "method.rollout_batch": 200,
    "method.eval_episodes": 2,
}
SHORTENED = {node: dict(SHORT) for node in POLICIES + OMEGA_RUNS}


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    pipeline = Pipeline(load_pipeline(find_graph()), Store(tmp_path_factory.mktemp("toy")))
    plan = pipeline.plan("toy", "cpu", SHORTENED)
    outcomes = {o.node: o for o in pipeline.run(plan, "cpu")}
    return pipeline, plan, outcomes


def test_toy_target_builds_every_figure_then_is_a_cache_hit(toy):
    pipeline, plan, outcomes = toy
    assert [p.node for p in plan] == [
        "toy-dataset",
        "toy-fig6a",
        "toy-model",
        "toy-fig6b",
        *POLICIES,
        "toy-fig6cd",
        *OMEGA_RUNS,
        "toy-omega",
    ]
    assert not any(outcomes[p.node].cached for p in plan)
    again = pipeline.run(pipeline.plan("toy", "cpu", SHORTENED), "cpu")
    assert all(o.cached for o in again)


def test_the_first_claim_line_is_omega_alone_from_toy_omega(toy):
    _, plan, outcomes = toy
    claims = outcomes["toy-omega"].ref.manifest["metrics"]
    assert set(claims["variants"]) == {"domain-batch-kl"} and claims["comparisons"] == 2
    assert claims["variants"]["domain-batch-kl"]["baseline"] == "uniform-state"
    lines = toy_claims([outcomes[p.node] for p in plan])
    assert lines[0].startswith("claim 1, ω alone (5 seeds a side, Welch's t interval)")
    assert lines[1].startswith("claim 1 against COMBO as published (3 seeds a side")
    assert lines[2].startswith("claim 2, model error") and len(lines) == 3


def test_toy_model_is_accurate_in_the_data_and_uncertain_outside(toy):
    _, _, outcomes = toy
    model = outcomes["toy-model"].ref.manifest["metrics"]
    assert model["stopped_early"] and len(model["elites"]) == 5
    fig6b = outcomes["toy-fig6b"].ref
    metrics = fig6b.manifest["metrics"]
    assert metrics["mean_abs_error_abs_a_below_0.2"] < 0.05
    assert metrics["spread_abs_a_above_0.8"] > 2 * metrics["spread_abs_a_below_0.2"]
    table = pd.read_csv(fig6b.file("table"))
    assert list(table.columns) == [
        "action",
        "true_mean",
        "true_std",
        "model_mean",
        "model_spread",
        "model_std",
    ]


def test_claims_are_recorded_as_numbers(toy):
    _, _, outcomes = toy
    ref = outcomes["toy-fig6cd"].ref
    claims = json.loads(ref.file("claims").read_text())
    assert claims == {k: v for k, v in ref.manifest["metrics"].items()}
    for algo in ("domain", "combo"):
        assert len(claims[algo]["mean_q_accurate_in_distribution"]) == 3
        assert len(claims[algo]["argmax_a"]) == 3 and all(
            -1 <= a <= 1 for a in claims[algo]["argmax_a"]
        )
    assert isinstance(claims["domain_less_conservative"], bool)
    assert claims["accurate_in_distribution_actions"] > 0
    q = pd.read_csv(ref.file("q_table"))
    assert q.shape == (201, 7)  # action + 2 algorithms x 3 seeds
    for name in ("fig6c", "fig6d"):
        assert ref.file(name).stat().st_size > 10_000


def test_toy_ablation_reads_the_runs_and_gives_a_verdict_per_claim(toy):
    pipeline, _, outcomes = toy
    inputs = {"dataset": outcomes["toy-dataset"].ref, "model": outcomes["toy-model"].ref}
    runs = {n.removeprefix("toy-abl-").removeprefix("toy-"): n for n in POLICIES + BASELINES}
    inputs.update({f"run_{name}": outcomes[n].ref for name, n in runs.items()})
    values = {"disc_states": 20, "disc_actions": 7}
    planned = pipeline.plan_stage("toy-ablation", "cpu", values, inputs)
    result = pipeline.execute(planned, inputs, "cpu").ref
    claims = json.loads(result.file("claims").read_text())
    # published COMBO (deterministic backup) has no baseline with its backup; DOMAIN is measured
    # against COMBO's penalty on its own engine
    assert set(claims["variants"]) == {"domain"} and claims["comparisons"] == 2
    domain = claims["variants"]["domain"]
    assert domain["baseline"] == "uniform-state"
    for metric in ("q_accurate", "selective"):
        low, high = domain[metric]["interval"]  # Welch's, at the stated level
        assert low <= domain[metric]["difference"] <= high and domain[metric]["level"] == 0.95
        assert domain[metric]["verdict"] in ("holds", "does not hold", "inconclusive")
    summary = pd.read_csv(result.file("summary")).set_index("variant")
    assert summary.loc["domain", "seeds"] == summary.loc["combo", "seeds"] == 3
    assert -1 <= summary.loc["domain", "spearman_in_support_mean"] <= 1  # DOMAIN's discriminator
    assert pd.isna(summary.loc["combo"].get("spearman_mean"))  # COMBO has none
    runs = pd.read_csv(result.file("runs"))
    assert len(runs) == 9 and set(runs["backup"]) == {"entropy", "deterministic"}
    assert set(runs[runs["algo"] == "combo"]["penalty_states"]) == {"mix"}
    assert "| domain | 3 |" in result.file("table").read_text()
