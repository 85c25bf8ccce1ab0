"""Online SAC in a gymnasium env, with exact resume, actor snapshots and an eval log.

Resume design: checkpoints are written only at *episode boundaries* (at the first episode end
after every ``checkpoint_every`` steps, so at most one episode, ≤ 1000 steps, late). A MuJoCo
env's state cannot be restored bit-for-bit, but at a boundary there is none to restore: every
training episode starts with ``env.reset(seed=...)`` drawn from the run's python RNG, and env
steps are deterministic. So a resumed run replays the steps after the last checkpoint and ends
bit-for-bit equal (weights, replay, eval log, snapshots) to an uninterrupted run on the same
device. Evaluation episodes use seeds derived from (seed, round), never a training RNG.

Files in ``workdir`` (``agents/trainer.py`` names the shared ones): ``checkpoint.pt`` (resume
state), ``snapshot_<step>.pt`` (actor state dicts; ``snapshot_<total_steps>.pt`` is the final
policy), ``eval.jsonl``, and at the end ``replay.pt`` (the replay buffer, in insertion order) and
``result.json``. Every ``.pt`` file loads with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from domain_pipe.agents.checkpoint import atomic_torch_save
from domain_pipe.agents.evaluation import evaluate_policy, evaluation_seeds
from domain_pipe.agents.online_config import OnlineSACConfig, run_level, target_score_of
from domain_pipe.agents.replay import ReplayBuffer
from domain_pipe.agents.sac import SAC
from domain_pipe.agents.trainer import (
    CHECKPOINT_NAME,
    EVAL_LOG_NAME,
    Checkpointer,
    EvalLog,
    ProgressCallback,
    RunRNG,
    write_result,
)
from domain_pipe.core.errors import StageError, UserError
from domain_pipe.data.scores import score_return
from domain_pipe.envs.make import make_env
from domain_pipe.store.stage import params_dict

__all__ = [
    "CHECKPOINT_NAME",
    "OnlineResult",
    "train_online",
]

REPLAY_NAME = "replay.pt"
_CHECKPOINT_FORMAT = 2  # 2: env and seed beside the config, batch size only in ``sac``
_METRICS_EVERY = 1000  # steps between host syncs of the update metrics (progress info only)
# Fields that may differ between an interrupted run and its resumption.
_RESUME_FREE_FIELDS = frozenset(
    {"total_steps", "snapshot_steps", "checkpoint_every", "replay_capacity"}
)


@dataclass
class OnlineResult:
    """What ``train_online`` produced (paths are inside the workdir)."""

    workdir: Path
    steps: int  # env steps done
    eval_log: list[
        dict
    ]  # one record per evaluation: step, return_mean, return_std, returns, lengths
    snapshots: dict[int, Path]  # step → actor state dict file
    replay_counts: dict[int, int]  # step → transitions in the replay when the snapshot was taken
    episode_log: list[list[float]]  # [end step, return, length] of every training episode
    replay_path: Path
    agent: SAC
    replay: ReplayBuffer


@dataclass
class _RunState:
    """Everything a checkpoint holds, plus the current episode (never checkpointed mid-episode)."""

    agent: SAC
    replay: ReplayBuffer
    rng: RunRNG
    eval_log: EvalLog
    step: int = 0
    last_checkpoint_step: int = 0
    episode_log: list[list[float]] = field(default_factory=list)
    replay_counts: dict[int, int] = field(default_factory=dict)
    obs: np.ndarray | None = None  # None: the next step starts a new episode
    episode_return: float = 0.0
    episode_length: int = 0
    info: dict = field(default_factory=dict)  # last progress info (floats)

    def checkpoint_state(self) -> dict:
        """Plain tensors / numbers / lists (``weights_only``-loadable); only at an episode end."""
        if self.obs is not None:
            raise StageError("checkpoints are only exact at episode boundaries")
        return {
            "step": self.step,
            "agent": self.agent.state_dict(),
            "replay": self.replay.state_dict(),
            **self.rng.state_dict(),
            "eval_log": self.eval_log.records,
            "episode_log": self.episode_log,
            "replay_counts": self.replay_counts,
        }

    def restore(self, saved: dict) -> None:
        """Load a ``checkpoint_state()``."""
        self.agent.load_state_dict(saved["agent"])
        self.replay.load_state_dict(saved["replay"])
        self.rng.load_state_dict(saved)
        self.step = self.last_checkpoint_step = int(saved["step"])
        self.eval_log.records = list(saved["eval_log"])
        self.episode_log = list(saved["episode_log"])
        self.replay_counts = dict(saved["replay_counts"])


def train_online(
    config: OnlineSACConfig,
    env_name: str,
    workdir: Path,
    seed: int,
    device: torch.device | str = "cpu",
    progress: ProgressCallback | None = None,
    precision: str = "fp32",
) -> OnlineResult:
    """Train SAC online in ``env_name``, resuming from ``workdir/checkpoint.pt`` when present.

    Args:
        config: the run; ``config.sac`` the agent.
        env_name: short env name for ``make_env``.
        workdir: scratch directory for checkpoints, snapshots and logs (created).
        seed: seeds every RNG of the run.
        device: torch device of networks and replay buffer.
        progress: called after every env step as ``progress(step, total_steps, info)``.
        precision: "fp32" or "bf16", the forward passes of every update (``core/precision.py``).

    Returns: the finished run (agent and replay in memory, files in ``workdir``).
    """
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    env, eval_env = make_env(env_name), make_env(env_name)
    _check_action_space(env)
    checkpointer = Checkpointer(
        workdir,
        {**params_dict(config), "env": env_name, "seed": seed, "precision": precision},
        _CHECKPOINT_FORMAT,
        _RESUME_FREE_FIELDS,
    )
    target_return = _target_return(config, env_name)
    state = _new_state(config, env, workdir, seed, torch.device(device), precision)
    saved = checkpointer.load(config.total_steps, state.agent.device)
    if saved is not None:
        state.restore(saved)
    state.eval_log.write()
    while state.step < config.total_steps and not _reached(config, state, target_return):
        _train_step(config, state, env, eval_env, workdir, seed)
        if state.obs is None and state.step - state.last_checkpoint_step >= config.checkpoint_every:
            state.last_checkpoint_step = state.step
            checkpointer.save(state.checkpoint_state())
        if progress is not None:
            progress(state.step, config.total_steps, state.info)
    return _finish(config, state, workdir, env_name, seed)


def _target_return(config: OnlineSACConfig, env_name: str) -> float | None:
    """The return that the run's target score names in ``env_name`` (None: no target)."""
    score = target_score_of(config, env_name)
    if score is None:
        return None
    target = score_return(env_name, score)
    if target is None:
        raise UserError(f"online.target_score needs D4RL reference returns; {env_name} has none")
    return target


