"""Normalised scores (docs/design.md §2.2) and env names."""

from __future__ import annotations

import numpy as np
import pytest

from domain_pipe.data.scores import REF_RETURNS, env_from_name, normalized_score, score_return


@pytest.mark.parametrize("env", sorted(REF_RETURNS))
def test_random_is_0_and_expert_is_100(env: str) -> None:
    random_ret, expert_ret = REF_RETURNS[env]
    assert normalized_score(env, random_ret) == 0.0
    assert normalized_score(env, expert_ret) == 100.0


def test_known_values() -> None:
    expected = 100.0 * (1000.0 + 20.272305) / (3234.3 + 20.272305)
    assert normalized_score("hopper", 1000.0) == pytest.approx(expected, rel=1e-12)
    assert normalized_score("hopper", 1000.0) == pytest.approx(31.348890, abs=1e-6)
    # D4RL's table, not the paper's swapped hopper/walker2d values
    assert REF_RETURNS["hopper"] == (-20.272305, 3234.3)
    assert REF_RETURNS["walker2d"] == (1.629008, 4592.3)
    assert REF_RETURNS["halfcheetah"] == (-280.178953, 12135.0)


def test_arrays_and_dataset_names() -> None:
    scores = normalized_score("walker2d-medium-v2", np.array([1.629008, 4592.3]))
    np.testing.assert_allclose(scores, [0.0, 100.0], atol=1e-12)


def test_toy_has_no_reference() -> None:
    assert normalized_score("toy", 5.0) is None
    assert score_return("toy", 50.0) is None


@pytest.mark.parametrize("env", sorted(REF_RETURNS))
def test_score_return_inverts_the_normalised_score(env: str) -> None:
    assert score_return(env, 0.0) == pytest.approx(REF_RETURNS[env][0], abs=1e-9)
    assert normalized_score(env, score_return(env, 93.0)) == pytest.approx(93.0, abs=1e-9)
    assert score_return("hopper-medium-v2", 93.0) == pytest.approx(3006.5, abs=0.1)  # ≥ 3000


@pytest.mark.parametrize(
    "name, env",
    [
        ("hopper-medium-v2", "hopper"),
        ("halfcheetah-medium-expert-v2", "halfcheetah"),
        ("walker2d_medium_replay-v2.hdf5", "walker2d"),
        ("Hopper-v5", "hopper"),
        ("HalfCheetah-v5", "halfcheetah"),
        ("mujoco/walker2d/expert-v0", "walker2d"),
        ("toy", "toy"),
    ],
)
def test_env_from_name(name: str, env: str) -> None:
    assert env_from_name(name) == env
