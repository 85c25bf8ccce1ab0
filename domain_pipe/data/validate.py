"""Dataset summaries and env-dimension checks (SPEC §4.1, last bullet)."""

from __future__ import annotations

from typing import Any

from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.scores import env_from_name, normalized_score
from domain_pipe.errors import UserError

# (obs_dim, act_dim) of each env (gymnasium v5 MuJoCo tasks and D4RL v2 agree); no gym import.
ENV_DIMS: dict[str, tuple[int, int]] = {
    "hopper": (11, 3),
    "halfcheetah": (17, 6),
    "walker2d": (17, 6),
    "toy": (1, 1),
}


def describe(batch: TransitionBatch, env: str | None) -> dict[str, Any]:
    """Summary dict: ``transitions, episodes, obs_dim, act_dim, returns{mean,std,min,max},
    normalized_score, source``. Returns cover complete episodes only (ending in a terminal or
    timeout flag); with none complete every return value is None. ``normalized_score`` is
    the mean return normalised (SPEC §4.2), None without an env, without reference returns
    (the toy MDP) or without complete episodes."""
    returns = batch.episode_returns(complete_only=True)
    if len(returns):
        stats = {
            "mean": float(returns.mean()),
            "std": float(returns.std()),
            "min": float(returns.min()),
            "max": float(returns.max()),
        }
    else:
        stats = {"mean": None, "std": None, "min": None, "max": None}
    score = None
    if env is not None and stats["mean"] is not None:
        score = normalized_score(env, stats["mean"])
    return {
        "transitions": len(batch),
        "episodes": batch.num_episodes,
        "obs_dim": batch.obs_dim,
        "act_dim": batch.act_dim,
        "returns": stats,
        "normalized_score": score,
        "source": batch.source,
    }


def check_dims(batch: TransitionBatch, env: str) -> None:
    """Raise :class:`UserError` (one line) if the batch's obs/action widths don't match ``env``
    (a base env or any name :func:`env_from_name` understands) or the env is unknown."""
    key = env_from_name(env)
    if key not in ENV_DIMS:
        raise UserError(f"unknown env '{env}': expected one of {sorted(ENV_DIMS)}")
    obs_dim, act_dim = ENV_DIMS[key]
    if (batch.obs_dim, batch.act_dim) != (obs_dim, act_dim):
        raise UserError(
            f"dataset {batch.source}: obs/action dims {batch.obs_dim}/{batch.act_dim} "
            f"do not match env '{key}' ({obs_dim}/{act_dim})"
        )
