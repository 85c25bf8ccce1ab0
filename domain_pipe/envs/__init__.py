"""The environments: the env-facts registry, termination functions, the toy MDP, ``make_env``."""

from domain_pipe.envs.make import ENV_IDS, ENV_KWARGS, make_env
from domain_pipe.envs.registry import (
    ENV_SPECS,
    MUJOCO_ENVS,
    TOY_ENV,
    EnvSpec,
    get_env_spec,
    known_env_names,
    termination_fn,
)

__all__ = [
    "ENV_IDS",
    "ENV_KWARGS",
    "ENV_SPECS",
    "MUJOCO_ENVS",
    "TOY_ENV",
    "EnvSpec",
    "get_env_spec",
    "known_env_names",
    "make_env",
    "termination_fn",
]
