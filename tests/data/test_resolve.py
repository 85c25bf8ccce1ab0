"""--dataset resolution (docs/design.md §2.3): path, Minari id, or name -> D4RL file -> Minari
-> generated."""

from __future__ import annotations

import numpy as np
import pytest

from domain_pipe.core.errors import UserError
from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.d4rl import write_d4rl
from domain_pipe.data.minari_io import write_minari
from domain_pipe.data.resolve import (
    MOPO_HYPERPARAMETERS,
    d4rl_filename,
    mopo_hyperparameters,
    paper_hyperparameters,
    parse_name,
    resolve_dataset,
)


def _batch(n: int = 20, obs_dim: int = 11, act_dim: int = 3) -> TransitionBatch:
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n + 1, obs_dim)).astype(np.float32)
    timeouts = np.zeros(n, bool)
    timeouts[9] = timeouts[-1] = True
    return TransitionBatch(
        obs[:-1],
        rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
        rng.normal(size=n).astype(np.float32),
        obs[1:],
        np.zeros(n, bool),
        timeouts,
        np.array([0, 10]),
    )


@pytest.fixture
def dirs(tmp_path, monkeypatch):
    d4rl, minari = tmp_path / "d4rl", tmp_path / "minari"
    d4rl.mkdir()
    monkeypatch.setenv("D4RL_DATASET_DIR", str(d4rl))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(minari))
    return d4rl, minari


def test_parse_name_and_d4rl_filename():
    assert parse_name("hopper-medium-replay-v2") == ("hopper", "medium-replay", "2")
    assert parse_name("halfcheetah-medium-expert") == ("halfcheetah", "medium-expert", "2")
    assert d4rl_filename("walker2d", "medium-replay", "2") == "walker2d_medium_replay-v2.hdf5"
    with pytest.raises(UserError, match="unknown dataset"):
        parse_name("ant-medium-v2")
    with pytest.raises(UserError, match="unknown dataset"):
        parse_name("hopper-superb-v2")


def test_name_falls_back_to_generated_when_nothing_local(dirs):
    source = resolve_dataset("hopper-medium-v2")
    assert (source.kind, source.env, source.level, source.path) == (
        "generated",
        "hopper",
        "medium",
        None,
    )


def test_name_prefers_the_local_d4rl_file(dirs):
    d4rl, minari = dirs
    write_minari(_batch(), "mujoco/hopper/medium-v0", None, minari)
    assert resolve_dataset("hopper-medium-v2").kind == "minari"
    write_d4rl(d4rl / "hopper_medium-v2.hdf5", _batch())
    source = resolve_dataset("hopper-medium-v2")
    assert source.kind == "d4rl" and source.path == d4rl / "hopper_medium-v2.hdf5"


def test_paths_and_minari_ids(dirs, tmp_path):
    d4rl, minari = dirs
    file = tmp_path / "mine.hdf5"
    write_d4rl(file, _batch())
    assert resolve_dataset(str(file)).kind == "d4rl"
    path = write_minari(_batch(), "team/walker-v1", None, minari)
    assert resolve_dataset("team/walker-v1").path == path
    assert resolve_dataset(str(path)).kind == "minari"
    with pytest.raises(UserError, match="no local Minari dataset"):
        resolve_dataset("team/absent-v0")
    assert resolve_dataset("toy").env == "toy"


@pytest.mark.parametrize(
    ("env", "level", "expected"),
    [
        ("halfcheetah", "medium", (5, 0.5)),
        ("halfcheetah", "medium-replay", (5, 0.5)),
        ("halfcheetah", "medium-expert", (5, 5.0)),
        ("hopper", "medium", (5, 5.0)),
        ("hopper", "medium-replay", (5, 0.5)),
        ("hopper", "medium-expert", (5, 5.0)),
        ("walker2d", "medium", (1, 5.0)),
        ("walker2d", "medium-replay", (1, 0.5)),
        ("walker2d", "medium-expert", (1, 5.0)),
    ],
)
def test_paper_hyperparameters_of_the_paper_datasets(env, level, expected):
    assert paper_hyperparameters(env, level) == expected


def test_paper_hyperparameters_elsewhere():
    assert paper_hyperparameters("toy", None) == (5, 5.0)
    assert paper_hyperparameters("hopper", None) == (5, 5.0)
    assert paper_hyperparameters("halfcheetah", "random") == (5, 5.0)
    assert paper_hyperparameters("walker2d", "expert") == (1, 5.0)  # H depends on the env only
    assert paper_hyperparameters("ant", "medium") == (5, 5.0)


# MOPO's (H, c) as read from the official code, tianheyu927/mopo, examples/config/d4rl/
# {env}_{level}.py ('rollout_length', 'penalty_coeff'; medium-replay = *_mixed.py)
MOPO_TABLE = {
    ("halfcheetah", "random"): (5, 0.5),
    ("halfcheetah", "medium"): (1, 1.0),
    ("halfcheetah", "medium-replay"): (5, 1.0),
    ("halfcheetah", "medium-expert"): (5, 5.0),
    ("hopper", "random"): (5, 1.0),
    ("hopper", "medium"): (5, 5.0),
    ("hopper", "medium-replay"): (5, 1.0),
    ("hopper", "medium-expert"): (5, 1.0),
    ("walker2d", "random"): (1, 1.0),
    ("walker2d", "medium"): (5, 5.0),
    ("walker2d", "medium-replay"): (1, 1.0),
    ("walker2d", "medium-expert"): (1, 2.0),
}


def test_mopo_table_is_the_official_configs():
    assert MOPO_HYPERPARAMETERS == MOPO_TABLE and len(MOPO_HYPERPARAMETERS) == 12
    for (env, level), expected in MOPO_TABLE.items():
        assert mopo_hyperparameters(env, level) == expected
        assert isinstance(expected[0], int) and isinstance(expected[1], float)


def test_mopo_hyperparameters_elsewhere():
    # expert: the env's medium-expert entry; an unnamed level: the env's medium entry
    assert mopo_hyperparameters("walker2d", "expert") == (1, 2.0)
    assert mopo_hyperparameters("hopper", "expert") == (5, 1.0)
    assert mopo_hyperparameters("halfcheetah", None) == (1, 1.0)
    assert mopo_hyperparameters("Walker2d-v5", "medium") == (5, 5.0)  # env names normalised
    # the toy MDP and envs MOPO never ran: nothing
    assert mopo_hyperparameters("toy", None) is None
    assert mopo_hyperparameters("ant", "medium") is None
