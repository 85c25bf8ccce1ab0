"""A stage command and the equivalent graph node plan the same key, per-dataset defaults
included: `train-policy --env ENV --dataset D` and a MuJoCo train-policy node of stages.yaml
(the paper's H and λ of §5.1 come from the dataset input on both paths; for `--algo mopo`
MOPO's own H and penalty coefficient, from the run's algo and the dataset input). Commands run in
process (``run_cli``)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from domain_pipe.agents.model_based_config import ModelBasedConfig
from domain_pipe.data.resolve import MOPO_HYPERPARAMETERS, paper_hyperparameters

CPU = ("--device", "cpu")
DATASETS = [("walker2d", "medium-replay"), ("hopper", "medium"), ("halfcheetah", "medium")]


@pytest.fixture
def graph(tmp_path, repo_root):
    """The repo's stages.yaml plus one train-policy node per (env, level) of DATASETS."""
    spec = yaml.safe_load((repo_root / "stages.yaml").read_text())
    spec["nodes"]["policy-{env}-{level}"] = {
        "foreach": {
            "env": ["hopper", "halfcheetah", "walker2d"],
            "level": ["medium", "medium-replay", "medium-expert"],
        },
        "stage": "train-policy",
        "inputs": {"dataset": "{env}-{level}", "model": "model-{env}-{level}-s0"},
    }
    for algo in ("mopo", "combo"):  # baselines on hopper-medium, named in their node params
        spec["nodes"][f"{algo}-hopper-medium"] = {
            "stage": "train-policy",
            "params": {"method": {"algo": algo}},
            "inputs": {"dataset": "hopper-medium", "model": "model-hopper-medium-s0"},
        }
    path = tmp_path / "stages.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return {"DOMAIN_PIPE_GRAPH": str(path), "D4RL_DATASET_DIR": str(tmp_path / "no-d4rl")}


def _plan(run_cli, env, *args):
    res = run_cli(*args, "--profile", "smoke", "--dry-run", "--json", *CPU, env=env)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)["stages"]


@pytest.mark.parametrize("env_name,level", DATASETS)
def test_command_and_graph_node_plan_the_same_chain_of_keys(
    run_cli, graph, tmp_path, env_name, level
):
    store = ("--store", str(tmp_path / "store"))
    node = _plan(run_cli, graph, "repro", f"policy-{env_name}-{level}", *store)
    command = _plan(
        run_cli,
        graph,
        "train-policy",
        "--env",
        env_name,
        "--dataset",
        f"{env_name}-{level}-v2",
        *store,
    )
    assert [s["key"] for s in command] == [s["key"] for s in node]
    assert [s["stage"] for s in command] == [
        "train-sac-online",
        "make-dataset-mujoco",
        "fit-model",
        "train-policy",
    ]
    assert not (tmp_path / "store").exists() or not any((tmp_path / "store").iterdir())


def test_a_seeds_run_fits_its_own_model_as_the_graph_does_unless_shared(run_cli, graph, tmp_path):
    """`train-policy --seeds 1-2` plans one model per seed, the keys of t2-…-s1 and t2-…-s2 (their
    models `model-hopper-medium-s1`, `-s2`: fit-model seeded by the run's seed);
    --shared-model plans one model for both, the seed-0 one, and so other run keys."""
    store = ("--store", str(tmp_path / "store"))
    nodes = {
        seed: _plan(run_cli, graph, "repro", f"t2-domain-hopper-medium-s{seed}", *store)
        for seed in (0, 1, 2)
    }
    args = ("train-policy", "--env", "hopper", "--dataset", "hopper-medium-v2", *store)
    per_seed = _plan(run_cli, graph, *args, "--seeds", "1-2")
    models = [s for s in per_seed if s["stage"] == "fit-model"]
    runs = [s for s in per_seed if s["stage"] == "train-policy"]
    assert [m["key"] for m in models] == [nodes[s][-2]["key"] for s in (1, 2)]
    assert [r["key"] for r in runs] == [nodes[s][-1]["key"] for s in (1, 2)]
    assert len({m["key"] for m in models} | {nodes[0][-2]["key"]}) == 3  # three models
    shared = _plan(run_cli, graph, *args, "--seeds", "1-2", "--shared-model")
    assert [s["key"] for s in shared if s["stage"] == "fit-model"] == [nodes[0][-2]["key"]]
    assert {r["key"] for r in runs}.isdisjoint(s["key"] for s in shared)


