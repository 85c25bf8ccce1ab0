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


# the widest vector unit a matmul can use, by /proc/cpuinfo flag (first match): what sets the
# speed of an update and the rounding of its sums, so two machines of one model name differ here
_VECTOR_UNITS = (("amx_bf16", "AMX"), ("avx512_bf16", "AVX-512 bf16"), ("avx512f", "AVX-512"),
                 ("avx2", "AVX2"))  # fmt: skip


def cpu_model() -> str:
    """The CPU as a reader tells machines apart: /proc/cpuinfo's model name, family and model,
    and its vector unit (``describe_cpu``); else ``platform.processor()``, else "unknown CPU"."""
    try:
        return (
            describe_cpu(Path("/proc/cpuinfo").read_text())
            or platform.processor()
            or ("unknown CPU")
        )
    except OSError:
        return platform.processor() or "unknown CPU"


def describe_cpu(cpuinfo: str) -> str | None:
    """``"AMD EPYC (family 26 model 2, AVX-512 bf16)"`` from the first processor of a
    /proc/cpuinfo text; None without a model name. A cloud CPU's model name alone ("AMD EPYC")
    does not tell a Zen 3 from a Zen 5."""
    first: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        if not line.strip():
            if first:
                break
            continue
        key, _, value = line.partition(":")
        first.setdefault(key.strip(), value.strip())
    name = first.get("model name")
    if not name:
        return None
    flags = set(first.get("flags", "").split())
    unit = next((label for flag, label in _VECTOR_UNITS if flag in flags), None)
    family, model = first.get("cpu family"), first.get("model")
    detail = [f"family {family} model {model}"] if family and model else []
    detail += [unit] if unit else []
    return f"{name} ({', '.join(detail)})" if detail else name


def host_info() -> dict:
    return {
        "host": socket.gethostname(),
        "cpu": cpu_model(),
        "pid": os.getpid(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "argv": sys.argv,
    }
