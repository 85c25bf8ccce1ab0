"""The gymnasium env of the paper's toy MDP; its dynamics and reward are ``domain_pipe.envs.toy``
(kept free of gymnasium, so the toy dataset's params import no env library)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from domain_pipe.envs.toy import TOY_EPISODE_LENGTH, toy_next_state


class ToyEnv(gym.Env):
    """Gymnasium env of the toy MDP: Box(-1, 1, (1,)) observations and actions."""

    metadata = {"render_modes": []}

    def __init__(self, episode_length: int = TOY_EPISODE_LENGTH):
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.episode_length = episode_length
        self._state = np.zeros(1)
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._state = self.np_random.uniform(-1.0, 1.0, size=1)
        self._t = 0
        return self._state.astype(np.float32), {}

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(1), -1.0, 1.0)
        reward = float(self._state[0])
        self._state = toy_next_state(a, self.np_random)
        self._t += 1
        truncated = self._t >= self.episode_length
        return self._state.astype(np.float32), reward, False, truncated, {}
