"""train-policy as a stage: resume after a crash equals an uninterrupted run; MOPO and COMBO run."""

from __future__ import annotations

import pytest
import torch

from domain_pipe.agents.model_based_config import PUBLISHED_SETTINGS
from domain_pipe.core.graph_file import find_graph
from domain_pipe.core.project import PROJECT
from domain_pipe.data.resolve import MOPO_HYPERPARAMETERS, paper_hyperparameters
from domain_pipe.stages.train_policy import run_defaults, trained_records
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


@pytest.mark.parametrize(
    "method", [{}, {"method.omega": "oracle", "method.omega_at": "state"}], ids=["kl", "oracle"]
)
def test_resumed_run_equals_uninterrupted(tmp_path, toy_inputs, monkeypatch, method):
    """A crash after a checkpoint, then a rerun, equals the uninterrupted run; the oracle's
    checkpoint holds its model buffer's true_error column (what the resumed ω reads)."""
    from domain_pipe.agents.trainer import Checkpointer

    save = Checkpointer.save

    def save_then_crash(self, state: dict) -> None:  # the process dies after a checkpoint
        save(self, state)
        if state["step"] == 40:
            raise Interrupt

    values = {**SHORT, **method}
    pipeline, planned, go = _train(tmp_path / "a", toy_inputs, values)
    with monkeypatch.context() as crashing:
        crashing.setattr(Checkpointer, "save", save_then_crash)
        with pytest.raises(Interrupt):
            go()
    assert pipeline.store.get("train-policy", planned.key) is None
    run_dir = pipeline.store.scratch_dir("train-policy", planned.key) / "run"
    assert run_dir.is_dir()
    saved = torch.load(run_dir / "checkpoint.pt", weights_only=True)["model_buffer"]["data"]
    assert ("true_error" in saved) == bool(method)
    if method:  # the toy model's error is never exactly 0
        assert saved["true_error"].shape == saved["rewards"].shape and saved["true_error"].min() > 0
    resumed = pipeline.execute(planned, toy_inputs, "smoke", "cpu", Hooks())
    _, _, straight_go = _train(tmp_path / "b", toy_inputs, values)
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
    hooks = Hooks()
    lines: list[str] = []
    hooks.log = lines.append
    _, planned, go = _train(tmp_path, toy_inputs, {"method.algo": algo}, hooks)
    outcome = go()
    method = planned.params.method
    # the run's first line names the fields its penalty reads: MOPO's c, not λ or ω
    if algo == "mopo":
        assert lines[0].startswith(f"mopo: c={method.mopo_penalty} (reward penalty) H=")
        assert "λ" not in lines[0] and "ω" not in lines[0]
    else:
        assert lines[0].startswith(f"combo: λ={method.cql_lambda} ω={method.omega_mode} at ")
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


def test_run_defaults_pick_the_runs_own_baseline_settings() -> None:
    """input_defaults of train-policy: MOPO's published settings and its own (H, c) for algo
    mopo, COMBO's published settings and (H, β) for combo, the DOMAIN paper's (H, λ) for
    domain; only the published settings for the toy; nothing a requested field names."""
    hopper = {"dataset": ("make-dataset-mujoco", {"env": "hopper", "level": "medium-replay"})}
    mopo_h, mopo_c = MOPO_HYPERPARAMETERS["hopper", "medium-replay"]
    mopo = run_defaults(hopper, {"method": {"algo": "mopo"}})["method"]
    assert mopo == {**PUBLISHED_SETTINGS["mopo"], "rollout_length": mopo_h, "mopo_penalty": mopo_c}
    assert mopo["real_ratio"] == 0.05 and mopo["sac"]["lr_actor"] == 3e-4
    paper_h, paper_lam = paper_hyperparameters("hopper", "medium-replay")
    for requested in ({}, {"method": {"algo": "domain"}}):
        assert run_defaults(hopper, requested) == {
            "method": {"rollout_length": paper_h, "cql_lambda": paper_lam}
        }
    combo = run_defaults(hopper, {"method": {"algo": "combo"}})["method"]
    assert combo["cql_lambda"] == 0.5 and combo["rollout_length"] == 5  # Kit's hopper-mr β, H
    assert combo["penalty_states"] == "mix" and combo["num_next_actions"] == 10
    assert combo["sac"] == {
        "backup_entropy": False,
        "actor_hidden": [256, 256, 256],
        "critic_hidden": [256, 256, 256],
    }
    # a field another layer names (the smoke profile's sizes, a --set) is left to it
    asked = {"method": {"algo": "combo", "cql_lambda": "1", "sac": {"critic_hidden": [64, 64]}}}
    named = run_defaults(hopper, asked)["method"]
    assert "cql_lambda" not in named and "critic_hidden" not in named["sac"]
    assert named["sac"]["actor_hidden"] == [256, 256, 256]
    toy = {"dataset": ("make-dataset-toy", {})}
    assert run_defaults(toy, {"method": {"algo": "mopo"}}) == {"method": PUBLISHED_SETTINGS["mopo"]}
    assert run_defaults(toy, {}) == {}
    ant = {"dataset": ("import-dataset", {"env": "ant", "level": "medium"})}
    ant_mopo = {"method": PUBLISHED_SETTINGS["mopo"]}  # MOPO never ran ant: no H, c
    assert run_defaults(ant, {"method": {"algo": "mopo"}}) == ant_mopo


