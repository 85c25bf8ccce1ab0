"""Local Minari datasets: reading minari-written data, writing via minari, bad input."""

from __future__ import annotations

import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest

from domain_pipe.core.errors import UserError
from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.minari_io import read_minari, write_minari
from domain_pipe.data.minari_paths import find_minari, minari_root

OBS_DIM, ACT_DIM = 3, 2
LENGTHS = (4, 1, 5)  # steps per episode


@pytest.fixture
def root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    path = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(path))
    return path


def make_episodes(seed: int = 0) -> list[dict[str, np.ndarray]]:
    """Raw episodes: obs (T+1, d), actions (T, k); ep0 terminates, ep1 truncates, ep2 no flag."""
    rng = np.random.default_rng(seed)
    episodes = []
    for index, steps in enumerate(LENGTHS):
        flags = np.zeros(steps, dtype=bool)
        terminations, truncations = flags.copy(), flags.copy()
        if index == 0:
            terminations[-1] = True
        if index == 1:
            truncations[-1] = True
        episodes.append(
            {
                "observations": rng.normal(size=(steps + 1, OBS_DIM)).astype(np.float32),
                "actions": rng.uniform(-1, 1, size=(steps, ACT_DIM)).astype(np.float32),
                "rewards": rng.normal(size=steps),
                "terminations": terminations,
                "truncations": truncations,
            }
        )
    return episodes