def test_the_shared_key_carries_the_papers_h_and_lambda(graph, tmp_path, monkeypatch):
    from domain_pipe.cli import ui
    from domain_pipe.orchestration import workflows

    monkeypatch.setenv("D4RL_DATASET_DIR", graph["D4RL_DATASET_DIR"])
    pipeline = ui.open_pipeline(tmp_path / "store", graph=Path(graph["DOMAIN_PIPE_GRAPH"]))
    for env_name, level in DATASETS:
        planned = pipeline.plan(f"policy-{env_name}-{level}", "smoke")[-1]
        method = planned.material["params"]["method"]
        assert (method["rollout_length"], method["cql_lambda"]) == paper_hyperparameters(
            env_name, level
        )
        explicit = workflows.plan_on_model(
            pipeline, "train-policy", f"{env_name}-{level}-v2", "smoke", {"method.cql_lambda": 2.0}
        )[-1]
        assert explicit.params.method.cql_lambda == 2.0
        assert explicit.params.method.rollout_length == method["rollout_length"]
        assert explicit.key != planned.key


def test_mopo_command_and_graph_node_plan_the_same_key(run_cli, graph, tmp_path):
    store = ("--store", str(tmp_path / "store"))
    node = _plan(run_cli, graph, "repro", "mopo-hopper-medium", *store)
    command = _plan(
        run_cli, graph, "train-policy", "--algo", "mopo", "--dataset", "hopper-medium-v2", *store
    )
    assert [s["key"] for s in command] == [s["key"] for s in node]
    domain = _plan(run_cli, graph, "train-policy", "--dataset", "hopper-medium-v2", *store)
    assert domain[:-1] == command[:-1] and domain[-1]["key"] != command[-1]["key"]
    explicit = _plan(
        run_cli, graph, "train-policy", "--algo", "mopo", "--rollout-length", "2",
        "--dataset", "hopper-medium-v2", *store,
    )  # fmt: skip
    assert explicit[:-1] == command[:-1] and explicit[-1]["key"] != command[-1]["key"]
    assert not (tmp_path / "store").exists() or not any((tmp_path / "store").iterdir())


def test_mopo_gets_mopos_own_h_and_penalty(graph, tmp_path, monkeypatch):
    """algo mopo: H and c from MOPO's table (no λ derived); an explicit option still wins;
    domain and combo keep the paper's H and λ."""
    from domain_pipe.cli import ui
    from domain_pipe.orchestration import workflows

    monkeypatch.setenv("D4RL_DATASET_DIR", graph["D4RL_DATASET_DIR"])
    pipeline = ui.open_pipeline(tmp_path / "store", graph=Path(graph["DOMAIN_PIPE_GRAPH"]))
    node = pipeline.plan("mopo-hopper-medium", "smoke")[-1]
    command = workflows.plan_on_model(
        pipeline, "train-policy", "hopper-medium-v2", "smoke", {"method.algo": "mopo"}
    )[-1]
    method = command.params.method
    assert (method.algo, method.rollout_length, method.mopo_penalty) == (
        "mopo",
        *MOPO_HYPERPARAMETERS["hopper", "medium"],
    )
    assert method.cql_lambda == ModelBasedConfig().cql_lambda  # MOPO has no λ: not derived
    assert command.key == node.key and command.params == node.params
    shorter = workflows.plan_on_model(
        pipeline,
        "train-policy",
        "hopper-medium-v2",
        "smoke",
        {"method.algo": "mopo", "method.rollout_length": 2},
    )[-1]
    assert shorter.params.method.rollout_length == 2
    assert shorter.params.method.mopo_penalty == MOPO_HYPERPARAMETERS["hopper", "medium"][1]
    assert shorter.key != command.key
    by_set = pipeline.plan(
        "mopo-hopper-medium", "smoke", {"mopo-hopper-medium": {"method.rollout_length": "2"}}
    )[-1]
    assert by_set.key == shorter.key
    # walker2d-medium-replay: MOPO's H = 1, c = 1.0 vs the paper's H = 1, λ = 0.5
    walker = workflows.plan_on_model(
        pipeline, "train-policy", "walker2d-medium-replay-v2", "smoke", {"method.algo": "mopo"}
    )[-1].params.method
    assert (walker.rollout_length, walker.mopo_penalty) == (1, 1.0)
    for algo in ("domain", "combo"):
        planned = workflows.plan_on_model(
            pipeline, "train-policy", "hopper-medium-v2", "smoke", {"method.algo": algo}
        )[-1]
        m = planned.params.method
        assert (m.rollout_length, m.cql_lambda) == paper_hyperparameters("hopper", "medium")
        assert m.mopo_penalty == ModelBasedConfig().mopo_penalty
    combo_node = pipeline.plan("combo-hopper-medium", "smoke")[-1]
    assert combo_node.key == planned.key


