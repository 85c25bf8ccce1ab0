"""The artifact store: ``<root>/<stage>/<key>/`` directories published atomically.

Layout::

    <root>/<stage>/<key>/manifest.json   finished artifacts (files beside the manifest)
    <root>/.tmp/<stage>-<key>-<pid>-<n>/ work in progress; renamed into place when complete
    <root>/.scratch/<stage>/<key>/       resumable state (checkpoints) of a key; kept on failure
    <root>/.locks/<key>.lock             per-key flock (see lock.py)
    <root>/index.jsonl                   one line per publish / run / removal
"""

from __future__ import annotations

import fcntl
import itertools
import json
import os
import shutil
import signal
import socket
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from .errors import RunError
from .hashing import file_sha256
from .lock import KeyLock, LockTimeout, holder_info

MANIFEST = "manifest.json"
SPECIAL = (".tmp", ".scratch", ".locks")
_counter = itertools.count()


class PublishRefused(RunError):
    """An input artifact is corrupt, or changed while the stage ran."""


@dataclass(frozen=True)
class ArtifactRef:
    """A finished artifact: its directory and its manifest."""

    stage: str
    key: str
    path: Path
    manifest: dict

    def file(self, name: str) -> Path:
        """Path of an output by its name in the manifest's ``outputs`` (or a relative path)."""
        return self.path / self.manifest.get("outputs", {}).get(name, name)


@dataclass
class StageResult:
    """What a stage's run function (or any builder) returns: output name -> path relative to
    the artifact directory, metrics, and extra manifest fields (e.g. the dataset source)."""

    outputs: dict[str, str]
    metrics: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)


Builder = Callable[[Path, Path], StageResult]  # (out_dir, scratch_dir) -> StageResult
HangHook = Callable[[str], None]  # called with a point's name; may block (a test hook)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_tree(root: Path) -> None:
    """fsync every file and directory under ``root``, deepest first, then ``root`` itself."""
    for path in sorted(root.rglob("*"), reverse=True):
        _fsync(path)
    _fsync(root)


def _file_table(root: Path) -> dict[str, dict]:
    return {
        p.relative_to(root).as_posix(): {"sha256": file_sha256(p), "bytes": p.stat().st_size}
        for p in sorted(root.rglob("*"))
        if p.is_file() and p != root / MANIFEST
    }


def _tmp_name(prefix: str) -> str:
    """A temp dir name ``<prefix>@<host>@<pid>@<n>``: unique, and names its owner."""
    return f"{prefix}@{socket.gethostname()}@{os.getpid()}@{next(_counter)}"


def _orphaned(tmp_name: str) -> bool:
    """True when a temp dir's owner is a dead process of this host. Dirs made on other hosts
    (a store shared on a cluster) are never judged: their pids mean nothing here."""
    parts = tmp_name.split("@")
    if len(parts) < 4 or parts[-3] != socket.gethostname():
        return False
    return not (parts[-2].isdigit() and _pid_alive(int(parts[-2])))


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def env_hang_hook(env_var: str, label: str) -> HangHook:
    """A test hook: when ``$env_var`` names the point reached, say so on stderr and block
    (so a test can ``kill -9`` the process there). ``label`` prefixes the stderr line."""

    def hang(point: str) -> None:
        if os.environ.get(env_var) == point:
            print(f"{label}: test hang at {point}", file=sys.stderr, flush=True)
            while True:
                signal.pause()

    return hang


