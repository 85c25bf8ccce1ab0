"""The artifact store: ``<root>/<stage>/<key>/`` directories published atomically.

Layout::

    <root>/<stage>/<key>/manifest.json   finished artifacts (files beside the manifest)
    <root>/.tmp/<stage>-<key>-<pid>-<n>/ work in progress; renamed into place when complete
    <root>/.scratch/<stage>/<key>/       resumable state (checkpoints) of a key; kept on failure
    <root>/.locks/<key>.lock             per-key flock (see lock.py)
    <root>/.digests/<stage>/<key>.json   digest cache of an artifact's files (integrity.py)
    <root>/.corrupt/<stage>-<key>-<t>/   quarantined artifacts (moved out of place at unix time t)
    <root>/index.jsonl                   one line per start / publish / run / removal / quarantine

Every reuse of an artifact (a cache hit, an input of a build) checks its files against its
manifest first. Reading (a cache hit, ``get``, ``artifacts``, ``events``, ``verify``) works on a
read-only store: nothing there needs to write, and what would (the index line of a run, the
digest cache) is skipped when the store is not writable.
"""

from __future__ import annotations

import errno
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

from .errors import CorruptArtifact, RunError, StoreReadOnly
from .integrity import MANIFEST, DigestCache, Mismatch, compare, file_table
from .lock import KeyLock, holder_info

SPECIAL = (".tmp", ".scratch", ".locks", ".digests", ".corrupt")
READ_ONLY_ERRNOS = (errno.EROFS, errno.EACCES, errno.EPERM)  # a write refused by the store
_counter = itertools.count()


PROGRESS_FILE = "progress.json"  # a stage's word, in its scratch tree, on how far it got:
# {"done": N, "total": M, "unit": "step"}, rewritten with each checkpoint (``Store.progress``)


