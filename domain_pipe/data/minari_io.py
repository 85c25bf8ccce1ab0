"""Local Minari datasets (docs/design.md §2.1): read ``data/main_data.hdf5`` with h5py, write
with minari.

On disk: ``<root>/<id>/data/main_data.hdf5`` (+ ``metadata.json``), ``<root>`` is
``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``; ids look like ``mujoco/hopper/medium-v0``
or ``ns/name-v0``. Each group ``episode_<i>`` of T steps holds ``observations`` (T+1, obs_dim),
``actions`` (T, act_dim), ``rewards`` / ``terminations`` / ``truncations`` (T,).
Nothing here downloads.
"""

from __future__ import annotations

import contextlib
import os
import re
import warnings
from collections.abc import Iterator
from functools import partial
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from domain_pipe.core.errors import UserError
from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.checks import dataset_error
from domain_pipe.data.minari_paths import MAIN_DATA, find_minari, minari_root

EPISODE_KEYS = ("observations", "actions", "rewards", "terminations", "truncations")


def read_minari(id_or_path: str | Path, root: Path | None = None) -> TransitionBatch:
    """Read a local Minari dataset (an id, its directory, or its ``main_data.hdf5``).

    Every step is kept: s' is ``observations[t+1]`` of its episode. ``terminations`` ->
    terminals (done=1), ``truncations`` -> timeouts. Raises :class:`UserError` (one line,
    naming the file, the key and the problem) for a missing dataset or malformed data.
    """
    file, source = _resolve(id_or_path, root)
    try:
        with h5py.File(file, "r") as f:
            episodes = [_read_episode(file, f, name) for name in _episode_names(file, f)]
    except OSError as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise _fail(
            file, None, f"not a readable HDF5 file (truncated or corrupt?): {first}"
        ) from None
    return _concat(file, episodes, source)


_fail = partial(dataset_error, "Minari")  # (path, key, problem) -> one-line UserError


def _resolve(id_or_path: str | Path, root: Path | None) -> tuple[Path, str]:
    """(main_data.hdf5 path, source string) for an id, a dataset dir or the file itself."""
    as_path = Path(id_or_path).expanduser()
    if as_path.is_file():
        return as_path, f"minari:{as_path}"
    if (as_path / MAIN_DATA).is_file():
        return as_path / MAIN_DATA, f"minari:{as_path}"
    found = find_minari(str(id_or_path), root) if not isinstance(id_or_path, Path) else None
    if found is not None:
        return found / MAIN_DATA, f"minari:{id_or_path}"
    if as_path.is_dir():
        raise _fail(as_path / MAIN_DATA, None, "missing (only the hdf5 data format is read)")
    where = Path(root) if root is not None else minari_root()
    raise UserError(f"Minari dataset '{id_or_path}' not found under {where} (offline: no download)")


def _episode_names(file: Path, f: h5py.File) -> list[str]:
    """``episode_<i>`` group names in numeric order; at least one."""
    names = [n for n in f.keys() if re.fullmatch(r"episode_\d+", n)]
    if not names:
        raise _fail(file, "episode_*", "no episodes (empty dataset)")
    return sorted(names, key=lambda n: int(n.split("_")[1]))


def _read_episode(file: Path, f: h5py.File, name: str) -> dict[str, np.ndarray]:
    """One episode's arrays, checked: obs (T+1, d), actions (T, k), flags and rewards (T,)."""
    group = f[name]
    arrays: dict[str, np.ndarray] = {}
    for key in EPISODE_KEYS:
        full = f"{name}/{key}"
        if key not in group:
            raise _fail(file, full, "missing key")
        arrays[key] = _episode_array(file, full, group[key])
    steps = len(arrays["actions"])
    if steps == 0:
        raise _fail(file, f"{name}/actions", "empty episode (0 steps)")
    expected = {
        "observations": steps + 1,
        "rewards": steps,
        "terminations": steps,
        "truncations": steps,
    }
    for key, rows in expected.items():
        if len(arrays[key]) != rows:
            raise _fail(
                file,
                f"{name}/{key}",
                f"length mismatch: {len(arrays[key])} rows, "
                f"expected {rows} (actions has T = {steps})",
            )
    return arrays


def _episode_array(file: Path, key: str, node: h5py.Dataset | h5py.Group) -> np.ndarray:
    """Convert one episode array: floats -> float32 (rank and finiteness checked), flags -> bool."""
    if isinstance(node, h5py.Group):
        node = _flat_dict_child(file, key, node)
    raw = np.asarray(node[()])
    if key.endswith(("terminations", "truncations")):
        if raw.ndim != 1:
            raise _fail(file, key, f"shape {raw.shape}, expected (T,)")
        return raw.astype(bool)
    if not (np.issubdtype(raw.dtype, np.floating) or np.issubdtype(raw.dtype, np.integer)):
        raise _fail(file, key, f"dtype {raw.dtype} is not numeric")
    out = raw.astype(np.float32)
    if key.endswith("rewards"):
        out = out.reshape(-1) if out.ndim == 2 and out.shape[1] == 1 else out
        expected_rank = 1
    else:
        out = out.reshape(-1, 1) if out.ndim == 1 else out  # Box(shape=(1,)) saved flat
        expected_rank = 2
    if out.ndim != expected_rank:
        raise _fail(file, key, f"shape {raw.shape}, expected rank {expected_rank}")
    if not np.all(np.isfinite(out)):
        raise _fail(file, key, f"contains {'NaN' if np.isnan(out).any() else 'inf'} values")
    return out


