"""Provenance (store/provenance.py): git state, package versions, host."""

from __future__ import annotations

import importlib.metadata
import os
import platform
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from domain_pipe.store.provenance import (
    cpu_model,
    describe_cpu,
    git_state,
    host_info,
    major_versions,
    package_version,
)

needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")


def git(repo: Path, *args: str) -> str:
    res = subprocess.run(
        [
            "git",
            "-C",
            str(repo),
            "-c",
            "user.name=t",
            "-c",
            "user.email=t@t",
            "-c",
            "commit.gpgsign=false",
            *args,
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    return res.stdout.strip()


@pytest.fixture
def isolated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """tmp_path, with git never looking above it for a repository."""
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path))
    for var in ("GIT_DIR", "GIT_WORK_TREE"):
        monkeypatch.delenv(var, raising=False)
    return tmp_path


@needs_git
def test_git_state_of_a_repo_clean_then_dirty(isolated: Path) -> None:
    repo = isolated / "repo"
    (repo / "sub").mkdir(parents=True)
    (repo / "a.txt").write_text("one")
    git(repo, "init", "-q")
    git(repo, "add", "a.txt")
    git(repo, "commit", "-q", "-m", "first")
    head = git(repo, "rev-parse", "HEAD")
    assert len(head) == 40
    assert git_state(repo) == {"commit": head, "dirty": False}
    assert git_state(repo / "sub") == {"commit": head, "dirty": False}  # any dir of the checkout
    (repo / "new.txt").write_text("untracked")
    assert git_state(repo)["dirty"] is False  # untracked files do not make it dirty
    (repo / "a.txt").write_text("two")
    assert git_state(repo) == {"commit": head, "dirty": True}
    git(repo, "commit", "-q", "-am", "second")
    second = git_state(repo)
    assert second["commit"] != head and second["dirty"] is False


@needs_git
def test_git_state_of_a_repo_without_commits(isolated: Path) -> None:
    repo = isolated / "empty"
    repo.mkdir()
    git(repo, "init", "-q")
    assert git_state(repo)["commit"] is None


def test_git_state_outside_a_repo_and_of_a_missing_dir(isolated: Path) -> None:
    plain = isolated / "plain"
    plain.mkdir()
    assert git_state(plain) == {"commit": None, "dirty": None}
    assert git_state(isolated / "does-not-exist") == {"commit": None, "dirty": None}


def test_git_state_without_git(isolated: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PATH", str(isolated))  # no git executable on PATH
    assert git_state(isolated) == {"commit": None, "dirty": None}


def test_package_versions() -> None:
    absent = "surely-not-an-installed-distribution-xyz"
    assert package_version(absent) is None
    assert package_version("pyyaml") == importlib.metadata.version("pyyaml")
    versions = major_versions((absent, "pyyaml", "pytest"))
    assert list(versions) == [absent, "pyyaml", "pytest"]
    assert versions[absent] == "absent"
    assert versions["pyyaml"] == importlib.metadata.version("pyyaml").split(".")[0]
    assert versions["pytest"] == pytest.__version__.split(".")[0]
    assert major_versions(()) == {}


def test_host_info() -> None:
    info = host_info()
    assert set(info) == {"host", "cpu", "pid", "python", "platform", "argv"}
    assert info["cpu"] and info["cpu"] == cpu_model()  # /proc/cpuinfo's, described
    assert info["host"] == socket.gethostname() and info["pid"] == os.getpid()
    assert info["python"].startswith(f"{sys.version_info.major}.{sys.version_info.minor}.")
    assert info["platform"] == platform.platform() and info["argv"] == sys.argv


def _cpuinfo(name: str, family: str, model: str, flags: str) -> str:
    one = f"processor\t: {{}}\nmodel name\t: {name}\ncpu family\t: {family}\nmodel\t\t: {model}\n"
    return "\n".join(one.format(i) + f"flags\t\t: {flags}\n" for i in range(2))


def test_describe_cpu_tells_two_machines_of_one_model_name_apart() -> None:
    zen3 = describe_cpu(_cpuinfo("AMD EPYC", "25", "1", "fpu sse2 avx avx2 fma"))
    zen5 = describe_cpu(_cpuinfo("AMD EPYC", "26", "2", "avx2 avx512f avx512_bf16"))
    spr = describe_cpu(_cpuinfo("Intel Xeon", "6", "143", "avx2 avx512f avx512_bf16 amx_bf16"))
    assert zen3 == "AMD EPYC (family 25 model 1, AVX2)"
    assert zen5 == "AMD EPYC (family 26 model 2, AVX-512 bf16)"
    assert spr == "Intel Xeon (family 6 model 143, AMX)"
    assert describe_cpu(_cpuinfo("Old", "6", "15", "sse2")) == "Old (family 6 model 15)"
    assert describe_cpu("processor\t: 0\nflags\t: avx2\n") is None  # no model name
    assert describe_cpu("") is None
