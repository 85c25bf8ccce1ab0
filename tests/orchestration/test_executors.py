"""ExecutorChoice: where a grid's cells run, and threads per cell within the cores."""

from __future__ import annotations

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
