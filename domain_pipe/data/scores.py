"""D4RL normalised scores (docs/design.md §2.2); the reference returns live in the env registry."""

from __future__ import annotations

from typing import TYPE_CHECKING

from domain_pipe.envs.registry import ENV_SPECS, env_from_name

if TYPE_CHECKING:
    import numpy as np

__all__ = ["REF_RETURNS", "env_from_name", "normalized_score", "score_return"]

# (random, expert) undiscounted returns per env: a view of the registry (D4RL's own table).
REF_RETURNS: dict[str, tuple[float, float]] = {
    name: spec.ref_returns for name, spec in ENV_SPECS.items() if spec.ref_returns is not None
}


def normalized_score(env: str, ret: float | np.ndarray) -> float | np.ndarray | None:
    """``100 * (R - R_random) / (R_expert - R_random)``; ``env`` is a base env or any name that
    :func:`env_from_name` understands. Returns ``None`` for envs without D4RL reference
    returns (the toy MDP): its scores have no normalisation. Arrays map elementwise."""
    spec = ENV_SPECS.get(env_from_name(env))
    if spec is None or spec.ref_returns is None:
        return None
    import numpy as np  # not at import: the stage module that reads this loads for --help

    random_ret, expert_ret = spec.ref_returns
    score = 100.0 * (np.asarray(ret, dtype=np.float64) - random_ret) / (expert_ret - random_ret)
    return float(score) if np.ndim(score) == 0 else score


def score_return(env: str, score: float) -> float | None:
    """The undiscounted return whose normalised score is ``score`` (the inverse of
    :func:`normalized_score`); ``None`` for envs without D4RL reference returns."""
    spec = ENV_SPECS.get(env_from_name(env))
    if spec is None or spec.ref_returns is None:
        return None
    random_ret, expert_ret = spec.ref_returns
    return random_ret + score / 100.0 * (expert_ret - random_ret)
