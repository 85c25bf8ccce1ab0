"""Dataset summaries and env-dimension checks (docs/design.md §2.1, last bullet)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from domain_pipe.core.errors import UserError
from domain_pipe.envs.registry import ENV_SPECS, env_from_name, known_env_names

if TYPE_CHECKING:
    from domain_pipe.data.batch import TransitionBatch

# (obs_dim, act_dim) of each env: a view of the registry.
ENV_DIMS: dict[str, tuple[int, int]] = {n: (s.obs_dim, s.act_dim) for n, s in ENV_SPECS.items()}


def describe(batch: TransitionBatch, env: str | None) -> dict[str, Any]:
    """Summary dict: ``transitions, episodes, obs_dim, act_dim, returns{mean,std,min,max},
    normalized_score, source``. Returns cover complete episodes only (ending in a terminal or
    timeout flag); with none complete every return value is None. ``normalized_score`` is
    the mean return normalised (docs/design.md §2.2), None without an env, without reference returns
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
        from domain_pipe.data.scores import normalized_score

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
    if key not in ENV_SPECS:
        raise UserError(f"unknown env '{env}'; known envs: {', '.join(known_env_names())}")
    obs_dim, act_dim = ENV_DIMS[key]
    if (batch.obs_dim, batch.act_dim) != (obs_dim, act_dim):
        raise UserError(
            f"dataset {batch.source}: obs/action dims {batch.obs_dim}/{batch.act_dim} "
            f"do not match env '{key}' ({obs_dim}/{act_dim})"
        )


def dataset_env(batch: TransitionBatch, given: str | None, named: str | None) -> str:
    """The env a user's dataset is for: ``given`` (``--env``), else the env its name names, else
    the one env whose dims match; the dims must fit the env chosen.

    Raises:
        UserError: the dims do not fit, or nothing tells the env (no ``--env``, no env in the
            name, dims that fit several envs or none).
    """
    if given is not None:
        try:
            check_dims(batch, given)
        except UserError as e:
            raise UserError(f"--env {given}: {e}") from None
        return env_from_name(given)
    if named is not None:
        check_dims(batch, named)
        return env_from_name(named)
    dims = (batch.obs_dim, batch.act_dim)
    fits = [name for name, env_dims in ENV_DIMS.items() if env_dims == dims]
    if len(fits) == 1:
        return fits[0]
    which = f"fit {' and '.join(fits)}" if fits else "fit no known env"
    raise UserError(
        f"dataset {batch.source}: cannot tell its env (its name names none, obs/action dims "
        f"{dims[0]}/{dims[1]} {which}); give --env ({', '.join(known_env_names())})"
    )
