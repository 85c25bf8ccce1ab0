"""Per-key locks (docs/design.md §3): a second holder waits and is told who holds it; kill -9
frees it."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading

import pytest

from domain_pipe.store.lock import KeyLock, LockTimeout, holder_info

WAIT = 30.0  # generous bound on Event.wait: only reached when the code under test is broken


def test_second_thread_waits_and_is_told_the_holder(tmp_path) -> None:
    path = tmp_path / ".locks" / "k.lock"
    held, release, waiting, acquired = (threading.Event() for _ in range(4))
    seen_holders: list[dict] = []
    order: list[str] = []

    def first() -> None:
        with KeyLock(path):
            order.append("first in")
            held.set()
            assert release.wait(WAIT)
            order.append("first out")

    def on_wait(holder: dict) -> None:
        seen_holders.append(holder)
        waiting.set()

    def second() -> None:
        with KeyLock(path, timeout=WAIT, poll=0.01, on_wait=on_wait):
            order.append("second in")
            acquired.set()

    t1 = threading.Thread(target=first)
    t1.start()
    assert held.wait(WAIT)
    t2 = threading.Thread(target=second)
    t2.start()
    assert waiting.wait(WAIT), "the second holder never reported that it waits"
    assert not acquired.is_set(), "the second holder got the lock while the first held it"
    assert len(seen_holders) == 1
    holder = seen_holders[0]
    assert holder["pid"] == os.getpid() and holder["host"] == socket.gethostname()
    assert isinstance(holder["start"], float)
    release.set()
    t1.join(WAIT)
    t2.join(WAIT)
    assert order == ["first in", "first out", "second in"]
    assert len(seen_holders) == 1  # on_wait is called once, not on every poll
    assert holder_info(path) == {}  # released: the record is cleared


def test_timeout_names_the_holder(tmp_path) -> None:
    path = tmp_path / "k.lock"
    with KeyLock(path):
        with pytest.raises(LockTimeout, match=f"'pid': {os.getpid()}"):
            with KeyLock(path, timeout=0.2, poll=0.01):
                pytest.fail("acquired a held lock")
    with KeyLock(path, timeout=0.2):  # free again afterwards
        assert holder_info(path)["pid"] == os.getpid()


def test_locks_are_per_key(tmp_path) -> None:
    waited = []
    with KeyLock(tmp_path / "a.lock"):
        with KeyLock(tmp_path / "b.lock", timeout=0.2, on_wait=waited.append):
            pass
    assert waited == []


def test_holder_killed_with_sigkill_is_taken_over(tmp_path) -> None:
    path = tmp_path / ".locks" / "k.lock"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(f"""\
        import signal, sys
        from pathlib import Path
        from domain_pipe.store.lock import KeyLock
        with KeyLock(Path({str(path)!r})):
            print("held", flush=True)
            signal.pause()
        """),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        waited: list[dict] = []
        with pytest.raises(LockTimeout):  # really held by the other process
            with KeyLock(path, timeout=0.1, poll=0.01, on_wait=waited.append):
                pass
        assert waited[0]["pid"] == holder.pid
    finally:
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait()
    assert holder_info(path)["pid"] == holder.pid  # the dead holder's record is still there...
    waited.clear()
    with KeyLock(path, timeout=5.0, on_wait=waited.append):  # ...but the kernel dropped its flock
        assert holder_info(path)["pid"] == os.getpid()
    assert waited == []
