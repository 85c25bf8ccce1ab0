"""Command plans (workflows.py): graph dataset nodes, the graph's own plans, and no side effects.

Planning reads code fingerprints, so keys are only compared within one test (one process).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from domain_pipe.cli.ui import open_pipeline
from domain_pipe.core.errors import UserError
from domain_pipe.orchestration.workflows import (
    dataset_node,
    inspect_dataset,
    plan_dataset,
    plan_fit_model,
    plan_generated,
    plan_on_model,
)
from domain_pipe.store.store import ArtifactRef

MINI_YAML = """\
default_profile: smoke
profiles:
  smoke: minutes
stages:
  make-dataset-toy:
    module: domain_pipe.stages.make_dataset_toy
nodes:
  my-toy:
    stage: make-dataset-toy
targets:
  all: [my-toy]
"""


@pytest.fixture
def store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty store; no local D4RL / Minari data, so dataset names resolve to generated data."""
    for name in ("d4rl", "minari"):
        (tmp_path / name).mkdir()
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path / "d4rl"))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path / "store"


@pytest.fixture
def pipeline(store: Path, repo_root: Path):
    return open_pipeline(store, graph=repo_root / "stages.yaml")


def _stored_files(store: Path) -> list[Path]:
    return [p for p in store.rglob("*") if p.is_file()] if store.exists() else []


def _keys(plan) -> list[tuple[str, str]]:
    return [(p.node, p.key) for p in plan]


# -- dataset_node -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "env, level, node",
    [
        ("hopper", "medium", "hopper-medium"),
        ("walker2d", "medium-replay", "walker2d-medium-replay"),
        ("halfcheetah", "random", "halfcheetah-random"),
        ("toy", None, "toy-dataset"),
    ],
)
def test_dataset_node_names_the_graph_node(pipeline, env, level, node) -> None:
    assert dataset_node(pipeline, env, level) == node


@pytest.mark.parametrize(
    "env, level, message",
    [
        ("ant", "medium", "unknown env 'ant'"),
        ("hopper", None, "needs LEVEL"),
        ("hopper", "bogus", "unknown level 'bogus' for hopper"),
        ("toy", "medium", "no dataset levels"),
    ],
)
def test_bad_dataset_requests_are_one_line_user_errors(pipeline, env, level, message) -> None:
    with pytest.raises(UserError, match=message) as info:
        dataset_node(pipeline, env, level)
    assert "\n" not in str(info.value) and info.value.exit_code == 2


def test_a_graph_without_the_node_is_a_user_error(store, tmp_path) -> None:
    stages = tmp_path / "mini.yaml"
    stages.write_text(MINI_YAML)
    mini = open_pipeline(store, graph=stages)
    assert dataset_node(mini, "toy", None) == "my-toy"  # found by its stage, not its name
    with pytest.raises(UserError, match="has no node that makes hopper-medium data"):
        dataset_node(mini, "hopper", "medium")


# -- plan_generated -----------------------------------------------------------------------------
def test_plan_generated_is_the_graphs_plan_and_runs_nothing(pipeline, store) -> None:
    plan = plan_generated(pipeline, "hopper", "medium", "smoke")
    assert [p.node for p in plan] == ["sac-hopper", "hopper-medium"]
    assert [p.stage.name for p in plan] == ["train-sac-online", "make-dataset-mujoco"]
    assert _keys(plan) == _keys(pipeline.plan("hopper-medium", "smoke"))
    assert plan[1].material["inputs"] == {"sac": plan[0].key}
    assert _stored_files(store) == []


def test_plan_generated_depends_on_the_profile(pipeline) -> None:
    smoke = plan_generated(pipeline, "hopper", "medium", "smoke")
    cpu = plan_generated(pipeline, "hopper", "medium", "cpu")
    assert smoke[-1].params.transitions == 5000 and cpu[-1].params.transitions == 100000
    assert smoke[-1].key != cpu[-1].key


