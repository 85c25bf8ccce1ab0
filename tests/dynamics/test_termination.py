"""Termination functions == gymnasium's own ``terminated`` on real states, plus the edge cases."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from domain_pipe.core.errors import UserError
from domain_pipe.envs.make import make_env
from domain_pipe.envs.registry import termination_fn

ACTION_KINDS = ("random", "plus", "minus", "small")  # random, biased forward/backward, near-zero


def _action(kind: str, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    if kind == "random":
        return rng.uniform(-1, 1, shape)
    bias = {"plus": 0.7, "minus": -0.7, "small": 0.0}[kind]
    scale = 0.1 if kind == "small" else 0.3
    return np.clip(bias + scale * rng.standard_normal(shape), -1, 1)


def _real_steps(name: str, steps: int = 150, episodes: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """(next_obs (N, o), terminated (N,)) of every step of several episodes per action kind.

    Steps continue past termination on the unwrapped env, so fallen states (z below the range,
    angle back inside it, ...) are covered too; ``terminated`` is recomputed every step.
    """
    env = make_env(name, seed=0)
    raw, rng = env.unwrapped, np.random.default_rng(0)
    next_obs, terminated = [], []
    for kind, _ in itertools.product(ACTION_KINDS, range(episodes)):
        env.reset()
        for _ in range(steps):
            obs, _, term, _, _ = raw.step(_action(kind, env.action_space.shape, rng))
            next_obs.append(obs)
            terminated.append(term)
    return np.asarray(next_obs), np.asarray(terminated)


def _probe_steps(name: str, z_values, angle_values) -> tuple[np.ndarray, np.ndarray]:
    """One zero-action step from set states around the z / angle bounds (z-only violations)."""
    env = make_env(name, seed=1)
    raw = env.unwrapped
    env.reset()
    next_obs, terminated = [], []
    for z, angle in itertools.product(z_values, angle_values):
        qpos, qvel = raw.init_qpos.copy(), np.zeros_like(raw.init_qvel)
        qpos[1], qpos[2] = z, angle
        raw.set_state(qpos, qvel)
        obs, _, term, _, _ = raw.step(np.zeros(env.action_space.shape))
        next_obs.append(obs)
        terminated.append(term)
    return np.asarray(next_obs), np.asarray(terminated)


CASES = {
    "hopper": (
        (0.5, 0.68, 0.72, 0.9, 1.25, 2.5),
        (-0.3, -0.19, -0.1, 0.0, 0.1, 0.19, 0.3),
        0.7,
        np.inf,
        0.2,
    ),
    "walker2d": (
        (0.6, 0.78, 0.82, 1.25, 1.95, 2.05, 2.5),
        (-1.2, -0.95, 0.0, 0.95, 1.2),
        0.8,
        2.0,
        1.0,
    ),
}


@pytest.mark.parametrize("name", ["hopper", "walker2d"])
def test_matches_gymnasium_on_real_and_probe_states(name: str):
    z_values, angle_values, z_lo, z_hi, angle_max = CASES[name]
    real_obs, real_term = _real_steps(name)
    probe_obs, probe_term = _probe_steps(name, z_values, angle_values)
    obs, term = np.concatenate([real_obs, probe_obs]), np.concatenate([real_term, probe_term])
    done = termination_fn(name)(torch.as_tensor(obs, dtype=torch.float32)).numpy()
    assert done.dtype == bool and done.shape == term.shape
    np.testing.assert_array_equal(done, term)
    # coverage: alive states, and each criterion alone among the dead ones
    z_bad = ~((obs[:, 0] > z_lo) & (obs[:, 0] < z_hi))
    angle_bad = ~(np.abs(obs[:, 1]) < angle_max)
    assert (~term).sum() > 100 and (z_bad & ~angle_bad).sum() > 3 and (angle_bad & ~z_bad).sum() > 3


def test_halfcheetah_real_episodes_never_terminate_and_guard_fires():
    obs, term = _real_steps("halfcheetah", steps=100, episodes=1)
    assert not term.any()
    fn = termination_fn("halfcheetah")
    assert not fn(torch.as_tensor(obs)).any()
    edge = torch.zeros(4, 17)
    edge[1, 5], edge[2, 16], edge[3, 0] = 100.0, float("nan"), -float("inf")
    assert fn(edge).tolist() == [False, True, True, True]


def test_edge_values():
    hop = termination_fn("hopper")
    base = torch.zeros(1, 11)
    base[0, 0] = 1.25
    rows = base.repeat(7, 1)
    rows[1, 0] = 0.7  # z exactly on the bound: unhealthy (strict, like gymnasium)
    rows[2, 1] = 0.2  # angle on the bound
    rows[3, 5] = 100.0  # |s'[1:]| on the bound
    rows[4, 0] = float("inf")  # z = inf: not finite
    rows[5, 3] = float("nan")
    rows[6, 0] = 1e3  # very tall is healthy (z range is (0.7, inf))
    assert hop(rows).tolist() == [False, True, True, True, True, True, False]

    walk = termination_fn("walker2d")
    rows = torch.zeros(5, 17)
    rows[:, 0] = 1.25
    rows[1, 0], rows[2, 1], rows[3, 10], rows[4, 1] = 2.0, -1.0, 100.0, float("nan")
    assert walk(rows).tolist() == [False, True, True, True, True]

    toy = termination_fn("toy")(torch.tensor([[float("nan")], [5.0]]))
    assert toy.tolist() == [False, False]


def test_hopper_velocity_subtlety_is_documented():
    """gymnasium checks unclipped qvel against ±100 but observes clip(qvel, ±10): from the
    observation alone such a state looks healthy (documented in termination.py)."""
    env = make_env("hopper", seed=2)
    raw = env.unwrapped
    env.reset()
    qvel = np.zeros_like(raw.init_qvel)
    qvel[0] = 150.0  # x velocity: part of state_vector()[2:], observed as obs[5] clipped to 10
    raw.set_state(raw.init_qpos.copy(), qvel)
    obs, _, term, _, _ = raw.step(np.zeros(3))
    assert abs(raw.data.qvel[0]) > 100 and term and obs[5] == 10.0 and abs(obs[1]) < 0.2
    assert not termination_fn("hopper")(torch.as_tensor(obs[None])).item()


def test_unknown_env_is_a_user_error():
    with pytest.raises(UserError, match="known"):
        termination_fn("ant")
