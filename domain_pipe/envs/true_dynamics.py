"""The true next state of any (observation, action) pair of a MuJoCo task, from the simulator.

gymnasium's v5 hopper, halfcheetah and walker2d observe ``qpos[1:]`` then ``qvel``: only the x
position is dropped, and nothing in these tasks depends on it (the floor is an infinite plane),
so an observation fixes the simulator's state up to x. ``SimulatorDynamics`` sets
``qpos = [0, obs[:nq−1]]`` and ``qvel = obs[nq−1:]`` and steps the env's own physics, which is
exact (``tests/envs/test_true_dynamics.py`` checks it against the env's own step) except where
the observation clipped a velocity: hopper and walker2d observe clip(qvel, −10, 10), so an
observed velocity at ±10 may stand for a faster one (``velocity_clipped`` says where).
"""

from __future__ import annotations

import numpy as np

from domain_pipe.core.errors import UserError
from domain_pipe.envs.make import make_env
from domain_pipe.envs.registry import get_env_spec

# the bound each task clips its observed velocities to (gymnasium v5 ``_get_obs``); None: none
VELOCITY_CLIP = {"hopper": 10.0, "walker2d": 10.0, "halfcheetah": None}


class SimulatorDynamics:
    """The true dynamics of one MuJoCo task at arbitrary observations (one env, reused)."""

    def __init__(self, env_name: str) -> None:
        spec = get_env_spec(env_name)
        if spec.name not in VELOCITY_CLIP:
            raise UserError(f"no simulator dynamics for {env_name!r}: one of {list(VELOCITY_CLIP)}")
        self.env = make_env(spec.name).unwrapped
        self.nq = int(self.env.model.nq)  # qpos size; the observation holds nq − 1 of them
        self.velocity_clip = VELOCITY_CLIP[spec.name]

    def next_states(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """One env step from each pair's state.

        Args: obs (N, o), actions (N, a). Returns: the true next observations (N, o).
        """
        out = np.empty_like(obs, dtype=np.float64)
        for i, (o, a) in enumerate(zip(np.asarray(obs, np.float64), np.asarray(actions))):
            self.env.set_state(np.concatenate([[0.0], o[: self.nq - 1]]), o[self.nq - 1 :])
            out[i] = self.env.step(a)[0]
        return out

    def velocity_clipped(self, obs: np.ndarray) -> np.ndarray:
        """Whether an observed velocity sits at the task's clip (so the true one may exceed it).

        Args: obs (N, o). Returns: (N,) bool (all False for halfcheetah, which clips nothing).
        """
        velocities = np.abs(np.asarray(obs)[:, self.nq - 1 :])
        if self.velocity_clip is None:
            return np.zeros(len(velocities), dtype=bool)
        return (velocities >= self.velocity_clip - 1e-6).any(axis=1)
