"""Dataset summaries and env-dimension checks."""

from __future__ import annotations

import numpy as np
import pytest

from domain_pipe.core.errors import UserError
from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.scores import normalized_score
from domain_pipe.data.validate import ENV_DIMS, check_dims, describe


def make_batch(obs_dim: int, act_dim: int, ends_flagged: bool = True) -> TransitionBatch:
    """Episodes [0,3) terminal, [3,5) timeout, [5,6) cut; rewards all 1 -> returns 3 and 2."""
    rng = np.random.default_rng(0)
    n = 6
    return TransitionBatch(
        observations=rng.normal(size=(n, obs_dim)).astype(np.float32),
        actions=rng.normal(size=(n, act_dim)).astype(np.float32),
        rewards=np.ones(n, np.float32),
        next_observations=rng.normal(size=(n, obs_dim)).astype(np.float32),
        terminals=np.isin(np.arange(n), [2] if ends_flagged else []),
        timeouts=np.isin(np.arange(n), [4] if ends_flagged else []),
        episode_starts=np.array([0, 3, 5]),
        source="memory:test",
    )


def test_describe_uses_complete_episodes_only() -> None:
    summary = describe(make_batch(11, 3), "hopper")
    assert summary == {
        "transitions": 6,
        "episodes": 3,
        "obs_dim": 11,
        "act_dim": 3,
        "returns": {"mean": 2.5, "std": 0.5, "min": 2.0, "max": 3.0},
        "normalized_score": normalized_score("hopper", 2.5),
        "source": "memory:test",
    }


def test_describe_without_complete_episodes_or_reference() -> None:
    summary = describe(make_batch(1, 1, ends_flagged=False), "toy")
    assert summary["returns"] == {"mean": None, "std": None, "min": None, "max": None}
    assert summary["normalized_score"] is None
    assert describe(make_batch(1, 1), "toy")["normalized_score"] is None
    assert describe(make_batch(11, 3), None)["normalized_score"] is None


@pytest.mark.parametrize("env", sorted(ENV_DIMS))
def test_check_dims_accepts_matching(env: str) -> None:
    check_dims(make_batch(*ENV_DIMS[env]), env)


def test_check_dims_rejects_mismatch_in_one_line() -> None:
    with pytest.raises(UserError) as info:
        check_dims(make_batch(17, 6), "hopper-medium-v2")
    message = str(info.value)
    assert "\n" not in message and "17/6" in message and "11/3" in message
    with pytest.raises(UserError, match="unknown env"):
        check_dims(make_batch(1, 1), "ant")