def test_plan_generated_values_override_the_dataset_node_only(pipeline) -> None:
    base = plan_generated(pipeline, "hopper", "medium", "smoke")
    small = plan_generated(pipeline, "hopper", "medium", "smoke", {"transitions": 100})
    assert small[-1].params.transitions == 100
    assert small[0].key == base[0].key and small[-1].key != base[-1].key
    expected = pipeline.plan("hopper-medium", "smoke", {"hopper-medium": {"transitions": 100}})
    assert _keys(small) == _keys(expected)


def test_plan_generated_seed_seeds_the_whole_chain(pipeline) -> None:
    base = plan_generated(pipeline, "hopper", "medium", "smoke")
    seeded = plan_generated(pipeline, "hopper", "medium", "smoke", {"seed": 3})
    assert [p.params.seed for p in seeded] == [3, 3]
    assert all(a.key != b.key for a, b in zip(base, seeded))
    assert _keys(seeded) == _keys(pipeline.plan("hopper-medium", "smoke", None, 3))


def test_plan_generated_does_not_mutate_values(pipeline) -> None:
    values = {"seed": 2, "transitions": 100}
    plan_generated(pipeline, "hopper", "medium", "smoke", values)
    assert values == {"seed": 2, "transitions": 100}


def test_toy_plan_is_the_toy_dataset_node(pipeline) -> None:
    plan, source = plan_dataset(pipeline, "toy", "smoke")
    assert source.kind == "generated" and source.env == "toy"
    assert _keys(plan) == _keys(pipeline.plan("toy-dataset", "smoke"))


# -- plan_fit_model / plan_on_model -------------------------------------------------------------
def test_plan_fit_model_ends_at_the_graphs_model_key(pipeline, store) -> None:
    plan = plan_fit_model(pipeline, "hopper-medium-v2", "smoke")
    graph = pipeline.plan("model-hopper-medium-s0", "smoke")
    assert [p.stage.name for p in plan] == ["train-sac-online", "make-dataset-mujoco", "fit-model"]
    assert plan[-1].key == next(p.key for p in graph if p.node == "model-hopper-medium-s0")
    assert [p.key for p in plan[:-1]] == [p.key for p in graph[:-1]]
    assert plan[-1].material["inputs"] == {"dataset": plan[1].key}
    assert _stored_files(store) == []


def test_the_paper_table2_plan_fits_one_model_per_dataset_and_seed(pipeline) -> None:
    """`repro table2 --profile paper`: 9 datasets × 5 seeds = 45 fit-model nodes, each seeded
    by its seed, and every policy reads the model of its own seed."""
    plan = pipeline.plan("table2", "paper")
    models = {p.node: p for p in plan if p.stage.name == "fit-model"}
    assert len(models) == 45 and len({p.key for p in models.values()}) == 45
    assert all(p.params.seed == int(node.rsplit("-s", 1)[1]) for node, p in models.items())
    for policy in (p for p in plan if p.stage.name == "train-policy"):
        seed = policy.node.rsplit("-s", 1)[1]
        assert policy.inputs["model"].endswith(f"-s{seed}"), policy.node
        assert models[policy.inputs["model"]].params.seed == policy.params.seed


def test_plan_fit_model_values_change_the_model_key_only(pipeline) -> None:
    base = plan_fit_model(pipeline, "hopper-medium-v2", "smoke")
    other = plan_fit_model(pipeline, "hopper-medium-v2", "smoke", {"seed": 1})
    assert [p.key for p in other[:-1]] == [p.key for p in base[:-1]]
    assert other[-1].key != base[-1].key and other[-1].params.seed == 1


def test_unknown_dataset_name_is_a_user_error(pipeline) -> None:
    with pytest.raises(UserError, match="unknown dataset 'hopper-nonsense'"):
        plan_fit_model(pipeline, "hopper-nonsense", "smoke")


def test_plan_on_model_uses_the_papers_walker_replay_defaults(pipeline, store) -> None:
    plan = plan_on_model(pipeline, "train-policy", "walker2d-medium-replay-v2", "smoke", {})
    method = plan[-1].params.method
    assert (method.rollout_length, method.cql_lambda) == (1, 0.5)
    assert [p.stage.name for p in plan] == [
        "train-sac-online",
        "make-dataset-mujoco",
        "fit-model",
        "train-policy",
    ]
    assert plan[-1].material["inputs"] == {"dataset": plan[1].key, "model": plan[2].key}
    assert _stored_files(store) == []