def test_compile_is_a_parameter_of_its_own_artifact(run_cli, tmp_path) -> None:
    """``--compile`` changes floats (not the method), so a compiled run is a separate key;
    ``--eager`` is the default's key; a graph node compiles with ``--set NODE.compile=true``."""
    store = ("--store", str(tmp_path / "store"))
    keys = {
        flag: _plan(run_cli, None, "train-policy", "--env", "toy", *store, *flag)[-1]["key"]
        for flag in ((), ("--compile",), ("--eager",))
    }
    assert keys[()] == keys[("--eager",)] != keys[("--compile",)]
    node = [
        _plan(run_cli, None, "repro", "toy-domain-s0", *store, *extra)[-1]["key"]
        for extra in ((), ("--set", "toy-domain-s0.compile=true"))
    ]
    assert node[0] != node[1]


def test_precision_is_a_parameter_of_its_own_artifact(run_cli, tmp_path) -> None:
    """``--precision bf16`` changes floats, so it is its own key on train-policy, fit-model and
    a sweep's cells; ``--precision fp32`` is the default's key; another value is refused."""
    store = ("--store", str(tmp_path / "store"))
    for command in (("train-policy", "--env", "toy"), ("fit-model", "--dataset", "toy")):
        keys = {
            flag: _plan(run_cli, None, *command, *store, *flag)[-1]["key"]
            for flag in ((), ("--precision", "fp32"), ("--precision", "bf16"))
        }
        assert keys[()] == keys[("--precision", "fp32")] != keys[("--precision", "bf16")]
        res = run_cli(*command, *store, "--precision", "fp16", "--dry-run")
        assert res.returncode == 2
        assert "--precision: must be one of fp32, bf16, got 'fp16'" in res.stderr
    single = _plan(run_cli, None, "train-policy", "--env", "toy", "--precision", "bf16", *store)
    cells = _plan(run_cli, None, "sweep", "--dataset", "toy", "--precision", "bf16", *store)
    assert single[-1]["key"] in [c["key"] for c in cells]


def _key(run_cli, store, *args) -> str:
    return _plan(run_cli, None, *args, *store)[-1]["key"]


def test_set_and_config_reach_any_field_with_the_keys_of_the_options(run_cli, tmp_path) -> None:
    """``--set FIELD=VALUE`` sets any parameter, dotted as the graph's (nested dataclasses
    included); a ``--config`` file of the same fields (nested or dotted) plans the same key;
    a command's own option for the field is that same key; an option and --set for one field,
    an unknown field or a bad value is one line and exit 2."""
    store = ("--store", str(tmp_path / "store"))
    toy = ("train-policy", "--env", "toy")
    by_option = _key(run_cli, store, *toy, "--omega-at", "state")
    assert _key(run_cli, store, *toy, "--set", "method.omega_at=state") == by_option
    default = _key(run_cli, store, *toy)
    lr = _key(run_cli, store, *toy, "--set", "method.sac.lr_actor=3e-4")
    normalize = _key(run_cli, store, *toy, "--set", "method.disc_normalize=true")
    assert len({default, lr, normalize, by_option}) == 4
    config = tmp_path / "run.yaml"
    config.write_text("method:\n  sac: {lr_actor: 3.0e-4}\n  disc_normalize: true\n")
    both = _key(
        run_cli, store, *toy, "--set", "method.sac.lr_actor=3e-4", "--set",
        "method.disc_normalize=true",
    )  # fmt: skip
    assert _key(run_cli, store, *toy, "--config", str(config)) == both not in (lr, normalize)
    dotted = tmp_path / "dotted.yaml"
    dotted.write_text("method.sac.lr_actor: 3.0e-4\n")
    assert _key(run_cli, store, *toy, "--config", str(dotted)) == lr
    # --set wins over the file; the command's option too
    assert _key(run_cli, store, *toy, "--config", str(dotted), "--set",
                "method.sac.lr_actor=0.0001") == default  # fmt: skip
    fit = ("fit-model", "--dataset", "toy")
    assert _key(run_cli, store, *fit, "--set", "ensemble.lr=0.001") == _key(
        run_cli, store, *fit, "--lr", "0.001"
    )
    for args, message in [
        (("--steps", "5", "--set", "method.total_steps=6"),
         "error: --steps and --set method.total_steps both set method.total_steps: give one of "
         "them"),
        (("--set", "method.nope=1"), "error: train-policy.method: unknown parameter 'nope'"),
        (("--set", "method.disc_normalize=maybe"),
         "error: --set method.disc_normalize: expected true/false, got 'maybe'"),
        (("--set", "method.omega_at"),
         "error: --set 'method.omega_at': expected FIELD=VALUE (e.g. method.omega_at=state)"),
        (("--config", str(tmp_path / "missing.yaml")),
         f"error: --config {tmp_path / 'missing.yaml'}: cannot read it"),
    ]:  # fmt: skip
        res = run_cli(*toy, *args, *store, "--dry-run")
        assert res.returncode == 2, (args, res.stderr)
        assert res.stderr.startswith(message) and len(res.stderr.splitlines()) == 1, res.stderr
