"""D4RL HDF5 reader/writer (docs/design.md §2.1): episode structure, s', dtypes, and bad input."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from domain_pipe.core.errors import UserError
from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.d4rl import read_d4rl, write_d4rl

N, OBS_DIM, ACT_DIM = 10, 3, 2
# Episodes: rows 0-3 (terminal at 3), 4-6 (timeout at 6), 7-9 (no flag: cut by the file end).
TERMINALS = np.isin(np.arange(N), [3])
TIMEOUTS = np.isin(np.arange(N), [6])


def make_arrays(seed: int = 0, dtype: type = np.float32) -> dict[str, np.ndarray]:
    """Flat D4RL arrays for the 3-episode layout above, next_observations included."""
    rng = np.random.default_rng(seed)
    return {
        "observations": rng.normal(size=(N, OBS_DIM)).astype(dtype),
        "actions": rng.uniform(-1, 1, size=(N, ACT_DIM)).astype(dtype),
        "rewards": rng.normal(size=N).astype(dtype),
        "next_observations": rng.normal(size=(N, OBS_DIM)).astype(dtype),
        "terminals": TERMINALS.copy(),
        "timeouts": TIMEOUTS.copy(),
    }


def write_h5(path: Path, arrays: dict[str, np.ndarray], extra_groups: bool = False) -> Path:
    with h5py.File(path, "w") as f:
        for key, value in arrays.items():
            f.create_dataset(key, data=value)
        if extra_groups:
            f.create_dataset("infos/qpos", data=np.zeros((N, 4)))
            f.create_dataset("metadata/policy/fc0/weight", data=np.ones((2, 2)))
            f["metadata"].attrs["algorithm"] = "SAC"
    return path


def test_with_next_observations_keeps_every_step(tmp_path: Path) -> None:
    arrays = make_arrays()
    batch = read_d4rl(write_h5(tmp_path / "d.hdf5", arrays))
    assert len(batch) == N
    np.testing.assert_array_equal(batch.episode_starts, [0, 4, 7])
    np.testing.assert_array_equal(batch.terminals, TERMINALS)
    np.testing.assert_array_equal(batch.timeouts, TIMEOUTS)
    np.testing.assert_array_equal(batch.next_observations, arrays["next_observations"])
    np.testing.assert_array_equal(batch.observations, arrays["observations"])
    assert batch.source == f"d4rl:{tmp_path / 'd.hdf5'}"
    # the last episode has no flag: only two complete episodes
    assert len(batch.episode_returns()) == 2


def test_without_next_observations_drops_last_step_of_each_episode(tmp_path: Path) -> None:
    arrays = make_arrays()
    del arrays["next_observations"]
    batch = read_d4rl(write_h5(tmp_path / "d.hdf5", arrays))
    kept = np.array([0, 1, 2, 4, 5, 7, 8])
    assert len(batch) == 7
    np.testing.assert_array_equal(batch.episode_starts, [0, 3, 5])
    np.testing.assert_array_equal(batch.observations, arrays["observations"][kept])
    np.testing.assert_array_equal(batch.next_observations, arrays["observations"][kept + 1])
    np.testing.assert_array_equal(batch.rewards, arrays["rewards"][kept])
    # the terminal row 3 was dropped; flagged episodes end in a timeout on their new last row
    assert not batch.terminals.any()
    np.testing.assert_array_equal(batch.timeouts, np.isin(np.arange(7), [2, 4]))


def test_terminal_on_last_step_is_kept_with_next_observations(tmp_path: Path) -> None:
    arrays = make_arrays()
    arrays["terminals"][-1] = True
    batch = read_d4rl(write_h5(tmp_path / "d.hdf5", arrays))
    assert len(batch) == N
    assert batch.terminals[-1] and batch.terminals[3]
    np.testing.assert_array_equal(batch.episode_starts, [0, 4, 7])
    assert len(batch.episode_returns()) == 3


def test_terminal_mid_step_kept_and_single_step_episode_dropped(tmp_path: Path) -> None:
    arrays = make_arrays()
    del arrays["next_observations"]
    arrays["terminals"] = np.isin(np.arange(N), [1, 2, 9])  # episodes 0-1, 2 (1 step), 3-6, 7-9
    arrays["timeouts"] = np.isin(np.arange(N), [6])
    batch = read_d4rl(write_h5(tmp_path / "d.hdf5", arrays))
    kept = np.array([0, 3, 4, 5, 7, 8])
    assert len(batch) == 6
    np.testing.assert_array_equal(batch.episode_starts, [0, 1, 4])
    np.testing.assert_array_equal(batch.next_observations, arrays["observations"][kept + 1])
    np.testing.assert_array_equal(batch.timeouts, np.isin(np.arange(6), [0, 3, 5]))
    assert not batch.terminals.any()


def test_v0_without_timeouts_ends_episodes_at_terminals(tmp_path: Path) -> None:
    arrays = make_arrays()
    del arrays["timeouts"]
    batch = read_d4rl(write_h5(tmp_path / "d.hdf5", arrays))
    assert len(batch) == N
    np.testing.assert_array_equal(batch.episode_starts, [0, 4])
    assert not batch.timeouts.any()


def test_float64_and_column_rewards_and_extra_groups(tmp_path: Path) -> None:
    arrays = make_arrays(dtype=np.float64)
    arrays["rewards"] = arrays["rewards"].reshape(N, 1)
    arrays["terminals"] = arrays["terminals"].astype(np.float32)  # some files store 0./1.
    batch = read_d4rl(write_h5(tmp_path / "d.hdf5", arrays, extra_groups=True))
    for key in ("observations", "actions", "rewards", "next_observations"):
        assert getattr(batch, key).dtype == np.float32
    assert batch.rewards.shape == (N,)
    assert batch.terminals.dtype == bool
    np.testing.assert_allclose(batch.rewards, arrays["rewards"][:, 0], rtol=1e-6)
    np.testing.assert_array_equal(batch.terminals, TERMINALS)


def test_round_trip(tmp_path: Path) -> None:
    arrays = make_arrays(seed=3)
    original = TransitionBatch(
        observations=arrays["observations"],
        actions=arrays["actions"],
        rewards=arrays["rewards"],
        next_observations=arrays["next_observations"],
        terminals=arrays["terminals"],
        timeouts=arrays["timeouts"],
        episode_starts=np.array([0, 4, 7]),
    )
    path = tmp_path / "rt.hdf5"
    write_d4rl(path, original, {"env": "hopper", "seed": 3, "return_mean": 1.5})
    batch = read_d4rl(path)
    for key in (
        "observations",
        "actions",
        "rewards",
        "next_observations",
        "terminals",
        "timeouts",
        "episode_starts",
    ):
        np.testing.assert_array_equal(getattr(batch, key), getattr(original, key), err_msg=key)
    with h5py.File(path, "r") as f:
        assert f["metadata/env"][()] == b"hopper"
        assert f["metadata/seed"][()] == 3
        assert f["observations"].dtype == np.float32 and f["terminals"].dtype == bool


# ---------------------------------------------------------------- bad input


def assert_one_line_error(path: Path, key: str | None, problem: str) -> None:
    with pytest.raises(UserError) as info:
        read_d4rl(path)
    message = str(info.value)
    assert "\n" not in message
    assert str(path) in message
    if key is not None:
        assert key in message
    assert problem.lower() in message.lower()


def test_not_hdf5(tmp_path: Path) -> None:
    path = tmp_path / "text.hdf5"
    path.write_text("observations,actions\n1,2\n")
    assert_one_line_error(path, None, "not a readable HDF5")


def test_truncated(tmp_path: Path) -> None:
    path = write_h5(tmp_path / "t.hdf5", make_arrays())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    assert_one_line_error(path, None, "HDF5")


def test_missing_file(tmp_path: Path) -> None:
    assert_one_line_error(tmp_path / "nope.hdf5", None, "not found")


@pytest.mark.parametrize("key", ["observations", "actions", "rewards", "terminals"])
def test_missing_key(tmp_path: Path, key: str) -> None:
    arrays = make_arrays()
    del arrays[key]
    assert_one_line_error(write_h5(tmp_path / "m.hdf5", arrays), key, "missing key")


@pytest.mark.parametrize("key", ["actions", "rewards", "timeouts", "next_observations"])
def test_length_mismatch(tmp_path: Path, key: str) -> None:
    arrays = make_arrays()
    arrays[key] = arrays[key][:-1]
    assert_one_line_error(write_h5(tmp_path / "l.hdf5", arrays), key, "length mismatch")


@pytest.mark.parametrize("bad, word", [(np.nan, "NaN"), (np.inf, "inf"), (-np.inf, "inf")])
@pytest.mark.parametrize("key", ["observations", "actions", "rewards", "next_observations"])
def test_non_finite(tmp_path: Path, key: str, bad: float, word: str) -> None:
    arrays = make_arrays()
    arrays[key].reshape(-1)[5] = bad
    assert_one_line_error(write_h5(tmp_path / "n.hdf5", arrays), key, word)


def test_empty(tmp_path: Path) -> None:
    arrays = {key: value[:0] for key, value in make_arrays().items()}
    assert_one_line_error(write_h5(tmp_path / "e.hdf5", arrays), "observations", "empty")


@pytest.mark.parametrize(
    "key, shape",
    [
        ("observations", (N,)),
        ("actions", (N, ACT_DIM, 1)),
        ("rewards", (N, 2)),
        ("terminals", (N, 2)),
        ("next_observations", (N, OBS_DIM + 1)),
    ],
)
def test_wrong_shape(tmp_path: Path, key: str, shape: tuple[int, ...]) -> None:
    arrays = make_arrays()
    arrays[key] = np.zeros(shape, dtype=arrays[key].dtype)
    with pytest.raises(UserError) as info:
        read_d4rl(write_h5(tmp_path / "s.hdf5", arrays))
    message = str(info.value)
    assert "\n" not in message and key in message and str(tmp_path / "s.hdf5") in message
    assert "shape" in message or "width" in message


def test_key_is_a_group(tmp_path: Path) -> None:
    arrays = make_arrays()
    del arrays["actions"]
    path = write_h5(tmp_path / "g.hdf5", arrays)
    with h5py.File(path, "a") as f:
        f.create_dataset("actions/x", data=np.zeros((N, 2)))
    assert_one_line_error(path, "actions", "group")
