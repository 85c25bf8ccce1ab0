"""Build the true environments the paper evaluates in: gymnasium's v5 MuJoCo tasks and the toy MDP.

Ids, kwargs and every other env fact come from ``domain_pipe.envs.registry``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from domain_pipe.envs.registry import ENV_SPECS, TOY_ENV, get_env_spec, known_env_names
from domain_pipe.envs.toy_env import ToyEnv

__all__ = ["ENV_IDS", "ENV_KWARGS", "TOY_ENV", "known_env_names", "make_env"]

# Views of the registry, for modules that only need the MuJoCo ids / kwargs.
ENV_IDS: dict[str, str] = {n: s.gym_id for n, s in ENV_SPECS.items() if s.gym_id is not None}
ENV_KWARGS: dict[str, dict[str, Any]] = {
    n: dict(s.kwargs) for n, s in ENV_SPECS.items() if s.kwargs
}


def make_env(name: str, seed: int | None = None) -> gym.Env:
    """Construct an environment by its short name.

    Args:
        name: ``hopper``, ``halfcheetah``, ``walker2d`` or ``toy``.
        seed: if given, seeds the env's reset RNG (via one ``reset(seed=seed)``) and its
            action/observation spaces, so later ``reset()`` calls without a seed are reproducible.

    Returns:
        The environment, with gymnasium's default wrappers (TimeLimit of 1000 steps for MuJoCo).

    Raises:
        UserError: unknown name.
    """
    spec = get_env_spec(name)
    env = gym.make(spec.gym_id, **spec.kwargs) if spec.is_mujoco else ToyEnv()
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
        env.observation_space.seed(seed)
    return env
