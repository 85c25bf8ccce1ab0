"""The offline training loop of DOMAIN / COMBO / MOPO: rollouts, updates, evaluation, resume.

``train_offline`` runs paper Algorithm 1: every ``rollout_every`` steps H-step model rollouts of
the current policy fill the model buffer; every step trains the discriminators (DOMAIN), weighs
the model rows and updates SAC with the method's penalty; every ``eval_every`` steps the policy
is evaluated in the true env. Checkpoints hold the full resume state (agent with optimisers,
model buffer, every RNG, eval log, metric window). Files in ``workdir``: ``checkpoint.pt``,
``eval.jsonl``, ``agent.pt``, ``result.json``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from domain_pipe.agents.discriminator import discriminator_input_stats
from domain_pipe.agents.evaluation import evaluate_policy, evaluation_seeds
from domain_pipe.agents.model_based import ModelBasedAgent
from domain_pipe.agents.model_based_config import ModelBasedConfig
from domain_pipe.agents.oracle import OracleBuffer, TrueNextState
from domain_pipe.agents.penalties import mopo_reward
from domain_pipe.agents.penalty_readings import TRUE_ERROR
from domain_pipe.agents.protocols import Metrics, ModelEnvLike
from domain_pipe.agents.replay import ReplayBuffer
from domain_pipe.agents.seed_stack import SeedStack, seed_slice
from domain_pipe.agents.trainer import (
    CHECKPOINT_NAME,
    EVAL_LOG_NAME,
    Checkpointer,
    EvalLog,
    ProgressCallback,
    RunRNG,
    write_result,
)
from domain_pipe.agents.true_error_probe import TrueErrorProbe
from domain_pipe.core.errors import StageError
from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.scores import normalized_score
from domain_pipe.store.stage import params_dict

__all__ = [
    "CHECKPOINT_NAME",
    "ModelBasedResult",
    "collect_rollouts",
    "final_scores",
    "offline_buffer_from",
    "train_offline",
    "train_offline_seeds",
]

AGENT_NAME = "agent.pt"
_CHECKPOINT_FORMAT = 2  # 2: seed beside the config, device not in it
_RESUME_FREE_FIELDS = frozenset({"total_steps", "checkpoint_every"})
_MOPO_CHUNK = 50_000  # rows per ensemble forward when penalising a rollout's rewards
# Update metrics averaged over each evaluation window and logged (None if absent).
LOGGED_METRICS = (
    "q_mean",
    "target_mean",
    "td_loss",
    "alpha",
    "entropy",
    "actor_loss",
    "penalty",
    "omega_mean",
    "omega_max",
    "omega_entropy",
    "model_error_mean",
    "penalty_states_effective",  # model states the penalty's gradient on Q reaches (issue 22)
    "g_floor_share",  # share of ĝ's pairs at the clip's floor
    "td_weight_mean",
    "disc_accuracy",  # D_sas's (s, a, s') accuracy on the discriminator batch
    "disc_accuracy_sa",  # D_sa's (s, a)
    "disc_loss_sa",  # D_sa's cross-entropy (issue 43: whether (s, a) alone separates the rows)
    "disc_loss_sas",  # D_sas's
)


# -------------------------------------------------------------------------------- buffers, rollouts
def offline_buffer_from(dataset: TransitionBatch, device: torch.device | str) -> ReplayBuffer:
    """The offline dataset as a (never wrapping) ReplayBuffer on ``device``."""
    buffer = ReplayBuffer(len(dataset), dataset.obs_dim, dataset.act_dim, device)
    buffer.add_batch(
        observations=dataset.observations,
        actions=dataset.actions,
        rewards=dataset.rewards,
        next_observations=dataset.next_observations,
        terminals=dataset.terminals,
        timeouts=dataset.timeouts,
    )
    return buffer


@torch.inference_mode()
def mopo_penalised_rewards(
    model_env: ModelEnvLike,
    obs: Tensor,
    act: Tensor,
    rewards: Tensor,
    penalty_coef: float,
    members: str,
) -> Tensor:
    """MOPO rewards r − c·max ‖σ‖ over the ensemble's ``members`` ("all", as MOPO's code
    maximises over every member's output, or "elites"), one ensemble forward per
    ``_MOPO_CHUNK`` rows.

    Args: obs (N, o), act (N, a), rewards (N,). Returns: penalised rewards (N,).
    """
    elites = torch.as_tensor(model_env.elites, dtype=torch.long, device=obs.device)  # (M,)
    penalised = [rewards[:0]]
    for start in range(0, obs.shape[0], _MOPO_CHUNK):
        chunk = slice(start, start + _MOPO_CHUNK)
        _, logvar = model_env.model(obs[chunk], act[chunk])  # (E, n, o+1)
        chosen = logvar if members == "all" else logvar[elites]  # (M, n, o+1)
        penalised.append(mopo_reward(rewards[chunk], chosen, penalty_coef))  # (n,)
    return torch.cat(penalised)  # (N,)


@torch.inference_mode()  # no autograd bookkeeping at all: rollouts only fill the model buffer
def collect_rollouts(
    agent: ModelBasedAgent,
    model_env: ModelEnvLike,
    offline_buffer: ReplayBuffer,
    model_buffer: ReplayBuffer,
    generator: torch.Generator,
    probe: TrueErrorProbe | None = None,
    step: int = 0,
    oracle: TrueNextState | None = None,
) -> Metrics:
    """H-step rollouts of the current policy from random offline states into the model buffer.

    Rows past a termination are dropped (``alive`` mask); MOPO stores penalised rewards.
    ``probe`` (MuJoCo runs with a discriminator) adds how well ℓ sees the model's true error
    on the new rows (each with its rollout step h), measured with the discriminators of
    ``step``, the step the rollout is made at; it draws from its own generator, seeded by
    ``step``. ``oracle`` (``omega="oracle"``) stores each new row's true error ‖ŝ' − s'‖₂ with
    it (the ``OracleBuffer``'s ``true_error``), s' its true next state, and logs their mean
    (``oracle_error_mean``).

    Returns: rollout metrics (detached scalars).
    """
    method = agent.config
    starts = torch.randint(
        0,
        len(offline_buffer),
        (method.rollout_batch,),
        generator=generator,
        device=offline_buffer.device,
    )  # (N,)
    rollout = model_env.rollout(
        agent.rollout_policy(generator),
        offline_buffer.data["observations"][starts],
        method.rollout_length,
        generator,
    )
    alive = rollout["alive"].reshape(-1)  # (H·N,)
    rows = {
        name: rollout[name].flatten(0, 1)[alive]
        for name in ("observations", "actions", "rewards", "next_observations", "terminals")
    }
    metrics: Metrics = {
        "rollout_reward_mean": rows["rewards"].float().mean(),
        "rollout_terminal_rate": rows["terminals"].float().mean(),
    }
    if probe is not None:
        horizon, count = rollout["alive"].shape  # (H, N)
        steps = torch.arange(1, horizon + 1, device=alive.device).repeat_interleave(count)
        probed = {**rows, "horizon": steps[alive]}  # (n,) each row's rollout step h in 1..H
        metrics.update(probe.measure(agent, model_env, probed, step))
    if oracle is not None:
        rows[TRUE_ERROR] = oracle.true_error(
            rows["observations"], rows["actions"], rows["next_observations"]
        )  # (n,)
        metrics["oracle_error_mean"] = rows[TRUE_ERROR].mean()
    if method.algo == "mopo":
        penalised = mopo_penalised_rewards(
            model_env,
            rows["observations"],
            rows["actions"],
            rows["rewards"],
            method.mopo_penalty,
            method.mopo_members,
        )  # (n,)
        metrics["reward_penalty"] = (rows["rewards"] - penalised).mean()
        rows["rewards"] = penalised
    model_buffer.add_batch(**rows, timeouts=torch.zeros_like(rows["terminals"], dtype=torch.bool))
    return metrics


# --------------------------------------------------------------------------------- training loop
@dataclass
class ModelBasedResult:
    """What ``train_offline`` produced (paths inside the workdir)."""

    workdir: Path
    steps: int  # gradient steps done
    eval_log: list[dict]  # one record per evaluation (see ``LOGGED_METRICS``)
    final_score: float | None  # mean normalised score of the last ``score_last_evals`` evals
    final_return: float | None  # mean return of the same evaluations
    agent_path: Path  # ``ModelBasedAgent.load`` reads it
    agent: ModelBasedAgent
    model_buffer: ReplayBuffer
    resumed_at: int = 0  # the step this process resumed from (0: it started fresh)


@dataclass
class _RunState:
    """Everything a checkpoint holds (offline training has no env state to lose mid-run)."""

    agent: ModelBasedAgent
    offline_buffer: ReplayBuffer
    model_buffer: ReplayBuffer
    rng: RunRNG
    eval_log: EvalLog
    step: int = 0
    metric_sums: dict[str, Tensor] = field(default_factory=dict)  # summed since the last eval
    metric_count: int = 0
    rollout_metrics: dict[str, Tensor] = field(default_factory=dict)  # of the latest rollout
    info: dict = field(default_factory=dict)  # last progress info (floats)

    def checkpoint_state(self) -> dict:
        """Plain tensors / numbers / lists / dicts (``weights_only``-loadable)."""
        return {
            "dataset_size": len(self.offline_buffer),
            "step": self.step,
            "agent": self.agent.state_dict(),
            "model_buffer": self.model_buffer.state_dict(),
            **self.rng.state_dict(),
            "eval_log": self.eval_log.records,
            "metric_sums": self.metric_sums,
            "metric_count": self.metric_count,
            "rollout_metrics": self.rollout_metrics,
        }

    def restore(self, saved: dict) -> None:
        """Load a ``checkpoint_state()`` taken on a dataset of the same size."""
        if int(saved["dataset_size"]) != len(self.offline_buffer):
            raise StageError(
                f"checkpoint was written for {saved['dataset_size']} transitions, "
                f"dataset has {len(self.offline_buffer)}"
            )
        self.agent.load_state_dict(saved["agent"])
        self.model_buffer.load_state_dict(saved["model_buffer"])
        self.rng.load_state_dict(saved)
        self.step = int(saved["step"])
        self.eval_log.records = list(saved["eval_log"])
        self.metric_sums, self.metric_count = dict(saved["metric_sums"]), int(saved["metric_count"])
        self.rollout_metrics = dict(saved["rollout_metrics"])


def train_offline(
    config: ModelBasedConfig,
    dataset: TransitionBatch,
    model_env: ModelEnvLike,
    eval_env_factory: Callable[[], gym.Env] | None,
    workdir: Path,
    seed: int,
    device: torch.device | str = "cpu",
    progress: ProgressCallback | None = None,
    env_name: str | None = None,
    compile_update: bool = False,
    precision: str = "fp32",
) -> ModelBasedResult:
    """Train DOMAIN / COMBO / MOPO on ``dataset``, resuming from ``workdir`` when possible: the
    one-seed case of ``train_offline_seeds`` (same arguments, one workdir and seed)."""
    return train_offline_seeds(
        config,
        dataset,
        model_env,
        eval_env_factory,
        [workdir],
        [seed],
        device,
        progress,
        env_name,
        compile_update,
        precision,
    )[0]


@dataclass
class _SeedRun:
    """One seed of a stacked run: its state, its resume file, where it resumed."""

    seed: int
    state: _RunState
    checkpointer: Checkpointer
    resumed_at: int


def train_offline_seeds(
    config: ModelBasedConfig,
    dataset: TransitionBatch,
    model_env: ModelEnvLike,
    eval_env_factory: Callable[[], gym.Env] | None,
    workdirs: Sequence[Path],
    seeds: Sequence[int],
    device: torch.device | str = "cpu",
    progress: ProgressCallback | None = None,
    env_name: str | None = None,
    compile_update: bool = False,
    precision: str = "fp32",
    log: Callable[[str], None] | None = None,
) -> list[ModelBasedResult]:
    """Train S seeds of one run as one stack (``SeedStack``), each resuming from its workdir.

    Every seed has its own agent, generators, model buffer, rollouts, evaluations and
    checkpoint, so each seed's files are those of its run alone (its numbers equal a lone run's
    within float tolerance, ``tests/agents/test_seed_stack.py``). Seeds that resume from
    different steps catch up one group at a time: the seeds furthest behind step together
    until they reach the next ones.

    Args:
        config: the run (all seeds).
        dataset: offline transitions (rollout start states and the offline half of batches),
            one buffer shared by the seeds.
        model_env: the learned dynamics (on ``device``), shared by the seeds.
        eval_env_factory: builds the true env; None skips the episodes (metrics still logged).
        workdirs: seed s's scratch directory (checkpoint, log, final agent) at index s.
        seeds: distinct seeds; each seeds every RNG of its run.
        device: torch device of networks and buffers.
        progress: called after every step as ``progress(step, total_steps, info)``: the step
            of the seeds furthest behind, the first seed's latest evaluation.
        env_name: env or dataset name for the normalised score (None or toy: no normalisation).
        compile_update: ``torch.compile`` the stacked update (``SeedStack.compile_update``).
        precision: "fp32" or "bf16", the forward passes of every update (``core/precision.py``).
        log: called with a line for the user: a seed resumed (and from which step), a compile
            started.

    Returns: each seed's finished run, in the order of ``seeds``.
    """
    if len(set(seeds)) != len(seeds) or len(workdirs) != len(seeds) or not seeds:
        raise ValueError(f"need distinct seeds, one workdir each: {list(seeds)}, {list(workdirs)}")
    # omega oracle: the true next state of every stored model pair (a UserError without one)
    oracle = TrueNextState(env_name) if config.uses_oracle else None
    device = torch.device(device)
    offline_buffer = offline_buffer_from(dataset, device)
    runs = [
        _start_seed(config, dataset, offline_buffer, Path(workdir), seed, device, precision)
        for workdir, seed in zip(workdirs, seeds)
    ]
    say = log or (lambda line: None)
    for run in runs:
        if run.resumed_at:
            say(f"seed {run.seed}: resumed from its checkpoint at step {run.resumed_at} of "
                f"{config.total_steps}")  # fmt: skip
    eval_env = eval_env_factory() if eval_env_factory is not None else None
    probe = (
        TrueErrorProbe(
            env_name, {k: v[: len(offline_buffer)] for k, v in offline_buffer.data.items()}
        )
        if config.uses_discriminator and TrueErrorProbe.applies(env_name, dataset.obs_dim)
        else None
    )  # where ℓ meets the simulator's true error (MuJoCo only)
    stacks: dict[tuple[int, ...], SeedStack] = {}
    while behind := [run for run in runs if run.state.step < config.total_steps]:
        step = min(run.state.step for run in behind)
        group = tuple(i for i, run in enumerate(runs) if run.state.step == step)
        if group not in stacks:
            stacks[group] = SeedStack([runs[i].state.agent for i in group])
            if compile_update:
                say(f"compiling the update of {len(group)} seed(s) with torch.compile (once "
                    "per stack; minutes on a CPU, before the first step)")  # fmt: skip
                stacks[group].compile_update()
        _step_together(config, [runs[i] for i in group], stacks[group], model_env, probe, oracle)
        for i in group:
            _after_step(config, runs[i], eval_env, env_name)
        if progress is not None:
            progress(min(run.state.step for run in runs), config.total_steps, runs[0].state.info)
    results = []
    for run in runs:
        if run.state.step % config.checkpoint_every != 0:  # so that a longer run can continue
            run.checkpointer.save(run.state.checkpoint_state())
        result = _finish(config, run.state, run.state.eval_log.workdir, run.seed)
        results.append(replace(result, resumed_at=run.resumed_at))
    return results


def _start_seed(
    config: ModelBasedConfig,
    dataset: TransitionBatch,
    offline_buffer: ReplayBuffer,
    workdir: Path,
    seed: int,
    device: torch.device,
    precision: str,
) -> _SeedRun:
    """A seed's fresh state, restored from its checkpoint where there is one."""
    workdir.mkdir(parents=True, exist_ok=True)
    checkpointer = Checkpointer(
        workdir,
        {**params_dict(config), "seed": seed, "precision": precision},
        _CHECKPOINT_FORMAT,
        _RESUME_FREE_FIELDS,
    )
    rng = RunRNG.seeded(seed, device)
    state = _RunState(
        agent=_new_agent(config, dataset, rng.torch, device, precision),
        offline_buffer=offline_buffer,
        model_buffer=(OracleBuffer if config.uses_oracle else ReplayBuffer)(
            config.model_buffer_capacity, dataset.obs_dim, dataset.act_dim, device
        ),  # an oracle run's rows carry their true error (in the checkpoint with them)
        rng=rng,
        eval_log=EvalLog(workdir),
    )
    saved = checkpointer.load(config.total_steps, state.agent.device)
    if saved is not None:
        state.restore(saved)
    state.eval_log.write()
    return _SeedRun(seed, state, checkpointer, state.step)


