"""The simulator's next state from an observation equals the env's own step (so a true-error
diagnostic on MuJoCo is exact), and the x position the observation drops changes nothing."""

from __future__ import annotations

import numpy as np
import pytest

from domain_pipe.core.errors import UserError
from domain_pipe.envs.make import make_env
from domain_pipe.envs.true_dynamics import SimulatorDynamics


def _trajectory(name: str, steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(obs, action, next obs) of a random-action episode's first ``steps`` steps."""
    env = make_env(name, seed=seed)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    rows = []
    for _ in range(steps):
        action = rng.uniform(-1, 1, env.action_space.shape)
        next_obs, _, terminated, truncated, _ = env.step(action)
        rows.append((obs, action, next_obs))
        if terminated or truncated:
            break
        obs = next_obs
    return tuple(np.array(column) for column in zip(*rows))


@pytest.mark.parametrize("name", ["hopper", "halfcheetah", "walker2d"])
def test_the_simulator_from_an_observation_steps_as_the_env_does(name) -> None:
    obs, actions, next_obs = _trajectory(name, 20)
    sim = SimulatorDynamics(name)
    unclipped = ~sim.velocity_clipped(obs)
    assert unclipped.sum() >= 5
    np.testing.assert_allclose(
        sim.next_states(obs[unclipped], actions[unclipped]), next_obs[unclipped], atol=1e-6
    )


def test_the_x_position_does_not_change_the_dynamics() -> None:
    """The env's own state at x and at x + 3 step to the same observation."""
    env = make_env("hopper", seed=1).unwrapped
    env.reset(seed=1)
    qpos, qvel = env.data.qpos.copy(), env.data.qvel.copy()
    action = np.full(env.action_space.shape, 0.3)
    env.set_state(qpos, qvel)
    here = env.step(action)[0]
    shifted = qpos.copy()
    shifted[0] += 3.0
    env.set_state(shifted, qvel)
    np.testing.assert_allclose(env.step(action)[0], here, atol=1e-9)


def test_observed_velocities_at_the_clip_are_flagged() -> None:
    sim = SimulatorDynamics("hopper")
    obs = np.zeros((3, 11))
    obs[1, 7] = 10.0  # a velocity at hopper's ±10 clip
    obs[2, 10] = -10.0
    assert sim.velocity_clipped(obs).tolist() == [False, True, True]
    assert not SimulatorDynamics("halfcheetah").velocity_clipped(np.full((2, 17), 50.0)).any()


def test_the_toy_has_no_simulator_dynamics() -> None:
    with pytest.raises(UserError, match="no simulator dynamics"):
        SimulatorDynamics("toy")
