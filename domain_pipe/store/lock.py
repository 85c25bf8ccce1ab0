"""Per-key exclusive locks that never go stale.

A lock is an ``flock`` on ``<store>/.locks/<key>.lock``. The kernel drops it when its holder
exits for any reason (``kill -9`` included), so a dead holder's lock is taken over by the next
waiter with no cleanup step. The file's content names the holder (pid, host, start) so a waiter
can say whom it waits for.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from pathlib import Path

from .errors import RunError


class LockTimeout(RunError):
    """The lock stayed held by another process for longer than the timeout."""


def holder_info(path: Path) -> dict:
    """The holder record written in a lock file, or {} when there is none (or it is torn)."""
    try:
        return json.loads(path.read_text() or "{}")
    except (OSError, ValueError):
        return {}


class KeyLock:
    """Context manager: exclusive lock on one artifact key, waiting up to ``timeout`` seconds.

    Args:
        path: the lock file (created if missing).
        timeout: seconds to wait for another holder before raising LockTimeout.
        poll: seconds between attempts while waiting.
        on_wait: called once with the holder record when the lock is found busy.
    """

    def __init__(self, path: Path, timeout: float = 3600.0, poll: float = 0.05, on_wait=None):
        self.path = path
        self.timeout = timeout
        self.poll = poll
        self.on_wait = on_wait
        self._fd: int | None = None

    def __enter__(self) -> KeyLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        deadline = time.monotonic() + self.timeout
        told = False
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError as exc:
                if not told and self.on_wait is not None:
                    self.on_wait(holder_info(self.path))
                    told = True
                if time.monotonic() >= deadline:
                    os.close(fd)
                    raise LockTimeout(
                        f"lock {self.path.name} still held after {self.timeout:.0f}s "
                        f"by {holder_info(self.path) or 'an unknown process'}"
                    ) from exc
                time.sleep(self.poll)
        record = {"pid": os.getpid(), "host": socket.gethostname(), "start": time.time()}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(record).encode(), 0)
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        assert self._fd is not None
        os.ftruncate(self._fd, 0)
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None