class PublishRefused(RunError):
    """A build's result is not published: an input changed while the stage ran, or the stage
    did not write what it declared."""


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
        root: the store directory (created on first write; never by reading).
        verify_hint: what the error for a corrupt artifact tells the user to do.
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

    def digest_path(self, stage: str, key: str) -> Path:
        return self.root / ".digests" / stage / f"{key}.json"

    # -- reading -------------------------------------------------------------------------
    def get(self, stage: str, key: str) -> ArtifactRef | None:
        """The finished artifact of (stage, key), or None (its files are not checked)."""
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

    def writable(self) -> bool:
        """Whether this process may write the store: the root, or when it does not exist yet
        the nearest existing directory above it (where it would be created)."""
        path = self.root
        while not path.exists():
            if path.parent == path:
                return False
            path = path.parent
        return path.is_dir() and os.access(path, os.W_OK)

    def progress(self, stage: str, key: str) -> dict | None:
        """What an unfinished build of (stage, key) left in its scratch about how far it got
        (``PROGRESS_FILE``: done, total, unit), or None: no scratch, or nothing said there."""
        scratch = self.scratch_dir(stage, key)
        if not scratch.is_dir():
            return None
        for path in sorted(scratch.rglob(PROGRESS_FILE)):
            try:
                said = json.loads(path.read_text())
            except (OSError, ValueError):
                continue  # unreadable: the build will say at its next checkpoint
            if isinstance(said, dict) and isinstance(said.get("done"), int):
                return said
        return None

    def require_writable(self, what: str) -> None:
        """Raise StoreReadOnly, naming ``what`` would have been written, unless writable."""
        if not self.writable():
            raise StoreReadOnly(f"store is read-only: {self.root} ({what})")

    # -- integrity -----------------------------------------------------------------------
    def problems(self, ref: ArtifactRef, full: bool = False) -> list[Mismatch]:
        """How an artifact's files differ from its manifest (empty when intact).

        Args:
            full: re-hash every file, ignoring the digest cache (and writing nothing). Else
                files whose stamp is unchanged reuse their recorded sha256, and the cache is
                updated when the store is writable (see integrity.py).
        """
        own = ref.path == self.artifact_dir(ref.stage, ref.key)
        cache_path = self.digest_path(ref.stage, ref.key) if own and not full else None
        cache = DigestCache.load(cache_path)
        found = compare(ref.path, ref.manifest.get("files", {}), cache)
        if cache.dirty and self.writable():
            cache.save()
        return found

    def corrupt_error(self, ref: ArtifactRef, problems: list[Mismatch]) -> CorruptArtifact:
        return CorruptArtifact(
            f"{ref.stage}/{ref.key} is corrupt ({problems[0]}); {self.verify_hint}"
        )

    def reuse(self, stage: str, key: str) -> ArtifactRef | None:
        """The finished artifact of (stage, key) once its files match its manifest, or None.

        Raises:
            CorruptArtifact: it exists but its files do not match.
        """
        ref = self.get(stage, key)
        if ref is not None and (problems := self.problems(ref)):
            raise self.corrupt_error(ref, problems)
        return ref

    def corrupt(self, full: bool = True) -> list[tuple[ArtifactRef, list[str]]]:
        """Every artifact whose files differ from its manifest, with its problems
        ("dataset.hdf5: sha256 differs"). ``full``: see ``problems``."""
        return [(ref, [str(m) for m in found]) for ref, found in self._damaged(full)]

    def verify(self, full: bool = True) -> list[str]:
        """Check every artifact (by default re-hashing every file); one line per problem
        ("<stage>/<key>: <file> is corrupt (sha256 differs)"), empty when all is well."""
        return [
            f"{ref.stage}/{ref.key}: {m.sentence()}"
            for ref, found in self._damaged(full)
            for m in found
        ]

    def _damaged(self, full: bool) -> Iterator[tuple[ArtifactRef, list[Mismatch]]]:
        for ref in self.artifacts():
            if found := self.problems(ref, full=full):
                yield ref, found

    # -- index ---------------------------------------------------------------------------
    def record(self, event: str, **fields) -> None:
        """Append one event line to the index (flock-guarded append); skipped, silently, when
        the store is read-only (the line is history, never needed to read the store)."""
        if not self.writable():
            return
        line = json.dumps({"event": event, "time": time.time(), **fields}, sort_keys=True) + "\n"
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            with open(self.root / "index.jsonl", "a") as f:
                fcntl.flock(f, fcntl.LOCK_EX)
                f.write(line)
                f.flush()
                fcntl.flock(f, fcntl.LOCK_UN)
        except OSError as e:
            if e.errno not in READ_ONLY_ERRNOS:
                raise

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

    def user_runs(self) -> dict[str, float]:
        """Key -> time of its latest "run" or "start" event made for a user (``user``
        true): what gc keeps unless asked."""
        return {key: when for key, (when, _) in self._user_events().items()}

    def user_commands(self) -> dict[str, str]:
        """Key -> the command of its latest user event ("" where the event names none)."""
        return {key: command for key, (_, command) in self._user_events().items()}

    def _user_events(self) -> dict[str, tuple[float, str]]:
        out: dict[str, tuple[float, str]] = {}
        for event in self.events():
            key = event.get("key")
            if event.get("event") in ("run", "start") and event.get("user") is True and key:
                when = float(event.get("time", 0.0))
                if key not in out or when >= out[key][0]:
                    out[key] = (when, str(event.get("command") or ""))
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
        *,
        user: str | None = None,
    ) -> tuple[ArtifactRef, bool]:
        """Return the artifact of (stage, key), building it under the key's lock if missing.

        Args:
            manifest: fields to record (key material, provenance); files/outputs/metrics/timing
                are added here.
            builder: writes the outputs into ``out_dir``; may keep resumable state in
                ``scratch_dir``, which survives a crash and is removed after publishing.
            inputs: the input artifacts; their files are checked before and after the build.
            user: the command a user ran for this build, None for none (recorded in the
                "start" event; gc keeps a user's builds).
        Returns:
            (artifact, cached): cached is True when no build ran in this call.
        Raises:
            CorruptArtifact: the cached artifact or an input does not match its manifest.
            StoreReadOnly: it would have to be built, and the store is not writable.
        """
        if (ref := self.reuse(stage, key)) is not None:
            return ref, True
        self.require_writable(f"{stage}/{key} would be built")
        with KeyLock(self.lock_path(key), timeout=lock_timeout, on_wait=on_wait):
            if (ref := self.reuse(stage, key)) is not None:
                return ref, True  # another process published it while we waited
            return self._build_locked(stage, key, manifest, builder, inputs, user), False

    def _build_locked(
        self,
        stage: str,
        key: str,
        manifest: dict,
        builder: Builder,
        inputs: dict[str, ArtifactRef],
        user: str | None,
    ) -> ArtifactRef:
        self._remove_orphan_tmp(stage, key)
        self._check_inputs(inputs)
        tmp = self.root / ".tmp" / _tmp_name(f"{stage}-{key}")
        scratch = self.scratch_dir(stage, key)
        tmp.mkdir(parents=True)
        scratch.mkdir(parents=True, exist_ok=True)
        digests = DigestCache(self.digest_path(stage, key))
        try:
            self.record("start", stage=stage, key=key, user=user is not None, command=user)
            started = time.time()
            result = builder(tmp, scratch)
            timing = {"started": started, "finished": time.time()}
            self._check_inputs(inputs, ran=stage)
            full = self._full_manifest(manifest, stage, key, result, timing, tmp, digests)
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
        if digests.entries:
            digests.save()  # files old enough to trust (a long build's early outputs)
        self.record("publish", stage=stage, key=key)
        return ArtifactRef(stage, key, final, full)

    @staticmethod
    def _full_manifest(
        manifest: dict,
        stage: str,
        key: str,
        result: StageResult,
        timing: dict,
        tmp: Path,
        digests: DigestCache,
    ) -> dict:
        """The manifest written beside the outputs in ``tmp`` (timing: started, finished)."""
        missing = [n for n, rel in result.outputs.items() if not (tmp / rel).exists()]
        if missing:
            raise PublishRefused(f"{stage} declared outputs it did not write: {missing}")
        wall_s = round(timing["finished"] - timing["started"], 3)
        return {
            **manifest,
            **result.extra,
            "stage": stage,
            "key": key,
            "outputs": result.outputs,
            "metrics": result.metrics,
            "timing": {**timing, "wall_s": wall_s},
            "files": file_table(tmp, digests),
        }

    def _check_inputs(self, inputs: dict[str, ArtifactRef], ran: str | None = None) -> None:
        """Check every input's files against its manifest (through the digest cache).

        Raises:
            CorruptArtifact: before the build (``ran`` None), an input does not match.
            PublishRefused: after stage ``ran`` ran, an input no longer matches.
        """
        for name, ref in inputs.items():
            problems = self.problems(ref)
            if problems and ran is None:
                raise self.corrupt_error(ref, problems)
            if problems:
                raise PublishRefused(
                    f"input {name!r} ({ref.stage}/{ref.key}) changed while {ran} ran "
                    f"({problems[0]}); nothing published"
                )

    def _remove_orphan_tmp(self, stage: str, key: str) -> None:
        """Drop temp dirs of this key left by dead processes (we hold the key's lock)."""
        for path in self.stray_paths():
            if path.name.startswith(f"{stage}-{key}@"):
                shutil.rmtree(path, ignore_errors=True)

    # -- maintenance ---------------------------------------------------------------------
    def remove(self, ref: ArtifactRef) -> None:
        """Delete an artifact: renamed out of place first, so readers never see half of it."""
        trash = self.root / ".tmp" / _tmp_name(f"trash-{ref.key}")
        trash.parent.mkdir(parents=True, exist_ok=True)
        os.rename(ref.path, trash)
        shutil.rmtree(trash, ignore_errors=True)
        shutil.rmtree(self.scratch_dir(ref.stage, ref.key), ignore_errors=True)
        self.digest_path(ref.stage, ref.key).unlink(missing_ok=True)
        self.record("remove", stage=ref.stage, key=ref.key)

    def quarantine(self, ref: ArtifactRef, lock_timeout: float = 3600.0) -> Path:
        """Move an artifact (a corrupt one) to ``.corrupt/<stage>-<key>-<unix time>`` in one
        rename, under the key's lock, so its key is missing and rebuilds; logged.

        Returns:
            where the artifact now is.
        """
        self.require_writable(f"{ref.stage}/{ref.key} would be quarantined")
        base = self.root / ".corrupt" / f"{ref.stage}-{ref.key}-{int(time.time())}"
        base.parent.mkdir(parents=True, exist_ok=True)
        with KeyLock(self.lock_path(ref.key), timeout=lock_timeout):
            dest = base
            for n in itertools.count(1):
                if not dest.exists():
                    break
                dest = base.with_name(f"{base.name}.{n}")
            os.rename(ref.path, dest)
            _fsync(ref.path.parent)
            self.digest_path(ref.stage, ref.key).unlink(missing_ok=True)
        self.record("quarantine", stage=ref.stage, key=ref.key, path=str(dest))
        return dest

    def stray_paths(self) -> list[Path]:
        """Temp dirs whose owning process is dead (left by a crash or a kill)."""
        tmp_root = self.root / ".tmp"
        if not tmp_root.is_dir():
            return []
        return [path for path in sorted(tmp_root.iterdir()) if _orphaned(path.name)]

    def lock_holder(self, key: str) -> dict:
        return holder_info(self.lock_path(key))

    def is_locked(self, key: str) -> bool:
        """Whether some process holds the key's lock right now (is building it). Writes
        nothing: a missing lock file is not held; an existing one is probed with a shared
        flock on a read-only descriptor."""
        try:
            fd = os.open(self.lock_path(key), os.O_RDONLY)
        except FileNotFoundError:
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        finally:
            os.close(fd)  # closing the descriptor drops the probe's lock
        return False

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