def _step_together(
    config: ModelBasedConfig,
    runs: list[_SeedRun],
    stack: SeedStack,
    model_env: ModelEnvLike,
    probe: TrueErrorProbe | None,
    oracle: TrueNextState | None = None,
) -> None:
    """One gradient step of seeds at the same step: rollouts where due (with the oracle's true
    errors where it is given), then the stacked step; each seed's metrics into its window."""
    for run in runs:
        state = run.state
        if state.step % config.rollout_every == 0:
            state.rollout_metrics = collect_rollouts(
                state.agent,
                model_env,
                state.offline_buffer,
                state.model_buffer,
                state.rng.torch,
                probe,
                state.step,
                oracle,
            )
    metrics = stack.train_step(
        runs[0].state.offline_buffer,
        [run.state.model_buffer for run in runs],
        model_env,
        [run.state.rng.torch for run in runs],
    )
    for index, run in enumerate(runs):
        _accumulate(run.state, seed_slice(metrics, index))
        run.state.step += 1


def _after_step(
    config: ModelBasedConfig, run: _SeedRun, eval_env: gym.Env | None, env_name: str | None
) -> None:
    """Evaluation and checkpoint of a seed, where its step calls for them."""
    if run.state.step % config.eval_every == 0:
        _evaluate(config, run.state, eval_env, env_name, run.seed)
    if run.state.step % config.checkpoint_every == 0:
        run.checkpointer.save(run.state.checkpoint_state())


