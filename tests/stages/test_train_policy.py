"""train-policy as a stage: resume after a crash equals an uninterrupted run; MOPO and COMBO run."""

from __future__ import annotations

import pytest
import torch

from domain_pipe.core.graph_file import find_graph
from domain_pipe.data.resolve import MOPO_HYPERPARAMETERS, paper_hyperparameters
from domain_pipe.stages.train_policy import paper_defaults
from domain_pipe.store.pipeline import Hooks, Pipeline, load_pipeline
from domain_pipe.store.store import Store

TINY = {
    "method": {
        "total_steps": 300,
        "rollout_every": 100,
        "rollout_batch": 200,
        "rollout_length": 2,
        "eval_every": 100,
        "eval_episodes": 2,
        "checkpoint_every": 100,
        "disc_hidden": 32,
        "sac": {"actor_hidden": [32, 32], "critic_hidden": [32, 32]},
    },
    "seed": 5,
}


class Interrupt(Exception):
    pass


@pytest.fixture(scope="module")
def toy_inputs(tmp_path_factory):
    """The toy dataset and a model fitted on it at the smoke profile's budget (what
    `fit-model --dataset toy --profile smoke` makes: this module tests the stage, not the
    model's fit), built once (in a store other tests copy from)."""
    pipeline = Pipeline(load_pipeline(find_graph()), Store(tmp_path_factory.mktemp("toy")))
    (data,) = pipeline.run(pipeline.plan("toy-dataset", "smoke"), "smoke")
    planned = pipeline.plan_stage("fit-model", "smoke", {}, {"dataset": data.ref})
    model = pipeline.execute(planned, {"dataset": data.ref}, "smoke", "cpu")
    return {"dataset": data.ref, "model": model.ref}


def _train(root, toy_inputs, values, hooks=None):
    pipeline = Pipeline(load_pipeline(find_graph()), Store(root))
    planned = pipeline.plan_stage("train-policy", "smoke", {**TINY, **values}, toy_inputs)
    return (
        pipeline,
        planned,
        lambda: pipeline.execute(planned, toy_inputs, "smoke", "cpu", hooks or Hooks()),
    )


# DOMAIN (discriminators and all) for 60 steps: a checkpoint, rollouts and an eval every 20
SHORT = {
    "method.total_steps": 60,
    "method.rollout_every": 20,
    "method.eval_every": 20,
    "method.checkpoint_every": 20,
}


def test_resumed_run_equals_uninterrupted(tmp_path, toy_inputs, monkeypatch):
    from domain_pipe.agents.trainer import Checkpointer

    save = Checkpointer.save

    def save_then_crash(self, state: dict) -> None:  # the process dies after a checkpoint
        save(self, state)
        if state["step"] == 40:
            raise Interrupt

    pipeline, planned, go = _train(tmp_path / "a", toy_inputs, SHORT)
    with monkeypatch.context() as crashing:
        crashing.setattr(Checkpointer, "save", save_then_crash)
        with pytest.raises(Interrupt):
            go()
    assert pipeline.store.get("train-policy", planned.key) is None
    assert (pipeline.store.scratch_dir("train-policy", planned.key) / "run").is_dir()
    resumed = pipeline.execute(planned, toy_inputs, "smoke", "cpu", Hooks())
    _, _, straight_go = _train(tmp_path / "b", toy_inputs, SHORT)
    straight = straight_go()
    assert resumed.ref.key == straight.ref.key
    assert resumed.ref.manifest["metrics"]["resumed_at"] == 40
    assert resumed.ref.file("eval_log").read_text() == straight.ref.file("eval_log").read_text()
    a = torch.load(resumed.ref.file("agent"), weights_only=True)
    b = torch.load(straight.ref.file("agent"), weights_only=True)
    for name in ("actor", "critic", "target_critic"):
        assert all(torch.equal(a[name][k], b[name][k]) for k in a[name]), name


