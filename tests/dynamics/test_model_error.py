"""Cumulative model error (Fig. 4): true rollouts with an alive mask, exact / offset models, the
table."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import Tensor, nn

from domain_pipe.dynamics.model_env import ModelEnv
from domain_pipe.dynamics.model_error import cumulative_errors, error_table, true_rollouts

OBS_DIM, ACT_DIM = 2, 1
A_MATRIX = np.array([[0.9, 0.1], [-0.2, 0.8]], np.float32)  # s' = s A + a B (row vectors)
B_MATRIX = np.array([[0.3, -0.5]], np.float32)


class LinearEnv(gym.Env):
    """Deterministic s' = s A + a B from s0 ~ U(-1, 1); terminates after ``lifetime(seed)``
    steps."""

    def __init__(self, lifetime=lambda seed: 10**9):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32)
        self.lifetime = lifetime
        self.steps_taken = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._s = self.np_random.uniform(-1, 1, OBS_DIM).astype(np.float32)
        self._t, self._end = 0, self.lifetime(seed)
        return self._s.copy(), {}

    def step(self, action):
        assert self._t < self._end, "stepped after the episode ended"
        self._s = (self._s @ A_MATRIX + np.asarray(action, np.float32) @ B_MATRIX).astype(
            np.float32
        )
        self._t += 1
        self.steps_taken += 1
        return self._s.copy(), 0.0, self._t >= self._end, False, {}


class LinearModel(nn.Module):
    """A zero-variance "ensemble" whose members all predict Δ = s A + a B − s + offset, r = 0."""

    def __init__(self, a_matrix: np.ndarray, b_matrix: np.ndarray, offset: float = 0.0):
        super().__init__()
        self.register_buffer("a_matrix", torch.as_tensor(a_matrix))
        self.register_buffer("b_matrix", torch.as_tensor(b_matrix))
        self.offset = offset
        self.obs_dim = a_matrix.shape[0]

    def forward(
        self, obs: Tensor, act: Tensor, members: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        delta = obs @ self.a_matrix + act @ self.b_matrix - obs + self.offset  # (K, N, o)
        mean = torch.cat([delta, torch.zeros_like(delta[..., :1])], dim=-1)  # (K, N, o + 1)
        k = 1 if members is None else len(members)
        mean = mean.expand(k, *mean.shape[-2:]) if mean.dim() == 2 else mean
        return mean, torch.full_like(mean, -math.inf)  # std 0: every sample is the mean


def _model_env(offset: float = 0.0, a_matrix=A_MATRIX, b_matrix=B_MATRIX) -> ModelEnv:
    return ModelEnv(LinearModel(a_matrix, b_matrix, offset), elites=[0, 1, 2], env_name="toy")


def _policy(obs: np.ndarray) -> np.ndarray:
    return np.tanh(obs[:1] - obs[1:])  # (1,)


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# -- true_rollouts --------------------------------------------------------------------------------
def test_true_rollouts_shapes_and_dtypes() -> None:
    states, actions, alive = true_rollouts(LinearEnv(), _policy, [1, 2, 3, 4], horizon=5)
    assert states.shape == (4, 6, OBS_DIM) and states.dtype == np.float32
    assert actions.shape == (4, 5, ACT_DIM) and actions.dtype == np.float32
    assert alive.shape == (4, 5) and alive.dtype == bool and alive.all()


def test_true_rollouts_follow_the_env_from_its_reset_state() -> None:
    states, actions, _ = true_rollouts(LinearEnv(), _policy, [7], horizon=4)
    start, _ = LinearEnv().reset(seed=7)
    np.testing.assert_array_equal(states[0, 0], start)
    for t in range(4):
        np.testing.assert_allclose(actions[0, t], _policy(states[0, t]), rtol=1e-6)
        np.testing.assert_allclose(
            states[0, t + 1],
            states[0, t] @ A_MATRIX + actions[0, t] @ B_MATRIX,
            rtol=1e-5,
            atol=1e-6,
        )


def test_alive_mask_ends_after_the_terminal_step_and_states_freeze() -> None:
    env = LinearEnv(lifetime=lambda seed: seed)  # seed k: terminal at the k-th step
    states, _, alive = true_rollouts(env, _policy, [1, 3, 9], horizon=5)
    np.testing.assert_array_equal(
        alive,
        [
            [True, False, False, False, False],
            [True, True, True, False, False],
            [True, True, True, True, True],
        ],
    )
    assert env.steps_taken == 1 + 3 + 5  # never stepped after the end
    np.testing.assert_array_equal(states[0, 2:], np.repeat(states[0, 1:2], 4, axis=0))
    np.testing.assert_array_equal(states[1, 4:], np.repeat(states[1, 3:4], 2, axis=0))


def test_true_rollouts_are_repeatable_per_seed() -> None:
    a = true_rollouts(LinearEnv(), _policy, [5, 6], horizon=3)
    b = true_rollouts(LinearEnv(), _policy, [5, 6], horizon=3)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0][0], a[0][1])


# -- cumulative_errors ----------------------------------------------------------------------------
def test_exact_model_has_zero_error() -> None:
    states, actions, _ = true_rollouts(LinearEnv(), _policy, list(range(6)), horizon=7)
    errors = cumulative_errors(_model_env(), states, actions, _gen())
    assert errors.shape == (6, 7)
    assert np.abs(errors).max() < 1e-4


def test_offset_model_error_grows_strictly_with_horizon() -> None:
    states, actions, _ = true_rollouts(LinearEnv(), _policy, list(range(6)), horizon=7)
    errors = cumulative_errors(_model_env(offset=0.05), states, actions, _gen())
    assert errors[:, 0].min() > 0.05 * math.sqrt(OBS_DIM) * 0.99  # one step off by the offset
    assert np.all(np.diff(errors, axis=1) > 0)


def test_offset_error_has_its_known_value() -> None:
    """s' = s (A = I, B = 0) and a model offset c: ŝ_t − s_t = t·c, so Σ_{t<=h} = ‖c‖ h(h+1)/2."""
    eye, zero = np.eye(OBS_DIM, dtype=np.float32), np.zeros((ACT_DIM, OBS_DIM), np.float32)
    horizon, c = 6, 0.1
    starts = np.random.default_rng(0).uniform(-1, 1, (3, 1, OBS_DIM)).astype(np.float32)
    states = np.repeat(starts, horizon + 1, axis=1)  # (3, H+1, o) constant trajectories
    actions = np.zeros((3, horizon, ACT_DIM), np.float32)
    errors = cumulative_errors(_model_env(c, eye, zero), states, actions, _gen())
    h = np.arange(1, horizon + 1)
    expected = c * math.sqrt(OBS_DIM) * h * (h + 1) / 2
    np.testing.assert_allclose(errors, np.broadcast_to(expected, (3, horizon)), rtol=1e-5)


