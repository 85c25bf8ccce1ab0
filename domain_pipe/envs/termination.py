"""True termination functions done(s') on batched next observations (docs/design.md §4).

Env facts: ``domain_pipe.envs.registry`` maps each env to its function (``EnvSpec.termination``).

Every function maps next_obs (N, obs_dim) to done (N,) bool, on any device, with strict
inequalities like gymnasium 1.4's v5 envs (a state exactly on a bound is unhealthy).

Subtleties, checked against ``gymnasium/envs/mujoco/{hopper,walker2d}_v5.py``:
- Observations exclude the x position, so obs = [qpos[1:], clip(qvel, −10, 10)] and obs[0] = z
  (qpos[1]), obs[1] = torso angle (qpos[2]).
- Hopper-v5 ``is_healthy``: ``state_vector()[2:]`` = [qpos[2:], qvel] strictly inside
  (−100, 100), 0.7 < z < ∞, −0.2 < angle < 0.2. ``state_vector()[2:]`` corresponds to obs[1:],
  except that gymnasium tests the *unclipped* velocities while the observation holds them
  clipped to ±10: a step with some |qvel| ≥ 100 (e.g. an x velocity of 150, seen as obs[5] = 10)
  terminates although its observation looks healthy. No function of the observation can see
  that (it does not happen in ordinary episodes; the tests pin it down); on model predictions,
  which are not clipped, the |obs[1:]| < 100 test is the meaningful one. The "all finite" test
  adds z = +inf (gymnasium's z range (0.7, inf) is open, so it agrees).
- Walker2d-v5 ``is_healthy`` tests only 0.8 < z < 2.0 and −1 < angle < 1. docs/design.md §4.4 adds
  |s'| < 100 for every dim, a guard for diverging model rollouts; on real observations it never
  fires (velocities are clipped to ±10, joint angles are bounded), so it agrees with the env.
- HalfCheetah never terminates in gymnasium; our guard (docs/design.md §4.4) ends a model row
  once some |s'| ≥ 100 or a value is not finite.
- The toy MDP never terminates.
NaN anywhere makes a hopper / walker2d / halfcheetah state terminal (every comparison with NaN
is false, as in gymnasium).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

TerminationFn = Callable[[Tensor], Tensor]
STATE_BOUND = 100.0  # |s'| bound of the healthy-state checks (gymnasium's healthy_state_range)


def _all_within(values: Tensor, bound: float = STATE_BOUND) -> Tensor:
    """(N, k) -> (N,): every entry strictly inside (−bound, bound) (False for NaN / inf)."""
    return (values.abs() < bound).all(dim=-1)


def hopper_termination(next_obs: Tensor) -> Tensor:
    """Hopper-v5. Args: next_obs (N, 11). Returns: done (N,) bool."""
    z, angle = next_obs[:, 0], next_obs[:, 1]  # (N,), (N,)
    alive = (
        torch.isfinite(next_obs).all(dim=-1)
        & _all_within(next_obs[:, 1:])
        & (z > 0.7)
        & (angle > -0.2)
        & (angle < 0.2)
    )
    return ~alive


def walker2d_termination(next_obs: Tensor) -> Tensor:
    """Walker2d-v5 plus our |s'| < 100 guard. Args: next_obs (N, 17). Returns: done (N,) bool."""
    z, angle = next_obs[:, 0], next_obs[:, 1]  # (N,), (N,)
    alive = _all_within(next_obs) & (z > 0.8) & (z < 2.0) & (angle > -1.0) & (angle < 1.0)
    return ~alive


def halfcheetah_termination(next_obs: Tensor) -> Tensor:
    """Only our divergence guard: done iff some |s'| ≥ 100 or non-finite. Returns: (N,) bool."""
    return ~_all_within(next_obs)


def never_terminates(next_obs: Tensor) -> Tensor:
    """The toy MDP. Args: next_obs (N, o). Returns: all-False (N,) bool."""
    return torch.zeros(next_obs.shape[0], dtype=torch.bool, device=next_obs.device)
