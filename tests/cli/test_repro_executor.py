"""``repro --executor ray [--address ADDR]``: the options' help, and the combinations refused
before anything runs (one line, exit 2). The builds on a local Ray instance are tested in
tests/orchestration/test_parallel.py (slow)."""

from __future__ import annotations

import contextlib
import importlib.util
import socket
import time
from pathlib import Path

import pytest

from domain_pipe.orchestration import executors
from domain_pipe.orchestration.executors import RayCluster

SMOKE = ("--profile", "smoke")


def test_help_says_what_the_executor_and_the_address_are(run_cli) -> None:
    res = run_cli("repro", "--help")
    assert res.code == 0
    text = " ".join(res.stdout.split())
    assert "--executor" in text and "local (worker processes here, --jobs) | ray" in text
    assert "must be at the same path on every node" in text
    assert "auto (the one `ray start` runs on this machine" in text
    assert "HOST:PORT (its head node)" in text and "start a local Ray instance" in text


def test_ray_not_installed_is_one_line_and_exit_2(run_cli, monkeypatch, tmp_path) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a)
    )
    store = tmp_path / "s"
    res = run_cli("repro", "toy", *SMOKE, "--executor", "ray", "--store", str(store))
    assert res.code == 2
    assert res.stderr.strip() == (
        "error: --executor ray needs Ray: pip install 'domain-pipe[ray]' (or pip install ray)"
    )
    assert not store.exists()


def _cluster(cpus: float, gpus: float, seen: list):
    @contextlib.contextmanager
    def connect(address):
        seen.append(address)
        yield RayCluster(address, cpus, gpus)

    return connect


def test_cuda_on_a_cluster_without_a_gpu_is_refused_before_any_task(
    run_cli, monkeypatch, tmp_path
) -> None:
    seen: list = []
    monkeypatch.setattr(executors, "ray_cluster", _cluster(8, 0, seen))
    monkeypatch.setattr(executors, "RayPool", None)  # never reached
    store = tmp_path / "s"
    args = ("repro", "toy", *SMOKE, "--store", str(store), "--device", "cuda")
    res = run_cli(*args, "--executor", "ray", "--address", "head:6379")
    assert res.code == 2, res.stderr
    assert res.stderr.strip() == "error: --device cuda: the Ray cluster (head:6379) has no GPU"
    assert seen == ["head:6379"]
    assert not list(Path(store).glob("*/*/manifest.json"))


def test_a_cluster_too_small_for_one_task_is_refused(run_cli, monkeypatch, tmp_path) -> None:
    monkeypatch.setattr(executors, "ray_cluster", _cluster(2, 0, []))
    args = ("repro", "toy", *SMOKE, "--store", str(tmp_path / "s"), "--threads", "4")
    res = run_cli(*args, "--executor", "ray", "--device", "cpu")
    assert res.code == 2, res.stderr
    assert res.stderr.strip() == (
        "error: the Ray cluster (a local instance: 2 CPUs, 0 GPUs) cannot hold one task of 4 "
        "CPU(s) and 0 GPU(s) (lower --threads)"
    )


def test_an_address_where_nothing_answers_is_refused_in_seconds(run_cli, tmp_path) -> None:
    """Ray itself retries such an address for minutes; the build is refused at once."""
    pytest.importorskip("ray", reason="the test extra installs ray")
    with socket.socket() as s:  # a port nothing listens on once this closes
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    store = tmp_path / "s"
    started = time.monotonic()
    args = ("repro", "toy", *SMOKE, "--store", str(store), "--executor", "ray")
    res = run_cli(*args, "--address", f"127.0.0.1:{port}")
    assert res.code == 2, res.stderr
    assert res.stderr.strip() == (
        f"error: --address 127.0.0.1:{port}: no Ray cluster there (Connection refused)"
    )
    assert time.monotonic() - started < 30
    assert not store.exists() or not list(store.glob("*/*/manifest.json"))
