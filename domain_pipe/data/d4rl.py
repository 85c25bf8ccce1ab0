"""D4RL flat-HDF5 datasets: read (docs/design.md §2.1) and write.

Layout (N rows, one per transition):
  observations (N, obs_dim), actions (N, act_dim), rewards (N,) or (N, 1),
  terminals (N,), timeouts (N,) [v0 files may lack it], optional next_observations (N, obs_dim);
  ``infos/*`` and ``metadata/*`` groups are ignored by the reader.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import h5py
import numpy as np

from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.checks import dataset_error

REQUIRED_KEYS = ("observations", "actions", "rewards", "terminals")
FLOAT_KEYS = ("observations", "actions", "rewards", "next_observations")

MetadataValue = str | int | float


def write_d4rl(
    path: Path, batch: TransitionBatch, metadata: dict[str, MetadataValue] | None = None
) -> None:
    """Write ``batch`` as a D4RL v2-style file (always with ``next_observations``).

    ``metadata`` values are stored as scalar datasets ``metadata/<key>``. The file is written
    in place at ``path``; atomic publishing is the caller's job.
    """
    with h5py.File(Path(path), "w") as f:
        f.create_dataset("observations", data=np.asarray(batch.observations, np.float32))
        f.create_dataset("actions", data=np.asarray(batch.actions, np.float32))
        f.create_dataset("rewards", data=np.asarray(batch.rewards, np.float32).reshape(-1))
        f.create_dataset("next_observations", data=np.asarray(batch.next_observations, np.float32))
        f.create_dataset("terminals", data=np.asarray(batch.terminals, bool))
        f.create_dataset("timeouts", data=np.asarray(batch.timeouts, bool))
        group = f.create_group("metadata")
        for key, value in (metadata or {}).items():
            group.create_dataset(key, data=value)
        f.flush()


def read_d4rl(path: Path) -> TransitionBatch:
    """Read a D4RL HDF5 file into a :class:`TransitionBatch` (docs/design.md §2.1).

    Episodes end where ``terminals`` or ``timeouts`` is set; the last episode may end without
    a flag. Timeouts are not terminal. With ``next_observations`` every row is kept. Without
    it, s' = observations[i+1] within an episode and the last step of *every* episode is
    dropped, terminal or not: observations[i+1] there is the next episode's first state, so
    no true s' exists. (D4RL's ``qlearning_dataset`` instead keeps a terminal last step with
    the next episode's first state as s'; that s' would poison the dynamics model, so we drop
    it.) Terminals of kept steps are kept (done=1). When a dropped last step carried a flag and
    the episode has another step, the new last step gets ``timeouts=True`` so the episode still
    counts as complete (its return then misses the dropped step's reward). Any malformed
    input raises :class:`UserError` with one line naming the file, the key and the problem.
    """
    path = Path(path)
    arrays = _load_arrays(path)
    _check_lengths(path, arrays)
    return _to_batch(path, arrays)


_fail = partial(dataset_error, "D4RL")  # (path, key, problem) -> one-line UserError


def _load_arrays(path: Path) -> dict[str, np.ndarray]:
    """Load the known keys as numpy arrays (floats -> float32, flags -> bool), checked."""
    if not path.is_file():
        raise _fail(path, None, "file not found")
    try:
        with h5py.File(path, "r") as f:
            return _read_keys(path, f)
    except OSError as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise _fail(
            path, None, f"not a readable HDF5 file (truncated or corrupt?): {first}"
        ) from None


def _read_keys(path: Path, f: h5py.File) -> dict[str, np.ndarray]:
    """Read required + optional keys from an open file."""
    arrays: dict[str, np.ndarray] = {}
    for key in REQUIRED_KEYS + ("timeouts", "next_observations"):
        if key not in f:
            if key in REQUIRED_KEYS:
                raise _fail(path, key, "missing key")
            continue
        node = f[key]
        if not isinstance(node, h5py.Dataset):
            raise _fail(path, key, "is a group, expected an array")
        arrays[key] = _convert(path, key, node[()])
    return arrays


def _convert(path: Path, key: str, raw: np.ndarray) -> np.ndarray:
    """Check rank, dtype and finiteness of one array; return float32 or bool."""
    raw = np.asarray(raw)
    if key in FLOAT_KEYS:
        if not (np.issubdtype(raw.dtype, np.floating) or np.issubdtype(raw.dtype, np.integer)):
            raise _fail(path, key, f"dtype {raw.dtype} is not numeric")
        out = raw.astype(np.float32)
        if key == "rewards":
            if out.ndim == 2 and out.shape[1] == 1:
                out = out[:, 0]
            if out.ndim != 1:
                raise _fail(path, key, f"shape {raw.shape}, expected (N,) or (N, 1)")
        elif out.ndim != 2:
            raise _fail(path, key, f"shape {raw.shape}, expected (N, dim)")
        if not np.all(np.isfinite(out)):
            bad = "NaN" if np.isnan(out).any() else "inf"
            raise _fail(path, key, f"contains {bad} values")
        return out
    flags = raw.reshape(-1) if raw.ndim == 2 and raw.shape[1] == 1 else raw
    if flags.ndim != 1:
        raise _fail(path, key, f"shape {raw.shape}, expected (N,)")
    return flags.astype(bool)


def _check_lengths(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """All arrays share N > 0 rows; next_observations matches observations' width."""
    n = len(arrays["observations"])
    if n == 0:
        raise _fail(path, "observations", "empty dataset (0 rows)")
    for key, value in arrays.items():
        if len(value) != n:
            raise _fail(path, key, f"length mismatch: {len(value)} rows, observations has {n}")
    if arrays["actions"].shape[1] == 0 or arrays["observations"].shape[1] == 0:
        raise _fail(path, "observations/actions", "zero-width observation or action")
    nxt = arrays.get("next_observations")
    if nxt is not None and nxt.shape[1] != arrays["observations"].shape[1]:
        raise _fail(
            path,
            "next_observations",
            f"width {nxt.shape[1]}, observations width {arrays['observations'].shape[1]}",
        )


def _to_batch(path: Path, arrays: dict[str, np.ndarray]) -> TransitionBatch:
    """Build the batch: pick s', drop rows without s', recompute episode starts."""
    obs = arrays["observations"]
    terminals = arrays["terminals"]
    timeouts = arrays.get("timeouts", np.zeros(len(obs), dtype=bool))
    starts = episode_starts_from_ends(terminals | timeouts)
    keep = np.ones(len(obs), dtype=bool)
    if "next_observations" in arrays:
        next_obs = arrays["next_observations"]
    else:
        next_obs = np.concatenate([obs[1:], obs[-1:]], axis=0)
        terminals, timeouts = terminals.copy(), timeouts.copy()
        _drop_last_steps(starts, keep, terminals, timeouts)
    if not keep.any():
        raise _fail(
            path, "next_observations", "absent and every episode has one step: no transitions left"
        )
    return _select(path, arrays, next_obs, terminals, timeouts, starts, keep)


def _drop_last_steps(
    starts: np.ndarray, keep: np.ndarray, terminals: np.ndarray, timeouts: np.ndarray
) -> None:
    """In place: un-keep each episode's last row; where that row was flagged (terminal or
    timeout) and the episode has another row, flag the new last row as a timeout (the
    episode is complete but cut short; its s' is a true in-episode successor)."""
    lasts = np.append(starts[1:], len(keep)) - 1
    keep[lasts] = False
    flagged = (terminals[lasts] | timeouts[lasts]) & (lasts > starts)
    timeouts[lasts[flagged] - 1] = True


def _select(
    path: Path,
    arrays: dict[str, np.ndarray],
    next_obs: np.ndarray,
    terminals: np.ndarray,
    timeouts: np.ndarray,
    starts: np.ndarray,
    keep: np.ndarray,
) -> TransitionBatch:
    """Keep rows where ``keep`` (N,) is true; episode ids survive the selection."""
    episode_id = np.cumsum(np.isin(np.arange(len(keep)), starts)) - 1
    kept_ids = episode_id[keep]
    new_starts = np.flatnonzero(np.diff(kept_ids, prepend=-1) != 0)
    return TransitionBatch(
        observations=arrays["observations"][keep],
        actions=arrays["actions"][keep],
        rewards=arrays["rewards"][keep],
        next_observations=next_obs[keep],
        terminals=terminals[keep],
        timeouts=timeouts[keep],
        episode_starts=new_starts.astype(np.int64),
        source=f"d4rl:{path}",
    )


def episode_starts_from_ends(ends: np.ndarray) -> np.ndarray:
    """Indices (E,) of each episode's first row, given a bool (N,) 'episode ends here' flag."""
    starts = np.flatnonzero(ends[:-1]) + 1
    return np.concatenate([[0], starts]).astype(np.int64)