def _reached(config: OnlineSACConfig, state: _RunState, target_return: float | None) -> bool:
    """Whether the run stops early: its level reached the target at the last evaluation
    (the check runs after every env step; the level changes only at an evaluation)."""
    records = state.eval_log.records
    if target_return is None or len(records) < config.level_evals:
        return False
    return records[-1]["step"] == state.step and run_level(records, config.level_evals) >= (
        target_return
    )


def _check_action_space(env: gym.Env) -> None:
    """The actor's tanh outputs (-1, 1): require a [-1, 1] Box action space."""
    space = env.action_space
    box = isinstance(space, gym.spaces.Box)
    if not box or not (np.all(space.low == -1.0) and np.all(space.high == 1.0)):
        raise UserError(f"online SAC needs a Box action space in [-1, 1], got {space}")


def _new_state(
    config: OnlineSACConfig,
    env: gym.Env,
    workdir: Path,
    seed: int,
    device: torch.device,
    precision: str,
) -> _RunState:
    """Fresh agent, empty replay and RNGs seeded from ``seed``."""
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    rng = RunRNG.seeded(seed, device)
    agent = SAC(obs_dim, act_dim, config.sac, rng.torch, device, precision)
    capacity = config.replay_capacity or config.total_steps
    return _RunState(
        agent=agent,
        replay=ReplayBuffer(capacity, obs_dim, act_dim, device),
        rng=rng,
        eval_log=EvalLog(workdir),
    )