def test_the_graphs_baselines_plan_as_published_and_the_profiles_sizes_win(tmp_path) -> None:
    """Table 2's COMBO and MOPO nodes get their published settings and per-dataset weights;
    the smoke profile's 64-unit networks win over COMBO's 3 × 256; the same-engine ablation
    keeps DOMAIN's settings (the project's host resolves the cpu profile's precision: auto)."""
    pipeline = Pipeline(load_pipeline(find_graph()), Store(tmp_path / "store"), PROJECT)

    def method(node: str, profile: str):
        return next(p for p in pipeline.plan(node, profile) if p.node == node).params.method

    combo = method("t2-combo-hopper-medium-replay-s0", "cpu")
    assert (combo.penalty_states, combo.num_next_actions, combo.cql_lambda) == ("mix", 10, 0.5)
    assert not combo.sac.backup_entropy and combo.sac.critic_hidden == (256, 256, 256)
    assert method("t2-combo-hopper-medium-replay-s0", "smoke").sac.critic_hidden == (64, 64)
    mopo = method("t2-mopo-walker2d-medium-expert-s1", "cpu")
    assert (mopo.real_ratio, mopo.mopo_members, mopo.mopo_penalty) == (0.05, "all", 2.0)
    assert (mopo.sac.lr_actor, mopo.sac.target_entropy, mopo.rollout_length) == (3e-4, -3.0, 1)
    ablation = method("t2-domain-omega-uniform-hopper-medium-s0", "cpu")
    assert (ablation.omega_mode, ablation.omega_at_mode, ablation.penalty_states) == (
        "uniform",
        "state",
        "model",
    )
    assert ablation.sac.backup_entropy and ablation.num_next_actions == 0


def test_the_probes_final_metric_leaves_out_the_untrained_discriminators_record() -> None:
    """The first record's probe measured untrained discriminators (``probe_disc_step`` 0): the
    run's final Spearman is over the others; records of runs without a probe are kept."""
    from domain_pipe.agents.model_based_trainer import final_metric

    log = [
        {"probe_disc_step": 0, "true_error_spearman": 0.9},
        {"probe_disc_step": 100, "true_error_spearman": 0.1},
        {"probe_disc_step": 200, "true_error_spearman": 0.3},
    ]
    assert final_metric(trained_records(log), "true_error_spearman", 5) == pytest.approx(0.2)
    assert final_metric(log, "true_error_spearman", 5) == pytest.approx(1.3 / 3)
    assert trained_records([{"step": 1}, {"step": 2}]) == [{"step": 1}, {"step": 2}]


# --------------------------------------------------------------------------- omega oracle


def test_oracle_is_refused_at_planning_where_no_env_has_true_dynamics() -> None:
    """run_defaults (planning) refuses ``omega: oracle`` on a dataset whose env has no true
    dynamics, before anything runs; the MuJoCo tasks and the toy plan."""
    from domain_pipe.core.errors import UserError

    oracle = {"method": {"omega": "oracle"}}
    for upstream in (("import-dataset", {"env": ""}), ("import-dataset", {"env": "Ant-v5"})):
        with pytest.raises(UserError, match="--omega oracle needs the env's true dynamics"):
            run_defaults({"dataset": upstream}, oracle)
    for upstream in (
        ("make-dataset-toy", {}),
        ("make-dataset-mujoco", {"env": "hopper", "level": "medium"}),
        ("make-dataset-random", {"env": "halfcheetah"}),
        ("import-dataset", {"env": "walker2d", "level": "medium"}),
    ):
        run_defaults({"dataset": upstream}, oracle)  # no error
    run_defaults({"dataset": ("import-dataset", {"env": ""})}, {"method": {"omega": "kl"}})


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (["--env", "toy", "--omega", "oracle", "--omega-at", "batch"], ("--omega-at", "oracle")),
        (["--dataset", "{odd}", "--omega", "oracle"], ("--env",)),
    ],
    ids=["oracle-at-batch", "oracle-on-a-dataset-of-no-env"],
)
def test_oracle_refusals_exit_2_with_one_line(
    tmp_path, run_cli, write_random_d4rl, argv, needles
) -> None:
    """Through the CLI every train-policy dataset has a known env (or the command refuses it
    first, as here: dims of no env); the oracle's own refusal is run_defaults' (above)."""
    odd = write_random_d4rl(tmp_path / "odd" / "mine.hdf5", 5, 2, n=12, episode=6)
    store = tmp_path / "store"
    args = [str(odd) if a == "{odd}" else a for a in argv]
    result = run_cli("train-policy", *args, "--store", str(store), "--dry-run")
    assert result.code == 2, (result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), result.stderr
    assert all(needle in lines[0] for needle in needles), lines[0]
    assert not (store / "train-policy").exists()
