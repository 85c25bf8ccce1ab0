"""D4RL normalised scores (SPEC §4.2)."""

from __future__ import annotations

import re

import numpy as np

# (random, expert) undiscounted returns from D4RL's own reference table
# (d4rl/infos.py). The DOMAIN paper's text lists the hopper and walker2d values swapped;
# D4RL's table wins (SPEC §4.2).
REF_RETURNS: dict[str, tuple[float, float]] = {
    "halfcheetah": (-280.178953, 12135.0),
    "hopper": (-20.272305, 3234.3),
    "walker2d": (1.629008, 4592.3),
}

_ENV_ALIASES = {"half_cheetah": "halfcheetah", "cheetah": "halfcheetah", "walker": "walker2d"}


def env_from_name(name: str) -> str:
    """Base env of a dataset or gym name, lower case.

    ``"hopper-medium-v2"`` -> ``"hopper"``, ``"halfcheetah_medium_expert-v2.hdf5"`` ->
    ``"halfcheetah"``, ``"Walker2d-v5"`` -> ``"walker2d"``, ``"mujoco/hopper/medium-v0"`` ->
    ``"hopper"``, ``"toy"`` -> ``"toy"``.
    """
    parts = [p for p in name.strip().lower().split("/") if p]
    if not parts:
        raise ValueError("empty dataset/env name")
    base = parts[1] if len(parts) >= 3 else parts[-1]  # Minari ids: namespace/env/dataset-vN
    if base.startswith("half_cheetah"):
        return "halfcheetah"
    head = re.split(r"[-_.]", base)[0]
    return _ENV_ALIASES.get(head, head)


def normalized_score(env: str, ret: float | np.ndarray) -> float | np.ndarray | None:
    """``100 * (R - R_random) / (R_expert - R_random)``; ``env`` is a base env or any name that
    :func:`env_from_name` understands. Returns ``None`` for envs without D4RL reference
    returns (the toy MDP): its scores have no normalisation. Arrays map elementwise."""
    key = env_from_name(env)
    if key not in REF_RETURNS:
        return None
    random_ret, expert_ret = REF_RETURNS[key]
    score = 100.0 * (np.asarray(ret, dtype=np.float64) - random_ret) / (expert_ret - random_ret)
    return float(score) if np.ndim(score) == 0 else score
