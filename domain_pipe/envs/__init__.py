"""Gymnasium environment construction (and, later, termination functions and physics perturbation)."""

from domain_pipe.envs.make import ENV_IDS, ENV_KWARGS, TOY_ENV, known_env_names, make_env

__all__ = ["ENV_IDS", "ENV_KWARGS", "TOY_ENV", "known_env_names", "make_env"]