@pytest.mark.parametrize(
    ("omega", "omega_at"),
    [("kl", "batch"), ("kl", "state"), ("kl3", "factored"), ("uniform", "batch")],
)
def test_every_reading_logs_where_its_penalty_went(tmp_path, toy_inputs, omega, omega_at):
    """Each evaluation logs penalty_states_effective (of the batch's model states) and, where ω
    comes from g, g_floor_share; the run keeps their means over the final score's evaluations
    and ``list``'s summary says how many states the penalty reached."""
    from domain_pipe.stages.train_policy import summarise

    values = {**SHORT, "method.omega": omega, "method.omega_at": omega_at}
    ref = _train(tmp_path, toy_inputs, values)[2]().ref
    records = _records(ref)
    states = 256 - round(0.5 * 256)  # SAC's batch less its offline rows
    assert ref.manifest["metrics"]["penalty_states"] == states
    for record in records:
        assert 1.0 <= record["penalty_states_effective"] <= states + 1e-3
        assert (record["g_floor_share"] is None) == (omega == "uniform")
    last = records[-5:]
    assert ref.manifest["metrics"]["penalty_states_effective"] == pytest.approx(
        sum(r["penalty_states_effective"] for r in last) / len(last)
    )
    reached = ref.manifest["metrics"]["penalty_states_effective"]
    assert summarise(ref.manifest).endswith(f", penalty on {reached:.1f}/{states} states")


def _records(ref) -> list[dict]:
    import json

    return [json.loads(line) for line in ref.file("eval_log").read_text().splitlines()]


@pytest.mark.parametrize("algo", ["combo", "mopo"])
def test_baselines_run_on_the_same_engine(tmp_path, toy_inputs, algo):
    _, planned, go = _train(tmp_path, toy_inputs, {"method.algo": algo})
    outcome = go()
    assert outcome.ref.manifest["params"]["method"]["algo"] == algo
    assert outcome.ref.manifest["metrics"]["evaluations"] == 3
    curve = outcome.ref.file("learning_curve")
    assert (
        curve.name == "learning_curve.png" and curve.parent == outcome.ref.file("eval_log").parent
    )
    assert curve.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_run_without_evaluations_publishes_no_learning_curve(tmp_path, toy_inputs) -> None:
    """total_steps < eval_every: the trainer logs no evaluation, so there is nothing to plot."""
    values = {"method.total_steps": 50, "method.rollout_every": 50, "method.checkpoint_every": 50}
    _, _, go = _train(tmp_path, toy_inputs, values)
    ref = go().ref
    assert ref.manifest["metrics"]["evaluations"] == 0
    assert "learning_curve" not in ref.manifest["outputs"]
    assert not (ref.path / "learning_curve.png").exists()


def test_paper_defaults_pick_the_runs_own_baseline_settings() -> None:
    """input_defaults of train-policy: MOPO's own (H, c) for algo mopo, the DOMAIN paper's
    (H, λ) otherwise; nothing for the toy."""
    hopper = {"dataset": ("make-dataset-mujoco", {"env": "hopper", "level": "medium-replay"})}
    mopo_h, mopo_c = MOPO_HYPERPARAMETERS["hopper", "medium-replay"]
    assert paper_defaults(hopper, {"method": {"algo": "mopo"}}) == {
        "method": {"rollout_length": mopo_h, "mopo_penalty": mopo_c}
    }
    paper_h, paper_lam = paper_hyperparameters("hopper", "medium-replay")
    for requested in ({}, {"method": {"algo": "domain"}}, {"method": {"algo": "combo"}}):
        assert paper_defaults(hopper, requested) == {
            "method": {"rollout_length": paper_h, "cql_lambda": paper_lam}
        }
    toy = {"dataset": ("make-dataset-toy", {})}
    assert paper_defaults(toy, {"method": {"algo": "mopo"}}) == {}
    assert paper_defaults(toy, {}) == {}
    ant = {"dataset": ("import-dataset", {"env": "ant", "level": "medium"})}
    assert paper_defaults(ant, {"method": {"algo": "mopo"}}) == {}  # MOPO never ran ant
