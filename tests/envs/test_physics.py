"""Physics perturbations: gravity and friction scales change the dynamics, persist across
reset(), do not compound, and vanish with a new env."""

from __future__ import annotations

import numpy as np
import pytest

from domain_pipe.core.errors import UserError
from domain_pipe.envs.make import make_env
from domain_pipe.envs.physics import scale_physics


def rollout(env, actions: np.ndarray, seed: int = 0) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    states = [obs]
    for a in actions:
        obs, *_ = env.step(a)
        states.append(obs)
    return np.array(states)


@pytest.fixture
def actions() -> np.ndarray:
    return np.random.default_rng(0).uniform(-1, 1, size=(40, 3)).astype(np.float32)


def test_gravity_changes_the_trajectory_and_persists_across_reset(actions):
    clean = rollout(make_env("hopper"), actions)
    env = scale_physics(make_env("hopper"), gravity=2.0)
    heavy = rollout(env, actions)
    assert not np.allclose(heavy, clean)
    np.testing.assert_array_equal(rollout(env, actions), heavy)  # reset() keeps the model
    np.testing.assert_allclose(env.unwrapped.model.opt.gravity, [0, 0, -2 * 9.81], rtol=1e-6)
    np.testing.assert_array_equal(rollout(make_env("hopper"), actions), clean)  # a new env


def test_friction_changes_the_trajectory_and_scales_do_not_compound(actions):
    env = make_env("hopper")
    base = np.array(env.unwrapped.model.geom_friction[:, 0])
    clean = rollout(env, actions)
    scale_physics(env, friction=0.5)
    scale_physics(env, friction=0.5)  # relative to the model's own values, not compounding
    np.testing.assert_allclose(env.unwrapped.model.geom_friction[:, 0], 0.5 * base)
    assert not np.allclose(rollout(env, actions), clean)
    scale_physics(env, gravity=1.0, friction=1.0)
    np.testing.assert_array_equal(rollout(env, actions), clean)


def test_the_toy_mdp_and_bad_scales_are_refused():
    with pytest.raises(UserError, match="no MuJoCo physics"):
        scale_physics(make_env("toy"), gravity=2.0)
    with pytest.raises(UserError, match="must be > 0"):
        scale_physics(make_env("hopper"), gravity=0.0)
