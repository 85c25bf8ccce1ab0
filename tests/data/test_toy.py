"""The toy MDP of paper §5 / Table 4 (docs/design.md §2.5): dynamics, gymnasium env, offline
dataset."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from domain_pipe.data.toy import ToyDataConfig, generate_toy_dataset
from domain_pipe.envs.toy import toy_mean, toy_next_state, toy_std
from domain_pipe.envs.toy_env import ToyEnv

# --------------------------------------------------------------------------- Table 4


@pytest.mark.parametrize(
    "a, mu",
    [
        (-1.0, 1.2),  # -a + 0.2
        (-0.8, 1.0),
        (-0.6, 0.8),  # second interval: 5(a+0.4)^2 + 0.6 (continuous with the first)
        (-0.4, 0.6),  # its minimum
        (-0.2, 0.8),  # third interval: -5a^2 + 1
        (0.0, 1.0),
        (0.2, 0.8),  # fourth interval: 10(a-0.4)^2 + 0.4
        (0.4, 0.4),  # its minimum
        (0.6, 0.8),  # fifth interval: a + 0.2
        (1.0, 1.2),
        (0.5, 0.5),
        (-0.9, 1.1),
    ],
)
def test_mean_matches_table_4(a: float, mu: float) -> None:
    assert toy_mean(a) == pytest.approx(mu, abs=1e-12)


@pytest.mark.parametrize(
    "a, sigma",
    [
        (-1.0, 0.06),
        (-0.61, 0.06),
        (-0.6, 0.04),
        (-0.4, 0.04),
        (-0.21, 0.04),  # [-0.6, -0.2): the boundary belongs to the right
        (-0.2, 0.02),
        (0.0, 0.02),
        (0.19, 0.02),
        (0.2, 0.04),
        (0.59, 0.04),
        (0.6, 0.06),
        (1.0, 0.06),  # [0.6, 1] includes 1
    ],
)
def test_std_matches_table_4_including_boundaries(a: float, sigma: float) -> None:
    assert toy_std(a) == sigma


def test_mean_and_std_are_vectorised() -> None:
    a = np.array([[-1.0, 0.0], [0.4, 1.0]])
    np.testing.assert_allclose(toy_mean(a), [[1.2, 1.0], [0.4, 1.2]])
    np.testing.assert_array_equal(toy_std(a), [[0.06, 0.02], [0.04, 0.06]])


def test_next_state_follows_mu_sigma_and_is_clipped() -> None:
    rng = np.random.default_rng(0)
    for a, mu, sigma in [(0.4, 0.4, 0.04), (-0.4, 0.6, 0.04), (0.0, 1.0, 0.02)]:
        s = toy_next_state(np.full(20000, a), rng)
        assert s.min() >= -1.0 and s.max() <= 1.0
        if a != 0.0:  # mu = 1 at a = 0: half the samples are clipped to 1
            assert s.mean() == pytest.approx(mu, abs=3e-3) and s.std() == pytest.approx(
                sigma, rel=0.05
            )
        else:
            assert np.mean(s == 1.0) == pytest.approx(0.5, abs=0.02)


# --------------------------------------------------------------------------- the gymnasium env


def test_env_passes_gymnasiums_checker() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        check_env(ToyEnv(), skip_render_check=True)


def test_env_reward_is_the_current_state_and_episodes_truncate() -> None:
    env = ToyEnv(episode_length=4)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs) and info == {}
    for t in range(1, 5):
        nxt, reward, terminated, truncated, _ = env.step(np.array([0.4], dtype=np.float32))
        assert reward == pytest.approx(float(obs[0]), abs=1e-6)  # R(s, a) = s, not s'
        assert env.observation_space.contains(nxt)
        assert terminated is False and truncated is (t == 4)
        obs = nxt
    obs_a, _ = env.reset(seed=11)
    obs_b, _ = ToyEnv().reset(seed=11)
    np.testing.assert_array_equal(obs_a, obs_b)


def test_env_clips_out_of_range_actions() -> None:
    env = ToyEnv()
    env.reset(seed=0)
    s, *_ = env.step(np.array([5.0]))  # treated as a = 1: mu = 1.2, clipped to 1
    assert s[0] == 1.0


# --------------------------------------------------------------------------- the dataset


@pytest.fixture(scope="module")
def data():
    return generate_toy_dataset(ToyDataConfig(), np.random.default_rng(0))


def test_dataset_shape_and_episode_structure(data) -> None:
    n, length = 1000, 10
    assert len(data) == n and data.obs_dim == 1 and data.act_dim == 1
    assert data.observations.dtype == np.float32 and data.actions.dtype == np.float32
    np.testing.assert_array_equal(data.episode_starts, np.arange(0, n, length))
    np.testing.assert_array_equal(np.flatnonzero(data.timeouts), np.arange(length - 1, n, length))
    assert not data.terminals.any()
    for s, e in data.episode_bounds():  # s_{t+1} is the s' of step t within an episode
        np.testing.assert_array_equal(
            data.observations[s + 1 : e], data.next_observations[s : e - 1]
        )
    # ...and not across episode boundaries (a fresh s0 each time)
    assert not np.array_equal(
        data.observations[length::length], data.next_observations[length - 1 : -1 : length]
    )


def test_dataset_values(data) -> None:
    assert np.all(np.abs(data.actions) <= 1.0)
    assert np.all(np.abs(data.observations) <= 1.0) and np.all(
        np.abs(data.next_observations) <= 1.0
    )
    np.testing.assert_array_equal(data.rewards, data.observations[:, 0])
    assert data.actions.std() == pytest.approx(0.35, abs=0.03)
    assert abs(data.actions.mean()) < 0.05
    assert data.source == "generated:toy"


def test_behaviour_policy_and_dynamics_on_a_large_sample() -> None:
    big = generate_toy_dataset(ToyDataConfig(transitions=200_000), np.random.default_rng(1))
    a, s_next = big.actions[:, 0].astype(np.float64), big.next_observations[:, 0]
    clipped = np.clip(np.random.default_rng(2).normal(0, 0.35, 2_000_000), -1, 1)
    assert a.std() == pytest.approx(clipped.std(), abs=0.003)  # N(0, 0.35) clipped to [-1, 1]
    z = (s_next - toy_mean(a)) / toy_std(a)
    unclipped = toy_mean(a) + 4 * toy_std(a) < 1.0
    assert unclipped.sum() > 10_000
    assert z[unclipped].mean() == pytest.approx(0.0, abs=0.02)
    assert z[unclipped].std() == pytest.approx(1.0, abs=0.02)
    starts = big.observations[big.episode_starts, 0]
    assert starts.min() >= -1 and starts.max() <= 1 and abs(starts.mean()) < 0.02  # s0 ~ U[-1, 1]
    assert starts.std() == pytest.approx(1 / np.sqrt(3), abs=0.01)


def test_last_partial_episode_ends_with_a_timeout() -> None:
    d = generate_toy_dataset(
        ToyDataConfig(transitions=25, episode_length=10), np.random.default_rng(0)
    )
    np.testing.assert_array_equal(d.episode_starts, [0, 10, 20])
    np.testing.assert_array_equal(np.flatnonzero(d.timeouts), [9, 19, 24])


def test_same_seed_same_data_other_seed_other_data(data) -> None:
    again = generate_toy_dataset(ToyDataConfig(), np.random.default_rng(0))
    other = generate_toy_dataset(ToyDataConfig(), np.random.default_rng(1))
    for name in (
        "observations",
        "actions",
        "rewards",
        "next_observations",
        "timeouts",
        "terminals",
    ):
        np.testing.assert_array_equal(getattr(again, name), getattr(data, name))
    assert not np.array_equal(other.actions, data.actions)
    assert not np.array_equal(other.observations, data.observations)
