"""A user's D4RL / Minari dataset becomes a store artifact that records where it came from."""

from __future__ import annotations

import numpy as np
import pytest

from domain_pipe.core.errors import UserError
from domain_pipe.core.graph_file import find_graph
from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.d4rl import read_d4rl, write_d4rl
from domain_pipe.data.minari_io import write_minari
from domain_pipe.orchestration.workflows import plan_dataset
from domain_pipe.store.pipeline import Hooks, Pipeline, load_pipeline
from domain_pipe.store.store import Store


def dataset_artifact(pipeline, spec, profile, device, hooks):
    """The dataset artifact of a ``--dataset`` value, built as the commands build it."""
    plan, source = plan_dataset(pipeline, spec, profile)
    return pipeline.run(plan, profile, device, hooks)[-1], source


def _batch(seed: int = 0, obs_dim: int = 11) -> TransitionBatch:
    rng = np.random.default_rng(seed)
    n = 30
    obs = rng.normal(size=(n + 1, obs_dim)).astype(np.float32)
    timeouts = np.zeros(n, bool)
    timeouts[[14, 29]] = True
    return TransitionBatch(
        obs[:-1],
        rng.uniform(-1, 1, (n, 3)).astype(np.float32),
        rng.normal(size=n).astype(np.float32),
        obs[1:],
        np.zeros(n, bool),
        timeouts,
        np.array([0, 15]),
    )


@pytest.fixture
def pipeline(tmp_path, monkeypatch):
    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path / "d4rl"))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    (tmp_path / "d4rl").mkdir()
    return Pipeline(load_pipeline(find_graph()), Store(tmp_path / "store"))


def test_local_d4rl_name_is_imported_with_its_digest(pipeline, tmp_path):
    path = tmp_path / "d4rl" / "hopper_medium-v2.hdf5"
    write_d4rl(path, _batch())
    outcome, source = dataset_artifact(pipeline, "hopper-medium-v2", "smoke", "cpu", Hooks())
    assert source.kind == "d4rl" and outcome.ref.stage == "import-dataset"
    meta = outcome.ref.manifest
    assert meta["dataset"] == {
        "env": "hopper",
        "level": "medium",
        "source": f"d4rl:{path}",
        "behaviour_score": meta["metrics"]["normalized_score"],  # the data's own episodes
    }
    assert meta["params"]["path"] == str(path) and len(meta["params"]["sha256"]) == 64
    np.testing.assert_array_equal(read_d4rl(outcome.ref.file("dataset")).actions, _batch().actions)
    again, _ = dataset_artifact(pipeline, "hopper-medium-v2", "smoke", "cpu", Hooks())
    assert again.cached and again.ref.key == outcome.ref.key
    write_d4rl(path, _batch(seed=1))  # new bytes -> new key
    changed, _ = dataset_artifact(pipeline, "hopper-medium-v2", "smoke", "cpu", Hooks())
    assert not changed.cached and changed.ref.key != outcome.ref.key


def test_minari_id_is_imported(pipeline, tmp_path):
    write_minari(_batch(), "mujoco/hopper/medium-v0", None, tmp_path / "minari")
    outcome, source = dataset_artifact(pipeline, "mujoco/hopper/medium-v0", "smoke", "cpu", Hooks())
    assert source.kind == "minari" and outcome.ref.manifest["metrics"]["transitions"] == 30


def test_dims_that_do_not_match_the_env_publish_nothing(pipeline, tmp_path):
    path = tmp_path / "d4rl" / "walker2d_medium-v2.hdf5"
    write_d4rl(path, _batch())  # hopper-sized data under a walker2d name
    with pytest.raises(UserError, match="do not match env 'walker2d'"):
        dataset_artifact(pipeline, "walker2d-medium-v2", "smoke", "cpu", Hooks())
    assert list(pipeline.store.artifacts()) == []