def test_model_is_driven_open_loop_by_the_true_actions() -> None:
    """The model starts at the true s_0 and takes the recorded actions, never the true states."""
    eye, b = np.eye(OBS_DIM, dtype=np.float32), np.array([[1.0, 0.0]], np.float32)
    states = np.zeros((1, 3, OBS_DIM), np.float32)  # the "truth" stays at 0
    actions = np.ones((1, 2, ACT_DIM), np.float32)  # the model moves +1 in dim 0 per step
    errors = cumulative_errors(_model_env(0.0, eye, b), states, actions, _gen())
    np.testing.assert_allclose(errors, [[1.0, 3.0]], rtol=1e-6)  # 1, then 1 + 2


# -- error_table ----------------------------------------------------------------------------------
ERRORS = np.array([[1.0, 2.0, 3.0, 4.0], [3.0, 6.0, 9.0, 12.0], [5.0, 50.0, 500.0, 5000.0]])
ALIVE = np.array(
    [[True, True, True, True], [True, True, False, False], [True, False, False, False]]
)


def test_error_table_has_one_row_per_horizon_in_order() -> None:
    rows = error_table(ERRORS, ALIVE, (4, 1, 2))
    assert [r["horizon"] for r in rows] == [4, 1, 2]
    assert all(set(r) == {"horizon", "mean", "std", "starts"} for r in rows)


def test_error_table_counts_only_starts_alive_through_h() -> None:
    rows = {r["horizon"]: r for r in error_table(ERRORS, ALIVE, (1, 2, 3, 4))}
    assert [rows[h]["starts"] for h in (1, 2, 3, 4)] == [3, 2, 1, 1]
    assert rows[1]["mean"] == pytest.approx(3.0) and rows[1]["std"] == pytest.approx(2.0)
    # a sample std (ddof 1): sqrt(8) from errors 2 and 6, and none of one start
    assert rows[2]["mean"] == pytest.approx(4.0) and rows[2]["std"] == pytest.approx(8**0.5)
    assert rows[3]["mean"] == pytest.approx(3.0) and math.isnan(rows[3]["std"])
    assert rows[4]["mean"] == pytest.approx(4.0)


def test_error_table_without_surviving_starts_is_nan() -> None:
    alive = ALIVE.copy()
    alive[0, 3] = False
    (row,) = error_table(ERRORS, alive, (4,))
    assert row["starts"] == 0 and math.isnan(row["mean"]) and math.isnan(row["std"])


def test_error_table_values_are_plain_python() -> None:
    (row,) = error_table(ERRORS, ALIVE, (2,))
    assert type(row["mean"]) is float and type(row["std"]) is float and type(row["starts"]) is int


def test_terminated_rows_do_not_enter_the_exact_models_table() -> None:
    """After the true episode ends the model keeps moving away from the frozen true state; the
    table must not see those steps (the exact model's error is ~0 on every counted start)."""
    env = LinearEnv(lifetime=lambda seed: seed % 4 + 1)
    seeds = list(range(8))
    states, actions, alive = true_rollouts(env, _policy, seeds, horizon=4)
    errors = cumulative_errors(_model_env(), states, actions, _gen())
    assert errors[~alive.all(axis=1), -1].max() > 1e-2  # dead rows do accumulate error
    rows = error_table(errors, alive, (1, 2, 3, 4))
    assert [r["starts"] for r in rows] == [8, 6, 4, 2]
    assert all(r["mean"] < 1e-4 for r in rows)
