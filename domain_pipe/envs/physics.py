"""Physics perturbations of a MuJoCo env (paper §5.5, Fig. 8 a-b): gravity and friction.

The scales change the env's compiled MuJoCo model in place, so they persist across ``reset()``
(which restores the state, not the model) and vanish with a new ``gym.make``. Scales are
relative to the model's values when first scaled, so scaling twice does not compound.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from domain_pipe.core.errors import UserError


def scale_physics(env: gym.Env, gravity: float = 1.0, friction: float = 1.0) -> gym.Env:
    """Set gravity to ``gravity`` × and every geom's sliding friction to ``friction`` × the
    model's own values; returns ``env``.

    Raises:
        UserError: the env has no MuJoCo model (the toy MDP), or a scale is not > 0.
    """
    if gravity <= 0 or friction <= 0:
        raise UserError(f"gravity and friction scales must be > 0, got {gravity}, {friction}")
    model = getattr(env.unwrapped, "model", None)
    if model is None or not hasattr(model, "opt"):
        raise UserError(f"{env.unwrapped.__class__.__name__} has no MuJoCo physics to perturb")
    base = env.unwrapped.__dict__.setdefault(
        "_domain_pipe_base_physics",
        (np.array(model.opt.gravity), np.array(model.geom_friction[:, 0])),
    )
    model.opt.gravity[:] = base[0] * gravity
    model.geom_friction[:, 0] = base[1] * friction
    return env
