"""Integrity: compare an artifact directory with its manifest's ``files`` table, cheaply.

The one comparison (``compare``) serves every reuse of an artifact (a cache hit, an input
check) and ``Store.verify``. Reuse goes through a digest cache per artifact,
``<root>/.digests/<stage>/<key>.json``: relative path -> ``[size, mtime_ns, ctime_ns, inode,
sha256]``. A file whose stamp (size, mtime_ns, ctime_ns, inode) matches its entry reuses the
recorded sha256; any other file is re-hashed. ctime is in the stamp because every write,
rename or chmod sets it to "now" and nothing (``os.utime`` included) can set it back, so a
write that restores the old mtime is still caught.

File times are coarse (one kernel tick, up to a second or two on some file systems): a write
landing in the same tick as the stamp could leave the stamp unchanged. So, as git does for
"racily clean" files, an entry is only recorded for a file whose mtime and ctime were at least
``RACY_NS`` old when it was hashed; younger files are re-hashed on every check until then
(on a network file system the server's clock sets file times: skew beyond RACY_NS weakens
this rule).
What a stamp cannot see at all is a change below the file system (bit rot, a raw write to the
disk): ``Store.verify`` re-hashes every file, ignoring the cache.
"""

from __future__ import annotations

import contextlib
import json
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from .hashing import file_sha256

MANIFEST = "manifest.json"
RACY_NS = 2_000_000_000  # files younger than this (ns) are never trusted to the cache
_now_ns = time.time_ns  # the clock the racy rule reads (a test may move it)


def stamp(st: os.stat_result) -> list[int]:
    """[size, mtime_ns, ctime_ns, inode]: what must be unchanged for a digest to be reused."""
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino]


def artifact_files(root: Path) -> dict[str, Path]:
    """Relative path -> path of every file under ``root`` but its top-level manifest."""
    return {
        p.relative_to(root).as_posix(): p
        for p in sorted(root.rglob("*"))
        if p.is_file() and p != root / MANIFEST
    }


@dataclass(frozen=True)
class Mismatch:
    """One way an artifact's files differ from its manifest.

    Attributes:
        rel: the file's path relative to the artifact directory.
        what: "missing", "not in the manifest", "sha256 differs" or "size differs (...)".
    """

    rel: str
    what: str

    def __str__(self) -> str:
        return f"{self.rel}: {self.what}"

    def sentence(self) -> str:
        """The line ``verify`` prints after "<stage>/<key>: "."""
        if self.what in ("missing", "not in the manifest"):
            return f"{self.rel} is {self.what}"
        return f"{self.rel} is corrupt ({self.what})"


@dataclass
class DigestCache:
    """Recorded digests of one artifact's files.

    Args:
        path: the cache file; None: nothing is loaded or saved (every file is hashed).
    """

    path: Path | None
    entries: dict[str, list] = field(default_factory=dict)
    dirty: bool = False

    @classmethod
    def load(cls, path: Path | None) -> DigestCache:
        """The cache at ``path`` (empty when missing, unreadable or malformed)."""
        if path is None:
            return cls(None)
        try:
            raw = json.loads(path.read_text())
        except (OSError, ValueError):
            return cls(path)
        entries = {
            rel: entry
            for rel, entry in (raw.items() if isinstance(raw, dict) else ())
            if isinstance(entry, list) and len(entry) == 5 and isinstance(entry[4], str)
        }
        return cls(path, entries)

    def sha256(self, rel: str, path: Path, st: os.stat_result) -> str:
        """The file's sha256: the recorded one when its stamp is unchanged, else re-hashed.

        ``st`` is taken before hashing, so a write during the hash changes the stamp."""
        entry = self.entries.get(rel)
        if entry is not None and entry[:4] == stamp(st):
            return entry[4]
        digest = file_sha256(path)
        if _now_ns() - max(st.st_mtime_ns, st.st_ctime_ns) >= RACY_NS:
            self.entries[rel] = [*stamp(st), digest]
            self.dirty = True
        elif self.entries.pop(rel, None) is not None:
            self.dirty = True
        return digest

    def keep_only(self, rels: set[str]) -> None:
        """Forget entries of files that are gone."""
        for rel in set(self.entries) - rels:
            del self.entries[rel]
            self.dirty = True

    def save(self) -> bool:
        """Write the cache atomically (temp file + rename); best effort. Returns success."""
        if self.path is None:
            return False
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps(self.entries, sort_keys=True))
            os.replace(tmp, self.path)
        except OSError:
            with contextlib.suppress(OSError):
                tmp.unlink()
            return False
        self.dirty = False
        return True


def file_table(root: Path, cache: DigestCache) -> dict[str, dict]:
    """A manifest's ``files`` table of the files under ``root``: rel -> {sha256, bytes}."""
    table = {}
    for rel, path in artifact_files(root).items():
        st = path.stat()
        table[rel] = {"sha256": cache.sha256(rel, path, st), "bytes": st.st_size}
    return table


def compare(root: Path, expected: dict[str, dict], cache: DigestCache) -> list[Mismatch]:
    """How the files under ``root`` differ from a manifest's ``files`` table (in path order).

    A file of the wrong size is not hashed. Empty when all match."""
    actual = artifact_files(root)
    problems = []
    for rel in sorted(set(actual) | set(expected)):
        if rel not in expected:
            problems.append(Mismatch(rel, "not in the manifest"))
            continue
        try:
            st = actual[rel].stat()
        except (KeyError, FileNotFoundError):
            problems.append(Mismatch(rel, "missing"))
            continue
        want = expected[rel]
        if st.st_size != want.get("bytes"):
            size = f"{st.st_size} bytes, manifest says {want.get('bytes')}"
            problems.append(Mismatch(rel, f"size differs ({size})"))
        elif cache.sha256(rel, actual[rel], st) != want.get("sha256"):
            problems.append(Mismatch(rel, "sha256 differs"))
    cache.keep_only(set(actual))
    return problems
