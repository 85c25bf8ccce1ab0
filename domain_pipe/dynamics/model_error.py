"""Cumulative model error against the true simulator (paper Fig. 4).

Start states come from ``env.reset()`` of the true gymnasium env, so the simulator and the model
start from exactly the same state and no observation -> (qpos, qvel) inversion is needed. (Were
one needed: the v5 MuJoCo observations are qpos[1:] then qvel; x is left out because the
dynamics are invariant to it, and Hopper/Walker2d clip qvel to ±10 in the observation, so the
inversion is lossy there.) The same open-loop actions, chosen by the policy on the TRUE states,
drive both; the model samples each step from one random elite, as in training rollouts.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch

from domain_pipe.dynamics.model_env import ModelEnv


def true_rollouts(
    env: gym.Env, policy: Callable[[np.ndarray], np.ndarray], seeds: list[int], horizon: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll the true env from each reset seed for ``horizon`` steps.

    Returns: states (N, H+1, o), actions (N, H, a), alive (N, H) — step t of start n is real iff
    the episode had not ended before it.
    """
    states, actions, alive = [], [], []
    for seed in seeds:
        obs, _ = env.reset(seed=int(seed))
        traj, acts, live, done = [obs], [], [], False
        for _ in range(horizon):
            act = np.asarray(policy(obs), np.float32)
            live.append(not done)
            if not done:
                obs, _, terminated, truncated, _ = env.step(act)
                done = terminated or truncated
            traj.append(obs)
            acts.append(act)
        states.append(traj)
        actions.append(acts)
        alive.append(live)
    return np.asarray(states, np.float32), np.asarray(actions, np.float32), np.asarray(alive)


@torch.no_grad()
def cumulative_errors(
    model_env: ModelEnv, states: np.ndarray, actions: np.ndarray, generator: torch.Generator
) -> np.ndarray:
    """Σ_{t<=h} ||ŝ_t − s_t||₂ for every start and h = 1..H (open-loop model rollout).

    Args: states (N, H+1, o) true; actions (N, H, a). Returns: (N, H) cumulative errors.
    """
    device = model_env.device
    true = torch.as_tensor(states, device=device)
    acts = torch.as_tensor(actions, device=device)
    predicted = true[:, 0]  # (N, o)
    step_errors = []
    for t in range(acts.shape[1]):
        predicted, _, _ = model_env.step(predicted, acts[:, t], generator)
        step_errors.append((predicted - true[:, t + 1]).norm(dim=-1))  # (N,)
    return torch.stack(step_errors, dim=1).cumsum(dim=1).cpu().numpy()


def error_table(errors: np.ndarray, alive: np.ndarray, horizons: tuple[int, ...]) -> list[dict]:
    """Mean / sample std over the starts whose true episode lasted h steps, for each h in
    ``horizons`` (std NaN below 2 starts)."""
    rows = []
    for h in horizons:
        keep = alive[:, :h].all(axis=1)
        values = errors[keep, h - 1]
        rows.append(
            {
                "horizon": h,
                "mean": float(values.mean()) if len(values) else float("nan"),
                "std": float(values.std(ddof=1)) if len(values) > 1 else float("nan"),
                "starts": int(keep.sum()),
            }
        )
    return rows