def _new_agent(
    config: ModelBasedConfig,
    dataset: TransitionBatch,
    generator: torch.Generator,
    device: torch.device,
    precision: str,
) -> ModelBasedAgent:
    """A fresh agent initialised from ``generator`` (discriminator stats from the dataset where
    the config normalises its inputs)."""
    stats = (
        discriminator_input_stats(dataset.observations, dataset.actions, dataset.next_observations)
        if config.disc_normalize
        else None
    )
    return ModelBasedAgent(
        dataset.obs_dim,
        dataset.act_dim,
        config,
        generator,
        device,
        disc_input_stats=stats,
        precision=precision,
    )


def _accumulate(state: _RunState, metrics: Metrics) -> None:
    """Add this step's logged metrics to the window sums (tensor adds, no host sync)."""
    for name in LOGGED_METRICS:
        if name in metrics:
            previous = state.metric_sums.get(name)
            state.metric_sums[name] = (
                metrics[name].detach().clone() if previous is None else previous + metrics[name]
            )
    state.metric_count += 1


def _evaluate(
    config: ModelBasedConfig,
    state: _RunState,
    eval_env: gym.Env | None,
    env_name: str | None,
    seed: int,
) -> None:
    """Deterministic episodes in the true env, one log record, reset of the metric window."""
    returns: list[float] = []
    if eval_env is not None:
        seeds = evaluation_seeds(seed, state.step // config.eval_every, config.eval_episodes)
        returns, _ = evaluate_policy(state.agent, eval_env, seeds)
    return_mean = float(np.mean(returns)) if returns else None
    score = (
        normalized_score(env_name, return_mean) if env_name and return_mean is not None else None
    )
    record = {
        "step": state.step,
        "return_mean": return_mean,
        "return_std": float(np.std(returns)) if returns else None,
        "returns": returns,
        "normalized_score": score,
    }
    count = max(state.metric_count, 1)
    record.update(
        {
            name: float(state.metric_sums[name]) / count if name in state.metric_sums else None
            for name in LOGGED_METRICS
        }
    )
    # the latest rollout's (made at step − rollout_every or earlier: its probe says which);
    # 0-d tensors as numbers (the probe's steps and counts as ints), the probe's per-h as lists
    record.update({name: value.tolist() for name, value in state.rollout_metrics.items()})
    state.eval_log.append(record)
    state.metric_sums, state.metric_count = {}, 0
    state.info.update({k: v for k, v in record.items() if isinstance(v, float)})


def final_scores(eval_log: list[dict], last: int) -> tuple[float | None, float | None]:
    """Mean normalised score and mean return of the last ``last`` evaluations (never the best).

    Returns: (score or None without normalisation, return or None without episodes).
    """
    return final_metric(eval_log, "normalized_score", last), final_metric(
        eval_log, "return_mean", last
    )


def final_metric(eval_log: list[dict], name: str, last: int) -> float | None:
    """The mean of a logged metric over the last ``last`` evaluations (the final score's window);
    None where none of them logged a finite value (a Spearman of constant inputs is NaN)."""
    window = eval_log[-last:] if last > 0 else []
    values = [r[name] for r in window if r.get(name) is not None and np.isfinite(r[name])]
    return float(np.mean(values)) if values else None


def _finish(
    config: ModelBasedConfig, state: _RunState, workdir: Path, seed: int
) -> ModelBasedResult:
    """Agent file and ``result.json``."""
    agent_path = workdir / AGENT_NAME
    state.agent.save(agent_path)
    score, mean_return = final_scores(state.eval_log.records, config.score_last_evals)
    write_result(
        workdir,
        {
            "steps": state.step,
            "config": params_dict(config),
            "seed": seed,
            "final_score": score,
            "final_return": mean_return,
            "eval_log": EVAL_LOG_NAME,
            "agent": AGENT_NAME,
        },
    )
    return ModelBasedResult(
        workdir,
        state.step,
        state.eval_log.records,
        score,
        mean_return,
        agent_path,
        state.agent,
        state.model_buffer,
    )