def _train_step(
    config: OnlineSACConfig,
    state: _RunState,
    env: gym.Env,
    eval_env: gym.Env,
    workdir: Path,
    seed: int,
) -> None:
    """One env step (starting an episode if needed), its updates, snapshot and evaluation."""
    if state.obs is None:
        state.obs, _ = env.reset(seed=state.rng.python.getrandbits(31))
        state.episode_return, state.episode_length = 0.0, 0
    if state.step < config.start_steps:
        action = state.rng.numpy.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
    else:
        action = state.agent.act(state.obs, deterministic=False, generator=state.rng.torch)
    next_obs, reward, terminated, truncated, _ = env.step(action)
    state.replay.add_batch(
        observations=state.obs[None],
        actions=action[None],
        rewards=np.array([reward]),
        next_observations=next_obs[None],
        terminals=np.array([terminated]),
        timeouts=np.array([truncated and not terminated]),
    )
    state.step += 1
    state.episode_return += float(reward)
    state.episode_length += 1
    state.obs = next_obs
    if terminated or truncated:
        state.episode_log.append([state.step, state.episode_return, state.episode_length])
        state.info.update(episodes=len(state.episode_log), episode_return=state.episode_return)
        state.obs = None
    _update_agent(config, state)
    evaluating = state.step % config.eval_every == 0
    if state.step in config.snapshot_steps or (evaluating and config.snapshot_at_evals):
        _save_snapshot(state, workdir)
    if evaluating:
        _evaluate(config, state, eval_env, seed)


def _update_agent(config: OnlineSACConfig, state: _RunState) -> None:
    """``updates_per_step`` SAC updates once past ``start_steps``; metrics synced now and then."""
    batch_size = config.sac.batch_size
    if state.step < config.start_steps or len(state.replay) < batch_size:
        return
    for _ in range(config.updates_per_step):
        metrics = state.agent.update(
            state.replay.sample(batch_size, state.rng.torch), state.rng.torch
        )
    if state.step % _METRICS_EVERY == 0:
        state.info.update({name: float(value) for name, value in metrics.items()})


def _evaluate(config: OnlineSACConfig, state: _RunState, eval_env: gym.Env, seed: int) -> None:
    """Deterministic evaluation round; appends to the log (which rewrites ``eval.jsonl``)."""
    seeds = evaluation_seeds(seed, state.step // config.eval_every, config.eval_episodes)
    returns, lengths = evaluate_policy(state.agent, eval_env, seeds)
    record = {
        "step": state.step,
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "returns": returns,
        "lengths": lengths,
    }
    state.eval_log.append(record)
    state.info["eval_return"] = record["return_mean"]


def _save_snapshot(state: _RunState, workdir: Path) -> Path:
    """Write ``snapshot_<step>.pt`` (the actor's state dict) and record the replay count."""
    path = workdir / f"snapshot_{state.step}.pt"
    atomic_torch_save(state.agent.actor.state_dict(), path)
    state.replay_counts[state.step] = state.replay.total_added
    return path


def _finish(
    config: OnlineSACConfig, state: _RunState, workdir: Path, env_name: str, seed: int
) -> OnlineResult:
    """Final snapshot, replay file and ``result.json``."""
    if state.step not in state.replay_counts:
        _save_snapshot(state, workdir)
    replay_path = workdir / REPLAY_NAME
    atomic_torch_save(state.replay.state_dict(), replay_path)
    snapshots = {step: workdir / f"snapshot_{step}.pt" for step in sorted(state.replay_counts)}
    write_result(
        workdir,
        {
            "steps": state.step,
            "config": params_dict(config),
            "env": env_name,
            "seed": seed,
            "replay": REPLAY_NAME,
            "eval_log": EVAL_LOG_NAME,
            "snapshots": {str(s): p.name for s, p in snapshots.items()},
            "replay_counts": {str(s): c for s, c in state.replay_counts.items()},
        },
    )
    return OnlineResult(
        workdir,
        state.step,
        state.eval_log.records,
        snapshots,
        dict(state.replay_counts),
        state.episode_log,
        replay_path,
        state.agent,
        state.replay,
    )
