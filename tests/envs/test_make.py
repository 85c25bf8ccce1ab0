"""Environment construction."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from domain_pipe.core.errors import UserError
from domain_pipe.envs.make import ENV_IDS, make_env
from domain_pipe.envs.toy_env import ToyEnv


@pytest.mark.parametrize(
    ("name", "obs_dim", "act_dim"), [("hopper", 11, 3), ("halfcheetah", 17, 6), ("walker2d", 17, 6)]
)
def test_mujoco_envs(name: str, obs_dim: int, act_dim: int) -> None:
    env = make_env(name)
    assert env.spec.id == ENV_IDS[name]
    assert env.observation_space.shape == (obs_dim,) and env.action_space.shape == (act_dim,)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    assert env.spec.max_episode_steps == 1000


def test_walker2d_uses_d4rl_foot_frictions() -> None:
    model = make_env("walker2d").unwrapped.model
    friction = {
        mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i): model.geom_friction[i, 0]
        for i in range(model.ngeom)
    }
    assert friction["foot_geom"] == pytest.approx(0.9) and friction[
        "foot_left_geom"
    ] == pytest.approx(1.9)


def test_seed_makes_resets_reproducible() -> None:
    first, second = make_env("hopper", seed=3), make_env("hopper", seed=3)
    assert np.array_equal(first.reset()[0], second.reset()[0])
    assert np.array_equal(first.action_space.sample(), second.action_space.sample())
    assert not np.array_equal(
        make_env("hopper", seed=4).reset()[0], make_env("hopper", seed=3).reset()[0]
    )


def test_unknown_env_lists_known_names() -> None:
    with pytest.raises(UserError, match="halfcheetah, hopper, toy, walker2d"):
        make_env("ant")


def test_toy_env() -> None:
    env = make_env("toy", seed=0)
    assert env.observation_space.shape == (1,) and env.action_space.shape == (1,)
    assert isinstance(env, ToyEnv)