@pytest.mark.parametrize(
    "spec, expected",
    [
        ("hopper-medium-v2", (5, 5.0)),
        ("halfcheetah-medium", (5, 0.5)),
        ("walker2d-medium-expert-v2", (1, 5.0)),
    ],
)
def test_plan_on_model_paper_defaults_per_dataset(pipeline, spec, expected) -> None:
    method = plan_on_model(pipeline, "train-policy", spec, "smoke", {})[-1].params.method
    assert (method.rollout_length, method.cql_lambda) == expected


def test_an_explicit_lambda_overrides_lambda_only(pipeline) -> None:
    default = plan_on_model(pipeline, "train-policy", "walker2d-medium-replay-v2", "smoke", {})
    custom = plan_on_model(
        pipeline, "train-policy", "walker2d-medium-replay-v2", "smoke", {"method.cql_lambda": 2.0}
    )
    assert custom[-1].params.method == replace(default[-1].params.method, cql_lambda=2.0)
    assert custom[-1].params.method.rollout_length == 1
    assert _keys(custom[:-1]) == _keys(default[:-1]) and custom[-1].key != default[-1].key


# -- agreement of --env, --dataset, --agent, --model (checked before planning) -------------


def _fake(stage: str, key: str, manifest: dict) -> ArtifactRef:
    return ArtifactRef(stage, key, Path("/nowhere"), manifest)


def test_env_option_must_match_a_generated_dataset(pipeline) -> None:
    with pytest.raises(UserError, match="--env hopper does not match --dataset walker2d-medium"):
        plan_dataset(pipeline, "walker2d-medium-v2", "smoke", env="hopper")
    with pytest.raises(UserError, match="--env hopperr: unknown env"):
        plan_dataset(pipeline, "hopper-medium-v2", "smoke", env="hopperr")
    plan, _ = plan_dataset(pipeline, "hopper-medium-v2", "smoke", env="hopper")
    assert plan[-1].node == "hopper-medium"


def test_a_model_fitted_on_another_dataset_is_refused(pipeline) -> None:
    dataset = plan_dataset(pipeline, "hopper-medium-v2", "smoke")[0][-1]
    other = _fake("fit-model", "m1", {"inputs": {"dataset": {"stage": "x", "key": "other"}}})
    with pytest.raises(UserError, match="--model m1 was fitted on dataset other"):
        plan_on_model(pipeline, "train-policy", "hopper-medium-v2", "smoke", {}, model=other)
    ours = _fake("fit-model", "m2", {"inputs": {"dataset": {"stage": "x", "key": dataset.key}}})
    plan = plan_on_model(pipeline, "train-policy", "hopper-medium-v2", "smoke", {}, model=ours)
    assert [p.node for p in plan][-1] == "train-policy" and plan[-1].inputs["model"] == "m2"
    assert "fit-model" not in [p.stage.name for p in plan]  # the given model is not refitted


def test_an_agent_of_another_env_is_refused(pipeline) -> None:
    toy_agent = _fake("train-policy", "a1", {"dataset": {"env": "toy"}})
    with pytest.raises(UserError, match="--agent a1 was trained on toy data, not on hopper"):
        plan_on_model(
            pipeline,
            "eval-model-error",
            "hopper-medium-v2",
            "smoke",
            {"policy": "agent"},
            {"policy": ("--agent", toy_agent)},
        )


def test_inspect_dataset_never_builds(pipeline, store: Path) -> None:
    state = inspect_dataset(pipeline, "walker2d-medium-v2", "smoke")
    assert state.batch is None and state.missing == ["sac-walker2d", "walker2d-medium"]
    assert _stored_files(store) == []


def test_an_agent_of_the_same_env_is_the_policy_input(pipeline) -> None:
    agent = _fake("train-policy", "a2", {"dataset": {"env": "hopper"}})
    plan = plan_on_model(
        pipeline,
        "eval-model-error",
        "hopper-medium-v2",
        "smoke",
        {"policy": "agent"},
        {"policy": ("--agent", agent)},
    )
    assert plan[-1].inputs["policy"] == "a2" and plan[-1].params.policy == "agent"