class Store:
    """A directory of content-addressed artifacts. Knows nothing of what the stages compute.

    Args:
        root: the store directory (created on first write).
        verify_hint: what the error for a corrupt input tells the user to do.
        hang: test hook, called with the name of each point a build reaches
            ("before-publish"); see ``env_hang_hook``.
    """

    def __init__(
        self, root: Path, *, verify_hint: str = "verify the store", hang: HangHook | None = None
    ):
        self.root = Path(root).absolute()
        self.verify_hint = verify_hint
        self.hang = hang

    # -- paths ---------------------------------------------------------------------------
    def artifact_dir(self, stage: str, key: str) -> Path:
        return self.root / stage / key

    def scratch_dir(self, stage: str, key: str) -> Path:
        return self.root / ".scratch" / stage / key

    def lock_path(self, key: str) -> Path:
        return self.root / ".locks" / f"{key}.lock"

    # -- reading -------------------------------------------------------------------------
    def get(self, stage: str, key: str) -> ArtifactRef | None:
        """The finished artifact of (stage, key), or None."""
        path = self.artifact_dir(stage, key)
        try:
            manifest = json.loads((path / MANIFEST).read_text())
        except (OSError, ValueError):
            return None
        return ArtifactRef(stage, key, path, manifest)

    def artifacts(self) -> Iterator[ArtifactRef]:
        """Every finished artifact in the store."""
        if not self.root.is_dir():
            return
        for stage_dir in sorted(
            p for p in self.root.iterdir() if p.is_dir() and p.name not in SPECIAL
        ):
            for key_dir in sorted(p for p in stage_dir.iterdir() if p.is_dir()):
                ref = self.get(stage_dir.name, key_dir.name)
                if ref is not None:
                    yield ref

    # -- index ---------------------------------------------------------------------------
    def record(self, event: str, **fields) -> None:
        """Append one event line to the index (flock-guarded append)."""
        self.root.mkdir(parents=True, exist_ok=True)
        line = json.dumps({"event": event, "time": time.time(), **fields}, sort_keys=True) + "\n"
        with open(self.root / "index.jsonl", "a") as f:
            fcntl.flock(f, fcntl.LOCK_EX)
            f.write(line)
            f.flush()
            fcntl.flock(f, fcntl.LOCK_UN)

    def events(self) -> list[dict]:
        path = self.root / "index.jsonl"
        if not path.exists():
            return []
        out = []
        for line in path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except ValueError:
                continue  # a torn last line after a crash is ignored
        return out

    # -- building ------------------------------------------------------------------------
    def build(
        self,
        stage: str,
        key: str,
        manifest: dict,
        builder: Builder,
        inputs: dict[str, ArtifactRef],
        lock_timeout: float = 3600.0,
        on_wait: Callable[[dict], None] | None = None,
    ) -> tuple[ArtifactRef, bool]:
        """Return the artifact of (stage, key), building it under the key's lock if missing.

        Args:
            manifest: fields to record (key material, provenance); files/outputs/metrics/timing
                are added here.
            builder: writes the outputs into ``out_dir``; may keep resumable state in
                ``scratch_dir``, which survives a crash and is removed after publishing.
            inputs: the input artifacts; their files are re-hashed before and after the build.
        Returns:
            (artifact, cached): cached is True when no build ran in this call.
        """
        if (ref := self.get(stage, key)) is not None:
            return ref, True
        with KeyLock(self.lock_path(key), timeout=lock_timeout, on_wait=on_wait):
            if (ref := self.get(stage, key)) is not None:
                return ref, True  # another process published it while we waited
            return self._build_locked(stage, key, manifest, builder, inputs), False

    def _build_locked(
        self, stage: str, key: str, manifest: dict, builder: Builder, inputs: dict[str, ArtifactRef]
    ) -> ArtifactRef:
        self._remove_orphan_tmp(stage, key)
        before = self._check_inputs(inputs)
        tmp = self.root / ".tmp" / _tmp_name(f"{stage}-{key}")
        scratch = self.scratch_dir(stage, key)
        tmp.mkdir(parents=True)
        scratch.mkdir(parents=True, exist_ok=True)
        try:
            started = time.time()
            result = builder(tmp, scratch)
            finished = time.time()
            if self._check_inputs(inputs) != before:
                raise PublishRefused(f"an input of {stage} changed while it ran; nothing published")
            full = {
                **manifest,
                **result.extra,
                "stage": stage,
                "key": key,
                "outputs": result.outputs,
                "metrics": result.metrics,
                "timing": {
                    "started": started,
                    "finished": finished,
                    "wall_s": round(finished - started, 3),
                },
                "files": _file_table(tmp),
            }
            missing = [n for n, rel in result.outputs.items() if not (tmp / rel).exists()]
            if missing:
                raise PublishRefused(f"{stage} declared outputs it did not write: {missing}")
            (tmp / MANIFEST).write_text(json.dumps(full, indent=2, sort_keys=True))
            _fsync_tree(tmp)
            if self.hang is not None:
                self.hang("before-publish")
            final = self.artifact_dir(stage, key)
            final.parent.mkdir(parents=True, exist_ok=True)
            os.rename(tmp, final)
            _fsync(final.parent)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        shutil.rmtree(scratch, ignore_errors=True)
        self.record("publish", stage=stage, key=key)
        return ArtifactRef(stage, key, final, full)

    def _check_inputs(self, inputs: dict[str, ArtifactRef]) -> dict[str, dict]:
        """Re-hash every input file; refuse when one no longer matches its manifest."""
        digests = {}
        for name, ref in inputs.items():
            table = _file_table(ref.path)
            expected = ref.manifest.get("files", {})
            if table != expected:
                raise PublishRefused(
                    f"input {name!r} ({ref.stage}/{ref.key}) does not match "
                    f"its manifest: {self.verify_hint}"
                )
            digests[name] = table
        return digests

    def _remove_orphan_tmp(self, stage: str, key: str) -> None:
        """Drop temp dirs of this key left by dead processes (we hold the key's lock)."""
        for path in self.stray_paths():
            if path.name.startswith(f"{stage}-{key}@"):
                shutil.rmtree(path, ignore_errors=True)

    # -- maintenance ---------------------------------------------------------------------
    def verify(self) -> list[str]:
        """Re-hash every artifact; return one line per problem (empty when all is well)."""
        problems = []
        for ref in self.artifacts():
            actual = _file_table(ref.path)
            expected = ref.manifest.get("files", {})
            for rel in sorted(set(actual) | set(expected)):
                if rel not in actual:
                    problems.append(f"{ref.stage}/{ref.key}: {rel} is missing")
                elif rel not in expected:
                    problems.append(f"{ref.stage}/{ref.key}: {rel} is not in the manifest")
                elif actual[rel]["sha256"] != expected[rel]["sha256"]:
                    problems.append(f"{ref.stage}/{ref.key}: {rel} is corrupt (sha256 differs)")
        return problems

    def remove(self, ref: ArtifactRef) -> None:
        """Delete an artifact: renamed out of place first, so readers never see half of it."""
        trash = self.root / ".tmp" / _tmp_name(f"trash-{ref.key}")
        trash.parent.mkdir(parents=True, exist_ok=True)
        os.rename(ref.path, trash)
        shutil.rmtree(trash, ignore_errors=True)
        shutil.rmtree(self.scratch_dir(ref.stage, ref.key), ignore_errors=True)
        self.record("remove", stage=ref.stage, key=ref.key)

    def stray_paths(self) -> list[Path]:
        """Temp dirs whose owning process is dead (left by a crash or a kill)."""
        tmp_root = self.root / ".tmp"
        if not tmp_root.is_dir():
            return []
        return [path for path in sorted(tmp_root.iterdir()) if _orphaned(path.name)]

    def lock_holder(self, key: str) -> dict:
        return holder_info(self.lock_path(key))

    def is_locked(self, key: str) -> bool:
        """Whether some process holds the key's lock right now (is building it)."""
        try:
            with KeyLock(self.lock_path(key), timeout=0):
                return False
        except LockTimeout:
            return True

    def scratch_areas(self) -> list[tuple[str, str, Path]]:
        """(stage, key, path) of every scratch area (resumable state of unpublished work)."""
        root = self.root / ".scratch"
        if not root.is_dir():
            return []
        return [
            (stage.name, key.name, key)
            for stage in sorted(root.iterdir())
            if stage.is_dir()
            for key in sorted(stage.iterdir())
            if key.is_dir()
        ]
