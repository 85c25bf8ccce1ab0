"""ExecutorChoice: where a grid's cells run, and threads per cell within the cores."""

from __future__ import annotations

import os

import pytest

from domain_pipe.core.errors import UserError
from domain_pipe.orchestration import executors
from domain_pipe.orchestration.executors import ExecutorChoice


@pytest.mark.parametrize(
    "cores,cells,workers,threads,expected",
    [
        (2, 8, None, None, (2, 1)),  # default: a worker per core, one thread each
        (2, 1, None, None, (1, 2)),  # one cell: it gets both cores
        (16, 8, None, 2, (8, 2)),  # --threads 2: as many workers as fit
        (2, 8, 1, None, (1, 2)),  # --workers 1: all cores to it
    ],
)
def test_local_workers_times_threads_fit_the_cores(
    monkeypatch, cores, cells, workers, threads, expected
) -> None:
    monkeypatch.setattr(executors, "available_cores", lambda: cores)
    seen = {}
    monkeypatch.setattr(executors, "run_local", lambda jobs, n: seen.setdefault("workers", n))
    cell_threads, run, warning = ExecutorChoice("local", workers, threads=threads).resolve(cells)
    run([])
    assert (seen["workers"], cell_threads) == expected
    assert warning is None


def test_oversubscribed_workers_get_a_warning(monkeypatch) -> None:
    monkeypatch.setattr(executors, "available_cores", lambda: 2)
    cell_threads, _, warning = ExecutorChoice("local", workers=2, threads=2).resolve(4)
    assert cell_threads == 2
    assert warning is not None and "2 workers × 2 threads > 2 cores" in warning


def test_ray_threads_follow_the_cpus_each_cell_holds(monkeypatch) -> None:
    seen = {}
    monkeypatch.setattr(executors, "run_ray", lambda jobs, *where: seen.setdefault("where", where))
    choice = ExecutorChoice("ray", address="auto", cpus_per_cell=3.0, gpus_per_cell=0.5)
    cell_threads, run, warning = choice.resolve(10)
    run([])
    assert (cell_threads, warning) == (3, None)
    assert seen["where"] == ("auto", 3.0, 0.5)


def test_threads_default_to_the_environment_as_the_user_set_it(monkeypatch) -> None:
    monkeypatch.setenv("DOMAIN_PIPE_THREADS", "3")
    assert ExecutorChoice.from_options("local", None).threads == 3
    assert ExecutorChoice.from_options("local", 1).threads == 1  # --threads wins


@pytest.mark.parametrize(
    "options,message",
    [
        ({"kind": "slurm"}, "--executor: must be one of local, ray, got 'slurm'"),
        ({"workers": 0}, "--workers: must be > 0, got 0"),
        ({"threads": 0}, "--threads: must be > 0, got 0"),
        ({"cpus_per_cell": 0.0}, "--cpus-per-cell must be > 0"),
        ({"gpus_per_cell": -1.0}, "--gpus-per-cell >= 0"),
    ],
)
def test_a_bad_choice_is_one_usage_error(options, message) -> None:
    with pytest.raises(UserError, match=message.replace("(", r"\(").replace(")", r"\)")):
        ExecutorChoice(**options)


def test_ray_info_lines_on_stderr_are_dropped_and_the_rest_passed_on(capfd) -> None:
    """What Ray's C++ core writes to fd 2 while a local instance starts: its info lines (the
    auth token it saved) are dropped; a warning still reaches the user."""
    from domain_pipe.orchestration.executors import _info_lines_dropped

    info = b"[2026-12-17 03:17:57,023 I 10755 10755] loader.cc:421: Generated new token\n"
    warning = b"[2026-12-17 03:17:58,001 W 10755 10755] raylet.cc:12: low memory\n"
    with _info_lines_dropped():
        os.write(2, info + warning + b"plain text\n")
    err = capfd.readouterr().err
    assert err == warning.decode() + "plain text\n"
    os.write(2, info)  # outside it, nothing is caught
    assert capfd.readouterr().err == info.decode()


class _Worker:
    """A pool process as _stop_workers sees it; ``join`` may raise (a Ctrl-C while waiting)."""

    def __init__(self, pid: int, stops_on_term: bool, join_raises: bool = False) -> None:
        self.pid, self.stops_on_term, self.join_raises = pid, stops_on_term, join_raises
        self.alive, self.joins = True, 0

    def join(self, timeout: float) -> None:
        self.joins += 1
        if self.join_raises:
            raise KeyboardInterrupt
        if self.stops_on_term:
            self.alive = False

    def is_alive(self) -> bool:
        return self.alive


class _Pool:
    def __init__(self) -> None:
        self.shutdown_with = None

    def shutdown(self, wait: bool, cancel_futures: bool) -> None:
        self.shutdown_with = (wait, cancel_futures)


@pytest.mark.parametrize("second_ctrl_c", [False, True])
def test_stopping_workers_terms_then_kills_and_a_second_ctrl_c_ends_the_wait(
    monkeypatch, second_ctrl_c
) -> None:
    """Every worker gets SIGTERM and the queued cells are cancelled; one that stops in the grace
    time is not killed, one that does not is. A second Ctrl-C during the wait (``join``
    interrupted) waits for no other worker and kills every one still alive at once."""
    workers = [_Worker(11, stops_on_term=True, join_raises=second_ctrl_c), _Worker(12, False)]
    sent: list[tuple[int, int]] = []
    monkeypatch.setattr(executors.multiprocessing, "active_children", lambda: workers)
    monkeypatch.setattr(executors, "_signal", lambda pid, signum: sent.append((pid, signum)))
    pool = _Pool()
    executors._stop_workers(pool)
    assert pool.shutdown_with == (False, True)
    term, kill = executors.signal.SIGTERM, executors.signal.SIGKILL
    assert sent[:2] == [(11, term), (12, term)]
    if second_ctrl_c:
        assert [w.joins for w in workers] == [1, 0]  # the wait ended at the second Ctrl-C
        assert sent[2:] == [(11, kill), (12, kill)]
    else:
        assert [w.joins for w in workers] == [1, 1]
        assert sent[2:] == [(12, kill)]  # the one that stopped in time is left alone


@pytest.mark.parametrize(
    "gpus,device,expected",
    [(0, "auto", "cpu"), (2, "auto", "cuda"), (2, "cpu", "cpu"), (1, "cuda", "cuda")],
)
def test_the_device_is_the_clusters_not_the_drivers(gpus, device, expected) -> None:
    assert executors.RayCluster("auto", 8, gpus).device(device) == expected


def test_cuda_on_a_cluster_without_gpus_is_a_usage_error() -> None:
    with pytest.raises(UserError, match=r"--device cuda: the Ray cluster \(a local instance\)"):
        executors.RayCluster(None, 8, 0).device("cuda")


@pytest.mark.parametrize(
    "cpus,gpus,task,expected",
    [(8, 0, (1, 0), 8), (8, 0, (3, 0), 2), (8, 2, (1, 1), 2), (8, 4, (4, 1), 2)],
)
def test_slots_are_the_tasks_the_cluster_holds_at_once(cpus, gpus, task, expected) -> None:
    assert executors.RayCluster(None, cpus, gpus).slots(*task) == expected


def test_a_ray_pool_is_the_local_pools_interface() -> None:
    for name in ("submit", "poll", "stop", "__enter__", "__exit__"):
        assert callable(getattr(executors.RayPool, name))
