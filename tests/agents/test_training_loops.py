"""The schedules of the two training loops, with the gradient update replaced by a cheap fake
(as d3rlpy's fit_tester does): ``train_offline`` (rollout, eval and checkpoint cadence, the
metric window, crash/resume, a shorter then a longer run, refused resumes) and ``train_online``
(random steps, update cadence, evaluations, snapshots, checkpoints at episode ends, resume).

The fakes draw their metrics from the run's torch generator, so an exact resume must restore
the RNG and the metric window as the real loop does; that the real update's state (weights,
optimisers) resumes bit-for-bit is tested by one short end-to-end run in test_model_based.py
and test_online.py.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from model_env_fakes import LinearGymEnv, LinearModelEnv, linear_dataset

from domain_pipe.agents import model_based_trainer, online
from domain_pipe.agents.evaluation import evaluation_seeds
from domain_pipe.agents.model_based_config import ModelBasedConfig
from domain_pipe.agents.online_config import OnlineSACConfig, online_sac_defaults
from domain_pipe.agents.sac import SAC
from domain_pipe.agents.sac_config import SACConfig
from domain_pipe.agents.seed_stack import SeedStack
from domain_pipe.agents.trainer import CHECKPOINT_NAME, Checkpointer
from domain_pipe.core.errors import StageError, UserError

OBS, ACT = 3, 2
SEED = 11


class _Interrupt(Exception):
    """Simulated crash raised from the progress callback."""


class Recorder:
    """The loop's events in order: ``("step", n)`` from the progress callback after step n, and
    what the fakes saw in between (each event belongs to the step whose progress follows it)."""

    def __init__(self, crash_at: int | None = None):
        self.events: list[tuple] = []
        self.checkpoints: list[int] = []  # the step of every checkpoint written
        self.crash_at = crash_at

    def progress(self, step: int, total: int, info: dict) -> None:
        self.events.append(("step", step, total))
        if step == self.crash_at:
            raise _Interrupt

    def per_step(self) -> dict[str, list[int]]:
        """{event kind: [the step it belongs to, once per event]}; ``steps``: every step."""
        out: dict[str, list[int]] = defaultdict(list)
        pending: list[str] = []
        for kind, *rest in self.events:
            if kind == "step":
                out["steps"].append(rest[0])
                for name in pending:
                    out[name].append(rest[0])
                pending = []
            else:
                pending.append(kind)
        return dict(out)

    def of(self, kind: str) -> list[tuple]:
        return [e[1:] for e in self.events if e[0] == kind]


@pytest.fixture
def recorder(monkeypatch: pytest.MonkeyPatch):
    """A factory of Recorders; checkpoints of every loop are recorded by the current one."""
    current: list[Recorder] = []
    real_save = Checkpointer.save

    def save(self, state: dict) -> None:
        current[-1].checkpoints.append(int(state["step"]))
        real_save(self, state)

    monkeypatch.setattr(Checkpointer, "save", save)

    def make(crash_at: int | None = None) -> Recorder:
        current.append(Recorder(crash_at))
        return current[-1]

    return make


# --------------------------------------------------------------------------- train_offline

SMALL = ModelBasedConfig(
    disc_hidden=16,
    disc_batch_size=24,
    rollout_batch=40,
    rollout_length=3,
    sac=SACConfig(actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=32),
)
OFFLINE = replace(
    SMALL,
    total_steps=12,
    rollout_every=4,
    eval_every=3,
    checkpoint_every=5,
    eval_episodes=2,
    score_last_evals=2,
)


@pytest.fixture
def offline_fakes(monkeypatch: pytest.MonkeyPatch):
    """Replace the (stacked) update by a draw from each seed's generator; record every update,
    rollout and evaluation (the real ones run: rollouts fill the model buffer, episodes run in
    the linear env)."""
    state = {"recorder": None, "stack_sizes": []}

    def train_step(self, offline_buffer, model_buffers, model_env, generators):
        state["stack_sizes"].append(len(generators))
        value = torch.stack([torch.rand((), generator=g) for g in generators])  # (S,)
        state["recorder"].events.extend(("update", float(v)) for v in value)
        return {"q_mean": value, "td_loss": 2 * value, "not_logged": value}

    real_collect = model_based_trainer.collect_rollouts
    real_evaluate = model_based_trainer.evaluate_policy

    def collect_rollouts(agent, model_env, offline_buffer, model_buffer, generator, *probe):
        state["recorder"].events.append(("rollout", len(model_buffer)))
        return real_collect(agent, model_env, offline_buffer, model_buffer, generator, *probe)

    def evaluate_policy(agent, env, seeds, *args, **kwargs):
        state["recorder"].events.append(("eval", list(seeds)))
        return real_evaluate(agent, env, seeds, *args, **kwargs)

    monkeypatch.setattr(SeedStack, "train_step", train_step)
    monkeypatch.setattr(model_based_trainer, "collect_rollouts", collect_rollouts)
    monkeypatch.setattr(model_based_trainer, "evaluate_policy", evaluate_policy)

    def run(workdir: Path, rec: Recorder, config: ModelBasedConfig = OFFLINE, seed: int = SEED):
        state["recorder"] = rec
        return model_based_trainer.train_offline(
            config,
            linear_dataset(400, OBS, ACT),
            LinearModelEnv(OBS, ACT, offset=0.3),
            lambda: LinearGymEnv(OBS, ACT),
            workdir,
            seed,
            progress=rec.progress,
            env_name="hopper",
        )

    def run_seeds(workdirs: list[Path], seeds: list[int], rec: Recorder, log=None):
        """``train_offline_seeds``. Returns: the results, the seeds per stacked step."""
        state["recorder"], state["stack_sizes"] = rec, []
        results = model_based_trainer.train_offline_seeds(
            OFFLINE,
            linear_dataset(400, OBS, ACT),
            LinearModelEnv(OBS, ACT, offset=0.3),
            lambda: LinearGymEnv(OBS, ACT),
            workdirs,
            seeds,
            progress=rec.progress,
            env_name="hopper",
            log=log,
        )
        return results, state["stack_sizes"]

    run.seeds = run_seeds
    return run


def test_offline_schedule_of_rollouts_updates_evals_and_checkpoints(
    tmp_path, recorder, offline_fakes
) -> None:
    rec = recorder()
    result = offline_fakes(tmp_path, rec)
    at = rec.per_step()
    assert at["steps"] == list(range(1, 13)) and {t for _, t in rec.of("step")} == {12}
    assert at["update"] == list(range(1, 13))  # one update per step
    assert at["rollout"] == [1, 5, 9]  # before the updates of steps 1, 5, 9: every 4 steps
    assert [n for (n,) in rec.of("rollout")][0] == 0  # the first fills an empty buffer
    assert at["eval"] == [3, 6, 9, 12]
    assert [s for (s,) in rec.of("eval")] == [evaluation_seeds(SEED, k, 2) for k in (1, 2, 3, 4)]
    assert rec.checkpoints == [5, 10, 12]  # every 5 steps, and the end (a longer run goes on)
    assert result.steps == 12 and result.resumed_at == 0

    # each record averages the updates of its window, then the window restarts
    drawn = [v for (v,) in rec.of("update")]
    assert [r["step"] for r in result.eval_log] == [3, 6, 9, 12]
    for k, record in enumerate(result.eval_log):
        window = drawn[3 * k : 3 * k + 3]
        assert record["q_mean"] == pytest.approx(sum(window) / 3, rel=1e-6)
        assert record["td_loss"] == pytest.approx(2 * sum(window) / 3, rel=1e-6)
        assert record["penalty"] is None and "not_logged" not in record  # not an update metric
        assert len(record["returns"]) == 2 and "rollout_reward_mean" in record
    lines = (tmp_path / "eval.jsonl").read_text().splitlines()
    assert [json.loads(line) for line in lines] == result.eval_log
    last_two = [r["return_mean"] for r in result.eval_log[-2:]]
    assert result.final_return == pytest.approx(sum(last_two) / 2)
    summary = json.loads((tmp_path / "result.json").read_text())
    assert summary["steps"] == 12 and summary["final_score"] == result.final_score
    saved = torch.load(tmp_path / CHECKPOINT_NAME, weights_only=True)
    assert saved["step"] == 12 and saved["metric_count"] == 0  # the window closed at 12


def test_offline_crash_then_resume_replays_from_the_checkpoint(
    tmp_path, recorder, offline_fakes
) -> None:
    reference = offline_fakes(tmp_path / "ref", recorder())
    with pytest.raises(_Interrupt):
        offline_fakes(tmp_path / "run", recorder(crash_at=7))
    saved = torch.load(tmp_path / "run" / CHECKPOINT_NAME, weights_only=True)
    assert saved["step"] == 5 and saved["metric_count"] == 2  # steps 4 and 5 of the 2nd window

    rec = recorder()
    resumed = offline_fakes(tmp_path / "run", rec)
    at = rec.per_step()
    assert resumed.resumed_at == 5 and resumed.steps == 12
    assert at["steps"] == list(range(6, 13)) and at["update"] == list(range(6, 13))
    assert at["rollout"] == [9] and at["eval"] == [6, 9, 12] and rec.checkpoints == [10, 12]
    # the restored window, RNG and model buffer make the same records as the uninterrupted run
    assert resumed.eval_log == reference.eval_log
    assert (tmp_path / "run" / "eval.jsonl").read_text() == (
        tmp_path / "ref" / "eval.jsonl"
    ).read_text()
    assert resumed.final_score == reference.final_score
    assert torch.equal(
        resumed.model_buffer.state_dict()["data"]["observations"],
        reference.model_buffer.state_dict()["data"]["observations"],
    )


def test_offline_shorter_run_then_longer_run_and_a_finished_run(
    tmp_path, recorder, offline_fakes
) -> None:
    reference = offline_fakes(tmp_path / "ref", recorder())
    rec = recorder()
    first = offline_fakes(tmp_path / "run", rec, replace(OFFLINE, total_steps=7))
    assert first.steps == 7 and [r["step"] for r in first.eval_log] == [3, 6]
    assert rec.checkpoints == [5, 7]  # mid-window at the end, so that a longer run continues

    rec = recorder()
    longer = offline_fakes(tmp_path / "run", rec)
    at = rec.per_step()
    assert longer.resumed_at == 7 and at["update"] == list(range(8, 13))
    assert at["rollout"] == [9] and at["eval"] == [9, 12] and rec.checkpoints == [10, 12]
    assert longer.eval_log == reference.eval_log and longer.final_score == reference.final_score

    rec = recorder()
    again = offline_fakes(tmp_path / "run", rec)  # already finished: nothing runs
    assert again.resumed_at == 12 and again.steps == 12 and rec.per_step() == {}
    assert again.eval_log == reference.eval_log


def _same_run(got, want) -> None:
    """Two results of one seed: the same steps and evaluation log (the fake's metrics and the
    real episodes)."""
    assert got.steps == want.steps
    assert got.eval_log == want.eval_log


def test_offline_seeds_step_together_and_each_is_its_lone_run(
    tmp_path, recorder, offline_fakes
) -> None:
    results, sizes = offline_fakes.seeds([tmp_path / "s3", tmp_path / "s11"], [3, SEED], recorder())
    assert sizes == [2] * OFFLINE.total_steps  # both seeds in every stacked step
    for seed, result in zip((3, SEED), results):
        assert json.loads((result.workdir / "result.json").read_text())["seed"] == seed
        lone = offline_fakes(tmp_path / f"lone{seed}", recorder(), seed=seed)
        _same_run(result, lone)
    assert results[0].eval_log != results[1].eval_log  # each seed draws from its own generator


def test_offline_seeds_resumed_at_different_steps_catch_up_then_stack(
    tmp_path, recorder, offline_fakes
) -> None:
    with pytest.raises(_Interrupt):
        offline_fakes(tmp_path / "s11", recorder(crash_at=7))  # checkpoint at step 5
    said: list[str] = []
    results, sizes = offline_fakes.seeds(
        [tmp_path / "s3", tmp_path / "s11"], [3, SEED], recorder(), log=said.append
    )
    assert sizes == [1] * 5 + [2] * 7  # seed 3 alone up to seed 11's step, then both
    assert [r.resumed_at for r in results] == [0, 5]
    assert said == [f"seed {SEED}: resumed from its checkpoint at step 5 of 12"]  # the user is told
    _same_run(results[1], offline_fakes(tmp_path / "lone", recorder()))


def test_offline_seeds_must_be_distinct(tmp_path, recorder, offline_fakes) -> None:
    with pytest.raises(ValueError, match="distinct seeds"):
        offline_fakes.seeds([tmp_path / "a", tmp_path / "b"], [1, 1], recorder())


def test_offline_resume_refuses_a_different_run(tmp_path, recorder, offline_fakes) -> None:
    offline_fakes(tmp_path, recorder(), replace(OFFLINE, total_steps=4))
    with pytest.raises(StageError, match="cql_lambda"):
        offline_fakes(tmp_path, recorder(), replace(OFFLINE, cql_lambda=0.5))
    with pytest.raises(StageError, match="seed"):
        offline_fakes(tmp_path, recorder(), seed=SEED + 1)
    with pytest.raises(StageError, match="past total_steps=3"):
        offline_fakes(tmp_path, recorder(), replace(OFFLINE, total_steps=3))
    rec = recorder()  # the budget fields may change
    more = offline_fakes(tmp_path, rec, replace(OFFLINE, total_steps=6, checkpoint_every=2))
    assert more.resumed_at == 4 and rec.checkpoints == [6]


# --------------------------------------------------------------------------- train_online

ONLINE = OnlineSACConfig(
    total_steps=60,
    start_steps=20,
    updates_per_step=2,
    eval_every=25,
    eval_episodes=2,
    snapshot_steps=(15,),
    checkpoint_every=12,
    sac=replace(online_sac_defaults(), actor_hidden=(8, 8), critic_hidden=(8, 8), batch_size=8),
)  # toy env: every episode is 10 steps long


@pytest.fixture
def online_fakes(monkeypatch: pytest.MonkeyPatch):
    """Replace SAC's update by a draw from the run's generator; record updates, the agent's
    (stochastic) actions and evaluations."""
    state = {"recorder": None}
    real_act, real_evaluate = SAC.act, online.evaluate_policy

    def update(self, batch, generator):
        assert batch["observations"].shape[0] == self.config.batch_size
        state["recorder"].events.append(("update", float(torch.rand((), generator=generator))))
        return {"q_mean": torch.zeros(())}

    def act(self, obs, deterministic=False, *args, **kwargs):
        if not deterministic:
            state["recorder"].events.append(("act",))
        return real_act(self, obs, deterministic, *args, **kwargs)

    def evaluate_policy(agent, env, seeds, *args, **kwargs):
        state["recorder"].events.append(("eval", list(seeds)))
        return real_evaluate(agent, env, seeds, *args, **kwargs)

    monkeypatch.setattr(SAC, "update", update)
    monkeypatch.setattr(SAC, "act", act)
    monkeypatch.setattr(online, "evaluate_policy", evaluate_policy)

    def run(workdir: Path, rec: Recorder, config: OnlineSACConfig = ONLINE, seed: int = SEED):
        state["recorder"] = rec
        return online.train_online(config, "toy", workdir, seed, progress=rec.progress)

    return run


def test_online_schedule_of_actions_updates_evals_snapshots_and_checkpoints(
    tmp_path, recorder, online_fakes
) -> None:
    rec = recorder()
    result = online_fakes(tmp_path, rec)
    at = rec.per_step()
    assert at["steps"] == list(range(1, 61))
    assert at["act"] == list(range(21, 61))  # uniform random actions for the first 20 steps
    assert at["update"] == [s for s in range(20, 61) for _ in range(2)]  # 2 per step from 20
    assert at["eval"] == [25, 50]
    assert [s for (s,) in rec.of("eval")] == [evaluation_seeds(SEED, k, 2) for k in (1, 2)]
    assert [r["step"] for r in result.eval_log] == [25, 50]
    assert all(r["lengths"] == [10, 10] for r in result.eval_log)
    # at the first episode end once 12 steps have passed since the last checkpoint
    assert rec.checkpoints == [20, 40, 60]
    assert [e[0] for e in result.episode_log] == list(range(10, 61, 10))
    assert sorted(result.snapshots) == [15, 60] and result.replay_counts == {15: 15, 60: 60}
    assert all(path.is_file() for path in result.snapshots.values())
    assert result.steps == 60 and len(result.replay) == 60
    assert result.replay.to_transition_batch().num_episodes == 6
    summary = json.loads((tmp_path / "result.json").read_text())
    assert summary["snapshots"] == {"15": "snapshot_15.pt", "60": "snapshot_60.pt"}


def test_online_updates_wait_for_a_full_batch_and_snapshots_at_evals(
    tmp_path, recorder, online_fakes
) -> None:
    config = replace(
        ONLINE,
        total_steps=40,
        start_steps=5,
        updates_per_step=1,
        snapshot_at_evals=True,
        sac=replace(ONLINE.sac, batch_size=16),
    )
    rec = recorder()
    result = online_fakes(tmp_path, rec, config)
    at = rec.per_step()
    assert at["act"] == list(range(6, 41))  # the policy acts from step 6
    assert at["update"] == list(range(16, 41))  # once the replay holds a batch
    assert sorted(result.snapshots) == [15, 25, 40]  # snapshot_steps, the eval at 25, the end


def test_online_crash_then_resume_replays_the_steps_since_the_checkpoint(
    tmp_path, recorder, online_fakes
) -> None:
    reference = online_fakes(tmp_path / "ref", recorder())
    with pytest.raises(_Interrupt):
        online_fakes(tmp_path / "run", recorder(crash_at=45))
    saved = torch.load(tmp_path / "run" / CHECKPOINT_NAME, weights_only=True)
    assert saved["step"] == 40 and saved["episode_log"][-1][0] == 40

    rec = recorder()
    resumed = online_fakes(tmp_path / "run", rec)
    at = rec.per_step()
    assert at["steps"] == list(range(41, 61)) and at["act"] == list(range(41, 61))
    assert at["update"] == [s for s in range(41, 61) for _ in range(2)]
    assert at["eval"] == [50] and rec.checkpoints == [60]
    assert resumed.eval_log == reference.eval_log
    assert resumed.episode_log == reference.episode_log
    assert resumed.replay_counts == reference.replay_counts
    for name in ("observations", "actions", "rewards"):
        assert torch.equal(
            resumed.replay.state_dict()["data"][name], reference.replay.state_dict()["data"][name]
        ), name


def test_online_shorter_run_then_longer_run(tmp_path, recorder, online_fakes) -> None:
    reference = online_fakes(tmp_path / "ref", recorder())
    rec = recorder()
    first = online_fakes(tmp_path / "run", rec, replace(ONLINE, total_steps=33))
    assert first.steps == 33 and sorted(first.snapshots) == [15, 33]
    assert rec.checkpoints == [20]  # mid-episode at 33: no checkpoint there

    rec = recorder()
    longer = online_fakes(tmp_path / "run", rec)
    assert rec.per_step()["steps"] == list(range(21, 61))  # replays from the checkpoint at 20
    assert longer.eval_log == reference.eval_log
    assert longer.episode_log == reference.episode_log
    assert longer.replay_counts == reference.replay_counts == {15: 15, 60: 60}


def test_online_resume_refuses_a_different_run(tmp_path, recorder, online_fakes) -> None:
    short = replace(ONLINE, total_steps=25)
    online_fakes(tmp_path, recorder(), short)
    with pytest.raises(StageError, match="seed"):
        online_fakes(tmp_path, recorder(), short, seed=SEED + 1)
    with pytest.raises(StageError, match="start_steps"):
        online_fakes(tmp_path, recorder(), replace(short, start_steps=10))


@pytest.fixture
def scripted_returns(monkeypatch: pytest.MonkeyPatch):
    """Evaluation k (1, 2, ...) returns ``returns[k - 1]`` for every episode; a target score
    is a return on the toy env (which has no D4RL reference returns)."""

    def script(returns: list[float]) -> None:
        rounds = iter(returns)

        def evaluate_policy(agent, env, seeds, *args, **kwargs):
            value = next(rounds)
            return [value] * len(seeds), [10] * len(seeds)

        monkeypatch.setattr(online, "evaluate_policy", evaluate_policy)
        monkeypatch.setattr(online, "score_return", lambda env, score: score)

    return script


def test_online_stops_at_the_evaluation_where_the_level_reaches_the_target(
    tmp_path, recorder, online_fakes, scripted_returns
) -> None:
    # level = mean of the last 2 evaluations: 1, 2.5, 3.5, 5.5 → 4.5 is first reached at the
    # 4th evaluation (step 40), long before the cap
    scripted_returns([1.0, 4.0, 3.0, 8.0, 9.0])
    config = replace(ONLINE, total_steps=200, eval_every=10, target_score=4.5, level_evals=2)
    result = online_fakes(tmp_path, recorder(), config)
    assert result.steps == 40 and [r["step"] for r in result.eval_log] == [10, 20, 30, 40]
    assert max(result.snapshots) == 40 and len(result.replay) == 40


def test_online_runs_to_the_cap_when_the_target_is_never_reached(
    tmp_path, recorder, online_fakes, scripted_returns
) -> None:
    scripted_returns([1.0, 4.0, 3.0, 4.0, 4.0, 4.0])
    config = replace(ONLINE, total_steps=60, eval_every=10, target_score=4.5, level_evals=2)
    result = online_fakes(tmp_path, recorder(), config)
    assert result.steps == 60 and len(result.eval_log) == 6


def test_online_target_needs_reference_returns(tmp_path, recorder, online_fakes) -> None:
    with pytest.raises(UserError, match="reference returns"):
        online_fakes(tmp_path, recorder(), replace(ONLINE, target_score=93.0))
