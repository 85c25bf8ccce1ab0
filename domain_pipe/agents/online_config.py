"""The budget and schedule of one online SAC run (``OnlineSACConfig``), apart from the trainer
(``agents/online.py``) so that planning a run, which validates its params, imports no torch."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from domain_pipe.agents.sac_config import SACConfig
from domain_pipe.data.checks import ParamError, require_nonnegative, require_positive
from domain_pipe.envs.registry import get_env_spec


def online_sac_defaults() -> SACConfig:
    """SAC as conventionally run online: lr 3e-4 everywhere and the soft (entropy) backup."""
    return SACConfig(lr_actor=3e-4, lr_critic=3e-4, lr_alpha=3e-4)


@dataclass(frozen=True)
class OnlineSACConfig:
    """Budget and schedule of one online SAC run (env, seed and device are run arguments)."""

    total_steps: int = 1_000_000  # environment steps (the cap when target_score is set)
    # stop at the first evaluation where the level reaches this D4RL-normalised score
    # (docs/design.md §2.4); None: run total_steps (or target_level's score)
    target_score: float | None = None
    # "medium": stop at the env's D4RL medium level (envs/registry.py: d4rl_medium), and the
    # medium snapshot is the first to reach it; None: target_score. Not both.
    target_level: str | None = None
    level_evals: int = 3  # evaluations averaged into the level (stop rule, expert return)
    start_steps: int = 10_000  # initial steps with uniform random actions (updates start after)
    updates_per_step: int = 1  # gradient steps per env step once updates started
    eval_every: int = 5_000  # env steps between deterministic evaluations
    eval_episodes: int = 10  # episodes per evaluation
    snapshot_steps: tuple[int, ...] = ()  # steps at which to save the actor (and at the end)
    snapshot_at_evals: bool = False  # also save the actor at every evaluation
    checkpoint_every: int = 10_000  # env steps between checkpoints (at the next episode end)
    replay_capacity: int | None = None  # None: total_steps (never wraps: medium-replay exact)
    sac: SACConfig = field(default_factory=online_sac_defaults)  # agent; its batch_size is used

    def __post_init__(self) -> None:
        require_positive(
            self,
            "total_steps",
            "updates_per_step",
            "eval_every",
            "eval_episodes",
            "level_evals",
            "checkpoint_every",
            "replay_capacity",
        )
        require_nonnegative(self, "start_steps")
        if self.target_score is not None and not math.isfinite(self.target_score):
            raise ParamError("target_score", f"must be a finite score, got {self.target_score}")
        if self.target_level not in (None, "medium"):
            raise ParamError("target_level", f"must be medium or none, got {self.target_level!r}")
        if self.target_level is not None and self.target_score is not None:
            raise ParamError("target_level", "set target_level or target_score, not both")
        if any(s <= 0 for s in self.snapshot_steps):
            raise ParamError("snapshot_steps", f"must be > 0, got {list(self.snapshot_steps)}")


def target_score_of(config: OnlineSACConfig, env: str) -> float | None:
    """The normalised score the run stops at in ``env``: ``target_score``, or the env's D4RL
    medium level when ``target_level`` is "medium" (None: no target)."""
    if config.target_level is None:
        return config.target_score
    medium = get_env_spec(env).d4rl_medium
    if medium is None:
        raise ParamError("target_level", f"{env} has no D4RL medium level")
    return medium


def run_level(eval_log: list[dict], level_evals: int) -> float:
    """The run's level: the mean return of its last ``level_evals`` evaluations."""
    recent = [float(r["return_mean"]) for r in eval_log[-level_evals:]]
    return sum(recent) / len(recent)
