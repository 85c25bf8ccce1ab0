"""Small stand-ins for the learned dynamics (``ModelEnvLike``) and a true env for the agent tests.

``LinearModelEnv``: s' = A s + B a + offset·[s_0 > 0] + σ ε, r = −‖s‖² / o + 0.1·a_0, terminal once
some |s'_i| > ``terminal_bound``. Its ``model`` reports E members whose log-variances differ (for
MOPO's max over members). ``LinearGymEnv`` is the same system (offset 0) as a gymnasium env.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor


def linear_system(obs_dim: int, act_dim: int, seed: int = 0) -> tuple[Tensor, Tensor]:
    """A stable random (A (o, o), B (a, o)) pair for row-vector states: s' = s A + a B."""
    g = torch.Generator().manual_seed(seed)
    a_matrix = 0.8 * torch.eye(obs_dim) + 0.1 * torch.randn(obs_dim, obs_dim, generator=g)
    b_matrix = 0.3 * torch.randn(act_dim, obs_dim, generator=g)
    return a_matrix, b_matrix


class LinearModelEnv:
    """A Gaussian linear "ensemble" with an optional offset in the region s_0 > 0.

    Args:
        obs_dim, act_dim: sizes of s and a.
        noise_std: σ of the transition noise (every member's next-state std).
        offset: added to every next-state dim where s_0 > 0 (0 → the true system).
        num_members: E; member e has log-variance log σ² + 0.1·e.
        terminal_bound: terminal once max |s'| exceeds it.
    """

    def __init__(
        self,
        obs_dim: int = 3,
        act_dim: int = 2,
        noise_std: float = 0.1,
        offset: float = 0.0,
        num_members: int = 3,
        terminal_bound: float = 3.0,
        seed: int = 0,
    ) -> None:
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.a_matrix, self.b_matrix = linear_system(obs_dim, act_dim, seed)
        self.noise_std, self.offset, self.terminal_bound = noise_std, offset, terminal_bound
        self.num_members = num_members
        self.elites = list(range(num_members - 1))  # the last member is not an elite

    def mean_next(self, obs: Tensor, act: Tensor) -> Tensor:
        """E[s' | s, a]. Args: obs (*, o), act (*, a). Returns: (*, o)."""
        shift = self.offset * (obs[..., :1] > 0).float()  # (*, 1)
        return obs @ self.a_matrix + act @ self.b_matrix + shift

    def reward(self, obs: Tensor, act: Tensor) -> Tensor:
        """Args: obs (*, o), act (*, a). Returns: (*,)."""
        return -obs.square().mean(dim=-1) + 0.1 * act[..., 0]

    def model(self, obs: Tensor, act: Tensor) -> tuple[Tensor, Tensor]:
        """Means and log-variances of [Δs, r] for every member: each (E, N, o+1)."""
        mean = torch.cat(
            [self.mean_next(obs, act) - obs, self.reward(obs, act)[..., None]], dim=-1
        )  # (N, o+1)
        base = 2.0 * math.log(self.noise_std)
        logvar = torch.stack(
            [torch.full_like(mean, base + 0.1 * e) for e in range(self.num_members)]
        )
        return mean.expand(self.num_members, *mean.shape), logvar

    def step(
        self, obs: Tensor, act: Tensor, generator: torch.Generator
    ) -> tuple[Tensor, Tensor, Tensor]:
        """(N, o), (N, a) → next_obs (N, o), reward (N,), done (N,) bool."""
        next_obs = self.sample_next_states(obs, act, 1, generator)[0]
        done = next_obs.abs().amax(dim=-1) > self.terminal_bound
        return next_obs, self.reward(obs, act), done

    def next_state_noise(
        self, num_pairs: int, num_samples: int, generator: torch.Generator
    ) -> dict[str, Tensor]:
        """The draws of ``next_states``: ``normal`` (m, N, o)."""
        return {"normal": torch.randn((num_samples, num_pairs, self.obs_dim), generator=generator)}

    def next_states(self, obs: Tensor, act: Tensor, noise: dict[str, Tensor]) -> Tensor:
        """m draws of s' from given noise. Returns: (m, N, o)."""
        return self.mean_next(obs, act) + self.noise_std * noise["normal"]

    def sample_next_states(
        self, obs: Tensor, act: Tensor, num_samples: int, generator: torch.Generator
    ) -> Tensor:
        """m draws of s'. Returns: (m, N, o)."""
        return self.next_states(obs, act, self.next_state_noise(len(obs), num_samples, generator))

    def rollout(
        self, policy, start_obs: Tensor, horizon: int, generator: torch.Generator
    ) -> dict[str, Tensor]:
        """Fixed-shape H-step rollout; ``alive`` (H, N) marks steps taken before any termination."""
        obs, alive = start_obs, torch.ones(len(start_obs), dtype=torch.bool)
        steps: dict[str, list[Tensor]] = {
            k: []
            for k in (
                "observations",
                "actions",
                "rewards",
                "next_observations",
                "terminals",
                "alive",
            )
        }
        for _ in range(horizon):
            act = policy(obs)
            next_obs, reward, done = self.step(obs, act, generator)
            for name, value in zip(steps, (obs, act, reward, next_obs, done, alive)):
                steps[name].append(value)
            alive = alive & ~done
            obs = next_obs
        return {name: torch.stack(values) for name, values in steps.items()}


class LinearGymEnv(gym.Env):
    """The true linear system as a gymnasium env with ``episode_length`` steps (deterministic
    given the seed)."""

    def __init__(
        self, obs_dim: int = 3, act_dim: int = 2, episode_length: int = 10, seed: int = 0
    ) -> None:
        self.system = LinearModelEnv(obs_dim, act_dim, seed=seed)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32)
        self.episode_length = episode_length
        self._obs, self._t = np.zeros(obs_dim, np.float32), 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._obs = self.np_random.uniform(-1, 1, self.observation_space.shape).astype(np.float32)
        self._t = 0
        return self._obs.copy(), {}

    def step(self, action):
        obs, act = (
            torch.as_tensor(self._obs)[None],
            torch.as_tensor(action, dtype=torch.float32)[None],
        )
        reward = float(self.system.reward(obs, act)[0])
        mean = self.system.mean_next(obs, act)[0].numpy()
        self._obs = (mean + 0.1 * self.np_random.standard_normal(mean.shape)).astype(np.float32)
        self._t += 1
        return self._obs.copy(), reward, False, self._t >= self.episode_length, {}


def linear_dataset(size: int = 2000, obs_dim: int = 3, act_dim: int = 2, seed: int = 0):
    """Offline transitions of the true system from uniform states and actions (episodes of 10
    rows)."""
    from domain_pipe.data.batch import TransitionBatch

    g = torch.Generator().manual_seed(seed + 1)
    system = LinearModelEnv(obs_dim, act_dim, seed=seed)
    obs = torch.rand(size, obs_dim, generator=g) * 2 - 1
    act = torch.rand(size, act_dim, generator=g) * 2 - 1
    next_obs, reward, _ = system.step(obs, act, g)
    timeouts = np.zeros(size, dtype=bool)
    timeouts[9::10] = True
    return TransitionBatch(
        obs.numpy(),
        act.numpy(),
        reward.numpy(),
        next_obs.numpy(),
        np.zeros(size, dtype=bool),
        timeouts,
        np.arange(0, size, 10, dtype=np.int64),
        source="memory:linear",
    )