def _flat_dict_child(file: Path, key: str, group: h5py.Group) -> h5py.Dataset:
    """A Dict/Tuple space stored as a group is read only when it has exactly one array child."""
    children = list(group.keys())
    if len(children) == 1 and isinstance(group[children[0]], h5py.Dataset):
        return group[children[0]]
    raise _fail(file, key, f"dict/tuple space with keys {children} is unsupported (flat Box only)")


def _concat(file: Path, episodes: list[dict[str, np.ndarray]], source: str) -> TransitionBatch:
    """Stack episodes into one batch; obs/act widths must agree across episodes."""
    for key in ("observations", "actions"):
        widths = {e[key].shape[1] for e in episodes}
        if len(widths) != 1:
            raise _fail(
                file, f"episode_*/{key}", f"widths differ across episodes: {sorted(widths)}"
            )
    lengths = np.array([len(e["actions"]) for e in episodes])
    return TransitionBatch(
        observations=np.concatenate([e["observations"][:-1] for e in episodes]),
        actions=np.concatenate([e["actions"] for e in episodes]),
        rewards=np.concatenate([e["rewards"] for e in episodes]),
        next_observations=np.concatenate([e["observations"][1:] for e in episodes]),
        terminals=np.concatenate([e["terminations"] for e in episodes]),
        timeouts=np.concatenate([e["truncations"] for e in episodes]),
        episode_starts=np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64),
        source=source,
    )


@contextlib.contextmanager
def _datasets_path(root: Path) -> Iterator[None]:
    """Point minari at ``root`` for the duration (minari 0.5.4 reads only the env var).
    Not thread-safe: it sets a process-wide environment variable and restores it."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def episode_buffers(batch: TransitionBatch, atol: float = 1e-5) -> list[Any]:
    """One ``minari.EpisodeBuffer`` per episode: observations (T+1, d) = obs + the final s'.

    Raises :class:`UserError` if s' of a step is not the next step's s (within ``atol``):
    Minari stores one observation sequence per episode and could not represent it.
    """
    from minari.data_collector import EpisodeBuffer

    buffers = []
    for index, (start, end) in enumerate(batch.episode_bounds()):
        obs, nxt = batch.observations[start:end], batch.next_observations[start:end]
        if not np.allclose(nxt[:-1], obs[1:], atol=atol):
            raise UserError(
                f"episode {index} ({batch.source}): next_observations[t] != "
                "observations[t+1]; not representable as a Minari episode"
            )
        buffers.append(
            EpisodeBuffer(
                id=index,
                observations=np.concatenate([obs, nxt[-1:]]).astype(np.float32),
                actions=batch.actions[start:end].astype(np.float32),
                rewards=batch.rewards[start:end].astype(np.float64).tolist(),
                terminations=batch.terminals[start:end].astype(bool).tolist(),
                truncations=batch.timeouts[start:end].astype(bool).tolist(),
            )
        )
    return buffers


def default_spaces(batch: TransitionBatch) -> tuple[Any, Any]:
    """(observation_space, action_space) as float32 Boxes: observations unbounded, actions
    in [-1, 1] when the data lies there (the MuJoCo tasks), else unbounded."""
    from gymnasium.spaces import Box

    obs_space = Box(-np.inf, np.inf, (batch.obs_dim,), np.float32)
    bounded = bool(np.all(np.abs(batch.actions) <= 1.0))
    limit = 1.0 if bounded else np.inf
    return obs_space, Box(-limit, limit, (batch.act_dim,), np.float32)


def write_minari(
    batch: TransitionBatch,
    dataset_id: str,
    env_id: str | None,
    root: Path,
    ref_scores: tuple[float, float] | None = None,
    **info: Any,
) -> Path:
    """Write ``batch`` as Minari dataset ``dataset_id`` under ``root`` via
    ``minari.create_dataset_from_buffers``; return the dataset directory.

    Offline: spaces come from :func:`default_spaces` unless ``observation_space`` /
    ``action_space`` are in ``info``; the env spec is recorded only when ``env_id`` is in
    gymnasium's local registry (nothing is made or downloaded unless ``ref_scores`` =
    (random, expert) is given with a registered env: minari then builds the env locally to
    store them). Other ``info`` keys (author, algorithm_name, description, ...) pass through.
    Raises FileExistsError if the dataset exists (minari never overwrites).
    """
    import gymnasium as gym
    import minari

    root = Path(root)
    target = root.joinpath(*[p for p in dataset_id.split("/") if p])
    if target.exists():
        raise FileExistsError(f"Minari dataset {dataset_id} already exists at {target}")
    obs_space, act_space = default_spaces(batch)
    info.setdefault("observation_space", obs_space)
    info.setdefault("action_space", act_space)
    spec = gym.spec(env_id) if env_id is not None and env_id in gym.registry else None
    if spec is not None and ref_scores is not None:
        info["ref_min_score"], info["ref_max_score"] = ref_scores
    buffers = episode_buffers(batch)
    root.mkdir(parents=True, exist_ok=True)
    with _datasets_path(root), warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        minari.create_dataset_from_buffers(dataset_id, buffers, env=spec, **info)
    return target
