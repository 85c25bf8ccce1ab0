"""Online SAC in a gymnasium env, with exact resume, actor snapshots and an eval log.

Resume design: checkpoints are written only at *episode boundaries* (at the first episode end
after every ``checkpoint_every`` steps, so at most one episode, ≤ 1000 steps, late). A MuJoCo
env's state cannot be restored bit-for-bit, but at a boundary there is none to restore: every
training episode starts with ``env.reset(seed=...)`` drawn from the run's python RNG, and env
steps are deterministic. So a resumed run replays the steps after the last checkpoint and ends
bit-for-bit equal (weights, replay, eval log, snapshots) to an uninterrupted run on the same
device. Evaluation episodes use seeds derived from (seed, round), never a training RNG.

Files in ``workdir``: ``checkpoint.pt`` (resume state), ``snapshot_<step>.pt`` (actor state
dicts; ``snapshot_<total_steps>.pt`` is the final policy), ``eval.jsonl``, and at the end
``replay.pt`` (the replay buffer, in insertion order) and ``result.json``. Every ``.pt`` file
loads with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import json
import random
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from domain_pipe.agents.checkpoint import atomic_torch_save, atomic_write_text, check_resumable, write_jsonl
from domain_pipe.agents.evaluation import evaluate_policy, evaluation_seeds
from domain_pipe.agents.replay import ReplayBuffer
from domain_pipe.agents.sac import SAC, SACConfig
from domain_pipe.envs.make import make_env
from domain_pipe.errors import StageError, UserError

ProgressCallback = Callable[[int, int, dict], None]
CHECKPOINT_NAME = "checkpoint.pt"
EVAL_LOG_NAME = "eval.jsonl"
REPLAY_NAME = "replay.pt"
RESULT_NAME = "result.json"
_CHECKPOINT_FORMAT = 1
_METRICS_EVERY = 1000  # steps between host syncs of the update metrics (progress info only)
# Fields that may differ between an interrupted run and its resumption.
_RESUME_FREE_FIELDS = frozenset({"total_steps", "snapshot_steps", "checkpoint_every", "replay_capacity"})


def online_sac_defaults() -> SACConfig:
    """SAC as conventionally run online: lr 3e-4 everywhere and the soft (entropy) backup."""
    return SACConfig(lr_actor=3e-4, lr_critic=3e-4, lr_alpha=3e-4, backup_entropy=True)


@dataclass(frozen=True)
class OnlineSACConfig:
    """Budget and schedule of one online SAC run."""

    env: str = "hopper"  # short env name for make_env
    total_steps: int = 1_000_000  # environment steps
    start_steps: int = 10_000  # initial steps with uniform random actions (updates start after)
    batch_size: int = 256  # transitions per gradient step
    updates_per_step: int = 1  # gradient steps per env step once updates started
    eval_every: int = 5_000  # env steps between deterministic evaluations
    eval_episodes: int = 10  # episodes per evaluation
    snapshot_steps: tuple[int, ...] = ()  # steps at which to save the actor (total_steps always)
    checkpoint_every: int = 10_000  # env steps between checkpoints (written at the next episode end)
    seed: int = 0  # seeds every RNG of the run
    replay_capacity: int | None = None  # None → total_steps (never wraps, so medium-replay is exact)
    device: str = "cpu"  # torch device of networks and replay buffer
    sac: SACConfig = field(default_factory=online_sac_defaults)  # agent hyper-parameters

    @classmethod
    def from_dict(cls, values: dict) -> OnlineSACConfig:
        """Inverse of ``dataclasses.asdict``."""
        values = dict(values)
        sac = SACConfig.from_dict(values.pop("sac")) if "sac" in values else online_sac_defaults()
        values["snapshot_steps"] = tuple(values.get("snapshot_steps", ()))
        return cls(**values, sac=sac)


@dataclass
class OnlineResult:
    """What ``train_online`` produced (paths are inside the workdir)."""

    workdir: Path
    steps: int  # env steps done
    eval_log: list[dict]  # one record per evaluation: step, return_mean, return_std, returns, lengths
    snapshots: dict[int, Path]  # step → actor state dict file
    replay_counts: dict[int, int]  # step → transitions in the replay (in order) when the snapshot was taken
    episode_log: list[list[float]]  # [end step, return, length] of every training episode
    replay_path: Path
    agent: SAC
    replay: ReplayBuffer


@dataclass
class _RunState:
    """Everything a checkpoint holds, plus the current episode (never checkpointed mid-episode)."""

    agent: SAC
    replay: ReplayBuffer
    torch_rng: torch.Generator
    numpy_rng: np.random.Generator
    python_rng: random.Random
    step: int = 0
    last_checkpoint_step: int = 0
    eval_log: list[dict] = field(default_factory=list)
    episode_log: list[list[float]] = field(default_factory=list)
    replay_counts: dict[int, int] = field(default_factory=dict)
    obs: np.ndarray | None = None  # None: the next step starts a new episode
    episode_return: float = 0.0
    episode_length: int = 0
    info: dict = field(default_factory=dict)  # last progress info (floats)


def train_online(config: OnlineSACConfig, workdir: Path, progress: ProgressCallback | None = None) -> OnlineResult:
    """Train SAC online, resuming from ``workdir/checkpoint.pt`` when present.

    Args:
        config: the run; ``config.sac`` the agent.
        workdir: scratch directory for checkpoints, snapshots and logs (created).
        progress: called after every env step as ``progress(step, total_steps, info)``.

    Returns: the finished run (agent and replay in memory, files in ``workdir``).
    """
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    env, eval_env = make_env(config.env), make_env(config.env)
    _check_action_space(env)
    state = _initial_state(config, env.observation_space.shape[0], env.action_space.shape[0], workdir)
    _write_eval_log(workdir, state.eval_log)
    while state.step < config.total_steps:
        _train_step(config, state, env, eval_env, workdir)
        if state.obs is None and state.step - state.last_checkpoint_step >= config.checkpoint_every:
            _save_checkpoint(config, state, workdir)
        if progress is not None:
            progress(state.step, config.total_steps, state.info)
    return _finish(config, state, workdir)


def _check_action_space(env: gym.Env) -> None:
    """The actor's tanh outputs (-1, 1): require a [-1, 1] Box action space."""
    space = env.action_space
    if not isinstance(space, gym.spaces.Box) or not (np.all(space.low == -1.0) and np.all(space.high == 1.0)):
        raise UserError(f"online SAC needs a Box action space in [-1, 1], got {space}")


