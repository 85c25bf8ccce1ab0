"""`domain-pipe dataset validate|info` on bad and good files (in process, ``run_cli``)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

N = 12


def _arrays() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    timeouts = np.zeros(N, bool)
    timeouts[5] = timeouts[-1] = True
    return {
        "observations": rng.normal(size=(N, 11)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (N, 3)).astype(np.float32),
        "rewards": rng.normal(size=N).astype(np.float32),
        "next_observations": rng.normal(size=(N, 11)).astype(np.float32),
        "terminals": np.zeros(N, bool),
        "timeouts": timeouts,
    }


def _write(path: Path, arrays: dict) -> Path:
    with h5py.File(path, "w") as f:
        for key, value in arrays.items():
            f.create_dataset(key, data=value)
    return path


def _bad_files(tmp: Path) -> dict[str, tuple[Path, str]]:
    good = _write(tmp / "good.hdf5", _arrays())
    truncated = tmp / "truncated.hdf5"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    (tmp / "text.hdf5").write_text("not hdf5")
    missing = {k: v for k, v in _arrays().items() if k != "actions"}
    mismatch = {**_arrays(), "rewards": np.zeros(N - 1, np.float32)}
    nan = _arrays()
    nan["observations"][3, 2] = np.nan
    inf = _arrays()
    inf["rewards"][1] = np.inf
    empty = {k: v[:0] for k, v in _arrays().items()}
    odd = {**_arrays(), "observations": np.zeros((N, 7), np.float32),
           "next_observations": np.zeros((N, 7), np.float32)}  # fmt: skip
    return {
        "not-hdf5": (tmp / "text.hdf5", "not a readable HDF5 file"),
        "truncated": (truncated, "not a readable HDF5 file"),
        "missing-key": (_write(tmp / "missing.hdf5", missing), "'actions'"),
        "length": (_write(tmp / "mismatch.hdf5", mismatch), "'rewards'"),
        "nan": (_write(tmp / "nan.hdf5", nan), "NaN"),
        "inf": (_write(tmp / "inf.hdf5", inf), "inf"),
        "empty": (_write(tmp / "empty.hdf5", empty), "empty"),
        "dims": (good, "do not match env 'walker2d'"),
        "no-env": (_write(tmp / "odd.hdf5", odd), "dims 7/3 fit no known env"),
    }


def test_each_bad_input_is_one_line_and_exit_2(run_cli, tmp_path):
    store = tmp_path / "store"
    for case, (path, needle) in _bad_files(tmp_path).items():
        env = ["--env", "walker2d"] if case == "dims" else []
        result = run_cli(
            "dataset", "validate", str(path), *env, env={"DOMAIN_PIPE_STORE": str(store)}
        )
        assert result.returncode == 2, (case, result.stderr)
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and str(path.name) in lines[0], (case, lines)
        assert "Traceback" not in result.stderr and result.stdout == ""
    assert not store.exists() or not any(p for p in store.iterdir() if not p.name.startswith("."))


def test_info_json_of_a_d4rl_file(run_cli, tmp_path):
    path = _write(tmp_path / "hopper_medium-v2.hdf5", _arrays())
    result = run_cli(
        "dataset", "info", str(path), "--json", env={"DOMAIN_PIPE_STORE": str(tmp_path / "s")}
    )
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    assert (info["transitions"], info["episodes"], info["obs_dim"], info["act_dim"]) == (
        12,
        2,
        11,
        3,
    )
    returns = [_arrays()["rewards"][:6].sum(), _arrays()["rewards"][6:].sum()]
    assert info["returns"]["mean"] == pytest.approx(np.mean(returns), rel=1e-5)
    assert info["normalized_score"] == pytest.approx(
        100 * (np.mean(returns) + 20.272305) / (3234.3 + 20.272305), rel=1e-5
    )
    assert info["source"].startswith("d4rl:")