def create_with_minari(dataset_id: str, episodes: list[dict[str, np.ndarray]]) -> None:
    """Write a dataset with minari's own API (env var already points at the tmp root)."""
    import minari
    from gymnasium.spaces import Box
    from minari.data_collector import EpisodeBuffer

    buffers = [
        EpisodeBuffer(
            id=i,
            observations=e["observations"],
            actions=e["actions"],
            rewards=list(e["rewards"]),
            terminations=list(e["terminations"]),
            truncations=list(e["truncations"]),
        )
        for i, e in enumerate(episodes)
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers(
            dataset_id,
            buffers,
            observation_space=Box(-np.inf, np.inf, (OBS_DIM,), np.float32),
            action_space=Box(-1, 1, (ACT_DIM,), np.float32),
        )


def test_minari_root_follows_env(root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert minari_root() == root
    monkeypatch.delenv("MINARI_DATASETS_PATH")
    assert minari_root() == Path.home() / ".minari" / "datasets"


def test_reads_dataset_written_by_minari(root: Path) -> None:
    episodes = make_episodes()
    create_with_minari("mujoco/toy/medium-v0", episodes)
    batch = read_minari("mujoco/toy/medium-v0")
    assert len(batch) == sum(LENGTHS) == 10
    np.testing.assert_array_equal(batch.episode_starts, [0, 4, 5])
    np.testing.assert_array_equal(batch.terminals, np.isin(np.arange(10), [3]))
    np.testing.assert_array_equal(batch.timeouts, np.isin(np.arange(10), [4]))
    np.testing.assert_array_equal(batch.observations[5:], episodes[2]["observations"][:-1])
    np.testing.assert_array_equal(batch.next_observations[5:], episodes[2]["observations"][1:])
    np.testing.assert_allclose(batch.rewards[:4], episodes[0]["rewards"], rtol=1e-6)
    assert batch.source == "minari:mujoco/toy/medium-v0"
    assert len(batch.episode_returns()) == 2


def test_find_and_path_forms(root: Path) -> None:
    create_with_minari("ns/toy-v0", make_episodes())
    create_with_minari("ns/toy-v2", make_episodes(seed=1))
    assert find_minari("ns/toy-v0") == root / "ns" / "toy-v0"
    assert find_minari("ns/toy") == root / "ns" / "toy-v2"
    assert find_minari("ns/toy-v1") is None
    assert find_minari("../minari/ns/toy-v0") is None
    assert find_minari("ns/toy-v0", root=root.parent) is None
    by_dir = read_minari(root / "ns" / "toy-v0")
    by_file = read_minari(root / "ns" / "toy-v0" / "data" / "main_data.hdf5")
    np.testing.assert_array_equal(by_dir.observations, by_file.observations)
    assert len(by_dir) == 10


def test_missing_dataset_is_user_error(root: Path) -> None:
    with pytest.raises(UserError, match="not found"):
        read_minari("mujoco/hopper/medium-v0")


def test_write_minari_round_trip(root: Path, tmp_path: Path) -> None:
    create_with_minari("ns/src-v0", make_episodes(seed=4))
    original = read_minari("ns/src-v0")
    out_root = tmp_path / "out"
    path = write_minari(original, "ns/copy-v0", None, out_root, author="tests")
    assert path == out_root / "ns" / "copy-v0"
    copy = read_minari("ns/copy-v0", root=out_root)
    for key in (
        "observations",
        "actions",
        "rewards",
        "next_observations",
        "terminals",
        "timeouts",
        "episode_starts",
    ):
        np.testing.assert_array_equal(getattr(copy, key), getattr(original, key), err_msg=key)
    import minari

    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MINARI_DATASETS_PATH", str(out_root))
        dataset = minari.load_dataset("ns/copy-v0")
        assert dataset.total_steps == 10 and dataset.total_episodes == 3
    with pytest.raises(FileExistsError):
        write_minari(original, "ns/copy-v0", None, out_root)


def test_write_minari_rejects_inconsistent_next_obs(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    batch = TransitionBatch(
        observations=rng.normal(size=(3, 1)).astype(np.float32),
        actions=np.zeros((3, 1), np.float32),
        rewards=np.zeros(3, np.float32),
        next_observations=rng.normal(size=(3, 1)).astype(np.float32),
        terminals=np.zeros(3, bool),
        timeouts=np.zeros(3, bool),
        episode_starts=np.array([0]),
    )
    with pytest.raises(UserError, match="not representable"):
        write_minari(batch, "ns/bad-v0", None, tmp_path)


# ---------------------------------------------------------------- bad input


def main_file(root: Path, dataset_id: str = "ns/toy-v0") -> Path:
    create_with_minari(dataset_id, make_episodes())
    return root / dataset_id / "data" / "main_data.hdf5"


def assert_one_line_error(path: Path, key: str | None, problem: str) -> None:
    with pytest.raises(UserError) as info:
        read_minari(path)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    if key is not None:
        assert key in message
    assert problem.lower() in message.lower()


def test_not_hdf5(tmp_path: Path) -> None:
    path = tmp_path / "main_data.hdf5"
    path.write_bytes(b"\x00garbage" * 10)
    assert_one_line_error(path, None, "not a readable HDF5")


def test_truncated(root: Path) -> None:
    path = main_file(root)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    assert_one_line_error(path, None, "HDF5")


@pytest.mark.parametrize(
    "key", ["observations", "actions", "rewards", "terminations", "truncations"]
)
def test_missing_key(root: Path, key: str) -> None:
    path = main_file(root)
    with h5py.File(path, "a") as f:
        del f[f"episode_1/{key}"]
    assert_one_line_error(path, f"episode_1/{key}", "missing key")


@pytest.mark.parametrize("key", ["observations", "rewards", "truncations"])
def test_length_mismatch(root: Path, key: str) -> None:
    path = main_file(root)
    with h5py.File(path, "a") as f:
        data = f[f"episode_2/{key}"][()]
        del f[f"episode_2/{key}"]
        f[f"episode_2/{key}"] = data[:-1]
    assert_one_line_error(path, f"episode_2/{key}", "length mismatch")


@pytest.mark.parametrize("bad, word", [(np.nan, "NaN"), (np.inf, "inf")])
def test_non_finite(root: Path, bad: float, word: str) -> None:
    path = main_file(root)
    with h5py.File(path, "a") as f:
        f["episode_0/observations"][2, 1] = bad
    assert_one_line_error(path, "episode_0/observations", word)


def test_empty(root: Path) -> None:
    path = main_file(root)
    with h5py.File(path, "a") as f:
        for name in list(f.keys()):
            del f[name]
    assert_one_line_error(path, "episode_*", "empty")


def test_wrong_dims(root: Path) -> None:
    path = main_file(root)
    with h5py.File(path, "a") as f:
        del f["episode_0/actions"]
        f["episode_0/actions"] = np.zeros((4, 2, 2), np.float32)
    assert_one_line_error(path, "episode_0/actions", "shape")


def test_dict_observations_unsupported(root: Path) -> None:
    path = main_file(root)
    with h5py.File(path, "a") as f:
        obs = f["episode_0/observations"][()]
        del f["episode_0/observations"]
        f["episode_0/observations/a"] = obs
        f["episode_0/observations/b"] = obs
    assert_one_line_error(path, "episode_0/observations", "unsupported")


def test_single_key_dict_observations_are_flat(root: Path) -> None:
    path = main_file(root)
    with h5py.File(path, "a") as f:
        obs = f["episode_0/observations"][()]
        del f["episode_0/observations"]
        f["episode_0/observations/state"] = obs
    assert len(read_minari(path)) == 10
