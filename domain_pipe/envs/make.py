"""Build the true environments the paper evaluates in (and the toy MDP, by delegation).

The MuJoCo tasks are gymnasium's v5 envs. Walker2d uses the old ``walker2d.xml`` asset that
ships with gymnasium, whose foot frictions are 0.9 (right) / 1.9 (left) as in D4RL; the v5
default asset sets both feet to 1.9 (SPEC §4.4).

The toy MDP (SPEC §4.5) lives in ``domain_pipe.data.toy``; ``make_env("toy")`` imports it on
demand and constructs its ``ToyEnv()``, so this module does not depend on it at import.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium as gym

from domain_pipe.errors import UserError

ENV_IDS: dict[str, str] = {
    "hopper": "Hopper-v5",
    "halfcheetah": "HalfCheetah-v5",
    "walker2d": "Walker2d-v5",
}
ENV_KWARGS: dict[str, dict[str, Any]] = {
    "walker2d": {"xml_file": "walker2d.xml"},
}
TOY_ENV = "toy"
_TOY_MODULE = "domain_pipe.data.toy"
_TOY_FACTORY = "ToyEnv"  # zero-argument constructor of a gym.Env


def known_env_names() -> list[str]:
    """The names ``make_env`` accepts, sorted."""
    return sorted([*ENV_IDS, TOY_ENV])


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
    if name == TOY_ENV:
        env = _make_toy_env()
    elif name in ENV_IDS:
        env = gym.make(ENV_IDS[name], **ENV_KWARGS.get(name, {}))
    else:
        raise UserError(f"unknown env {name!r}; known envs: {', '.join(known_env_names())}")
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
        env.observation_space.seed(seed)
    return env


def _make_toy_env() -> gym.Env:
    """Delegate to ``domain_pipe.data.toy.ToyEnv``; a clear error while it is missing."""
    try:
        module = importlib.import_module(_TOY_MODULE)
    except ModuleNotFoundError as exc:
        if exc.name != _TOY_MODULE:
            raise  # a real import error inside the toy module
        raise UserError(f"the toy env is not available: {_TOY_MODULE} is missing") from exc
    factory = getattr(module, _TOY_FACTORY, None)
    if factory is None:
        raise UserError(f"the toy env is not available: {_TOY_MODULE}.{_TOY_FACTORY} is missing")
    return factory()