def _new_state(config: OnlineSACConfig, obs_dim: int, act_dim: int) -> _RunState:
    """Fresh agent, empty replay and RNGs seeded from ``config.seed``."""
    device = torch.device(config.device)
    torch_rng = torch.Generator(device=device).manual_seed(config.seed)
    agent = SAC(obs_dim, act_dim, replace(config.sac, batch_size=config.batch_size), torch_rng, device)
    capacity = config.replay_capacity or config.total_steps
    return _RunState(
        agent=agent,
        replay=ReplayBuffer(capacity, obs_dim, act_dim, device),
        torch_rng=torch_rng,
        numpy_rng=np.random.Generator(np.random.PCG64(config.seed)),
        python_rng=random.Random(config.seed),
    )


def _train_step(config: OnlineSACConfig, state: _RunState, env: gym.Env, eval_env: gym.Env, workdir: Path) -> None:
    """One env step (starting an episode if needed), its updates, snapshot and evaluation."""
    if state.obs is None:
        state.obs, _ = env.reset(seed=state.python_rng.getrandbits(31))
        state.episode_return, state.episode_length = 0.0, 0
    if state.step < config.start_steps:
        action = state.numpy_rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
    else:
        action = state.agent.act(state.obs, deterministic=False, generator=state.torch_rng)
    next_obs, reward, terminated, truncated, _ = env.step(action)
    state.replay.add_batch(
        observations=state.obs[None], actions=action[None], rewards=np.array([reward]),
        next_observations=next_obs[None], terminals=np.array([terminated]),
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
    if state.step in config.snapshot_steps:
        _save_snapshot(state, workdir)
    if state.step % config.eval_every == 0:
        _evaluate(config, state, eval_env, workdir)


def _update_agent(config: OnlineSACConfig, state: _RunState) -> None:
    """``updates_per_step`` SAC updates once past ``start_steps``; metrics synced now and then."""
    if state.step < config.start_steps or len(state.replay) < config.batch_size:
        return
    for _ in range(config.updates_per_step):
        metrics = state.agent.update(state.replay.sample(config.batch_size, state.torch_rng), state.torch_rng)
    if state.step % _METRICS_EVERY == 0:
        state.info.update({name: float(value) for name, value in metrics.items()})


def _evaluate(config: OnlineSACConfig, state: _RunState, eval_env: gym.Env, workdir: Path) -> None:
    """Deterministic evaluation round; appends to the log and rewrites ``eval.jsonl``."""
    seeds = evaluation_seeds(config.seed, state.step // config.eval_every, config.eval_episodes)
    returns, lengths = evaluate_policy(state.agent, eval_env, seeds)
    record = {"step": state.step, "return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)),
              "returns": returns, "lengths": lengths}
    state.eval_log.append(record)
    state.info["eval_return"] = record["return_mean"]
    _write_eval_log(workdir, state.eval_log)


def _save_snapshot(state: _RunState, workdir: Path) -> Path:
    """Write ``snapshot_<step>.pt`` (the actor's state dict) and record the replay count."""
    path = workdir / f"snapshot_{state.step}.pt"
    atomic_torch_save(state.agent.actor.state_dict(), path)
    state.replay_counts[state.step] = state.replay.total_added
    return path


def _finish(config: OnlineSACConfig, state: _RunState, workdir: Path) -> OnlineResult:
    """Final snapshot, replay file and ``result.json``."""
    if state.step not in state.replay_counts:
        _save_snapshot(state, workdir)
    replay_path = workdir / REPLAY_NAME
    atomic_torch_save(state.replay.state_dict(), replay_path)
    snapshots = {step: workdir / f"snapshot_{step}.pt" for step in sorted(state.replay_counts)}
    summary = {"steps": state.step, "config": asdict(config), "replay": REPLAY_NAME, "eval_log": EVAL_LOG_NAME,
               "snapshots": {str(s): p.name for s, p in snapshots.items()},
               "replay_counts": {str(s): c for s, c in state.replay_counts.items()}}
    atomic_write_text(json.dumps(summary, indent=2), workdir / RESULT_NAME)
    return OnlineResult(workdir, state.step, state.eval_log, snapshots, dict(state.replay_counts),
                        state.episode_log, replay_path, state.agent, state.replay)


# --------------------------------------------------------------------------------- checkpoints
def _checkpoint_dict(config: OnlineSACConfig, state: _RunState) -> dict:
    """Plain dict of tensors / ints / floats / lists / tuples (``weights_only``-loadable)."""
    return {
        "format": _CHECKPOINT_FORMAT,
        "config": asdict(config),
        "step": state.step,
        "agent": state.agent.state_dict(),
        "replay": state.replay.state_dict(),
        "torch_rng": state.torch_rng.get_state(),
        "numpy_rng": state.numpy_rng.bit_generator.state,
        "python_rng": state.python_rng.getstate(),
        "eval_log": state.eval_log,
        "episode_log": state.episode_log,
        "replay_counts": state.replay_counts,
    }


def _save_checkpoint(config: OnlineSACConfig, state: _RunState, workdir: Path) -> None:
    """Atomically write the resume state (only called at an episode boundary)."""
    if state.obs is not None:
        raise StageError("checkpoints are only exact at episode boundaries")
    state.last_checkpoint_step = state.step
    atomic_torch_save(_checkpoint_dict(config, state), workdir / CHECKPOINT_NAME)


def _initial_state(config: OnlineSACConfig, obs_dim: int, act_dim: int, workdir: Path) -> _RunState:
    """A fresh state, or the one in ``workdir/checkpoint.pt``."""
    state = _new_state(config, obs_dim, act_dim)
    path = workdir / CHECKPOINT_NAME
    if not path.exists():
        return state
    saved = torch.load(path, weights_only=True, map_location=state.agent.device)
    _check_resumable(config, saved)
    state.agent.load_state_dict(saved["agent"])
    state.replay.load_state_dict(saved["replay"])
    state.torch_rng.set_state(saved["torch_rng"].cpu())
    state.numpy_rng.bit_generator.state = saved["numpy_rng"]
    state.python_rng.setstate(saved["python_rng"])
    state.step = state.last_checkpoint_step = int(saved["step"])
    state.eval_log, state.episode_log = list(saved["eval_log"]), list(saved["episode_log"])
    state.replay_counts = dict(saved["replay_counts"])
    return state


def _check_resumable(config: OnlineSACConfig, saved: dict) -> None:
    """The checkpoint must come from the same run (up to budget fields) and not be past its end."""
    check_resumable(saved, asdict(config), _CHECKPOINT_FORMAT, _RESUME_FREE_FIELDS, config.total_steps)


def _write_eval_log(workdir: Path, eval_log: list[dict]) -> None:
    """Rewrite ``eval.jsonl`` from the in-memory log (one JSON object per line)."""
    write_jsonl(eval_log, workdir / EVAL_LOG_NAME)
