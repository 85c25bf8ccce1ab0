"""Where and with what an artifact was made: git state, package versions, host."""

from __future__ import annotations

import functools
import os
import platform
import socket
import subprocess
import sys
from pathlib import Path


@functools.cache
def package_version(name: str) -> str | None:
    """The installed version of a distribution (read once per process: planning a graph asks
    for it at every node, and each read parses the package's metadata file)."""
    import importlib.metadata  # 50 ms: only when a key or --version needs it

    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def major_versions(names: tuple[str, ...]) -> dict[str, str]:
    """{package: major version} ("absent" when not installed); part of every artifact key."""
    out = {}
    for name in names:
        version = package_version(name)
        out[name] = version.split(".")[0] if version else "absent"
    return out


def git_state(repo: Path) -> dict:
    """{"commit": sha or None, "dirty": bool or None} of the git checkout holding ``repo``."""

    def git(*args: str) -> str | None:
        try:
            res = subprocess.run(
                ["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=10
            )
        except (OSError, subprocess.TimeoutExpired):
            return None
        return res.stdout.strip() if res.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo's first "model name"; else ``platform.processor()``,
    else "unknown CPU")."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def host_info() -> dict:
    return {
        "host": socket.gethostname(),
        "cpu": cpu_model(),
        "pid": os.getpid(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "argv": sys.argv,
    }
