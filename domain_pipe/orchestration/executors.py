"""Where a sweep's cells run: local worker processes, or Ray tasks on a cluster.

A cell is one planned node whose inputs are already built. The driver plans every cell (so
each key is fixed before anything runs) and ships each one as a ``CellJob``; a worker opens the
same store, executes the node through the ordinary runner (cache check, per-key lock, atomic
publish, resume from the key's scratch checkpoints) and returns a ``CellResult``. A failure
inside a cell is caught and returned, so the other cells go on. Both executors run the same
``run_cell``, so their artifacts are the same.

Each executor is a pool with one interface, submit / poll / stop, used as a context manager
that stops on an exception: ``LocalPool`` (spawned processes) and ``RayPool`` (Ray tasks, in a
``ray_cluster``). A sweep submits its cells at once (``run_local``, ``run_ray``); ``repro``
submits each node when its inputs are built (``orchestration/parallel.py``).

Progress goes back to the driver as ``(index, event, payload)`` tuples on a queue: ``start``,
``progress`` ``(description, completed, total)``.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import queue
import re
import signal
import socket
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, replace
from pathlib import Path

from domain_pipe.core.errors import UserError
from domain_pipe.core.runtime import available_cores, requested_threads, set_threads
from domain_pipe.store.pipeline import Hooks, PlannedNode, Project, open_pipeline

Event = tuple[int, str, object]  # (cell index, "start" | "progress", payload)
EXECUTORS = ("local", "ray")
Executor = Callable[[list["CellJob"]], Iterator["Event | CellResult"]]


@dataclass(frozen=True)
class ExecutorChoice:
    """Where a grid's cells run and with how many torch threads each (checked when made)."""

    kind: str = "local"  # local (processes on this machine) | ray (a Ray cluster)
    workers: int | None = None  # local: cells at a time [default: cores // threads, <= cells]
    address: str | None = None  # ray: the cluster, auto | HOST:PORT [default: start one here]
    cpus_per_cell: float = 1.0  # ray: CPUs each cell's task holds
    gpus_per_cell: float = 0.0  # ray: GPUs each cell's task holds
    threads: int | None = None  # threads per cell [default: $DOMAIN_PIPE_THREADS, else
    # $OMP_NUM_THREADS as the user set it, else local: cores // workers, ray: cpus_per_cell]

    def __post_init__(self) -> None:
        if self.kind not in EXECUTORS:
            raise UserError(f"--executor: must be one of {', '.join(EXECUTORS)}, got {self.kind!r}")
        if self.workers is not None and self.workers < 1:
            raise UserError(f"--workers: must be > 0, got {self.workers}")
        if self.threads is not None and self.threads < 1:
            raise UserError(f"--threads: must be > 0, got {self.threads}")
        if self.cpus_per_cell <= 0 or self.gpus_per_cell < 0:
            raise UserError("--cpus-per-cell must be > 0 and --gpus-per-cell >= 0")

    @classmethod
    def from_options(cls, kind: str, threads: int | None, **options) -> ExecutorChoice:
        """The choice for a command's options; threads default to the environment's as the
        user set it (read now, before the driver sets $OMP_NUM_THREADS for itself)."""
        return cls(kind, threads=threads or requested_threads(), **options)

    def resolve(self, cells: int) -> tuple[int, Executor, str | None]:
        """(threads per cell, the executor, a warning or None) for ``cells`` cells: local
        workers x threads stay within the cores, or the warning says they do not."""
        if self.kind == "ray":
            cell_threads = self.threads or max(1, int(self.cpus_per_cell))

            def run(jobs: list[CellJob]) -> Iterator[Event | CellResult]:
                return run_ray(jobs, self.address, self.cpus_per_cell, self.gpus_per_cell)

            return cell_threads, run, None
        cores = available_cores()
        workers = self.workers or max(1, min(cells, cores // (self.threads or 1)))
        cell_threads = self.threads or max(1, cores // workers)
        warning = None
        if workers * cell_threads > cores:
            warning = (
                f"warning: {workers} workers × {cell_threads} threads > {cores} cores: OpenMP "
                "threads will spin-wait on shared cores (10-40x slower)"
            )
        return cell_threads, lambda jobs: run_local(jobs, workers), warning


@dataclass
class CellJob:
    """Everything a worker needs to make one cell (picklable)."""

    index: int  # the cell's position in the sweep
    planned: PlannedNode  # the cell's node, key fixed by the driver
    inputs: dict[str, tuple[str, str]]  # input name -> (stage, key) of a finished artifact
    graph: Path  # the stages.yaml the plan came from (recorded in the manifest)
    store_root: Path  # a path every worker sees
    project: Project  # what manifests record (the driver's, so every worker records the same)
    profile: str
    device: str  # "cpu" | "cuda"
    threads: int  # torch intra-op threads of the worker
    # cells made in the same run as this one (a stack of seeds, StageSpec.stack_param):
    # (position in the sweep, planned node), the same inputs
    mates: tuple[tuple[int, PlannedNode], ...] = ()
    user: str | None = None  # the user's command that made the cells (Runner.run's ``user``)

    @property
    def cells(self) -> list[tuple[int, PlannedNode]]:
        """(position, planned node) of every cell of the job, this one first."""
        return [(self.index, self.planned), *self.mates]


@dataclass
class CellResult:
    """What became of one cell."""

    index: int
    key: str
    error: str | None = None  # "ExceptionType: message" when the cell failed
    cached: bool = False  # the artifact existed already
    metrics: dict | None = None  # the artifact's metrics (final_score, steps, resumed_at...)
    wall_s: float = 0.0  # time the worker spent on the cell
    traceback: str | None = None  # the failure's traceback (shown with --debug)

    @property
    def ok(self) -> bool:
        return self.error is None


def run_cell(job: CellJob, report: Callable[[Event], None]) -> list[CellResult]:
    """Make a job's cells in this process (its mates in one stacked run); a failure becomes
    each cell's ``error``. Returns: one result per cell, in ``job.cells`` order."""
    started = time.monotonic()
    position = {id(planned): index for index, planned in job.cells}
    try:
        set_threads(job.threads)
        pipeline = open_pipeline(job.graph, job.store_root, job.project)
        inputs = {}
        for name, (stage, key) in job.inputs.items():
            ref = pipeline.store.get(stage, key)
            if ref is None:
                raise UserError(f"input {name} ({stage}/{key}) is not in {job.store_root}")
            inputs[name] = ref
        hooks = Hooks(
            on_start=lambda planned: report((position[id(planned)], "start", None)),
            progress=lambda d, c, t: report((job.index, "progress", (d, c, t))),
        )
        if job.mates:
            nodes = [planned for _, planned in job.cells]
            outcomes = pipeline.runner.execute_stacked(
                nodes, inputs, job.profile, job.device, hooks, user=job.user
            )
        else:
            outcomes = [
                pipeline.execute(job.planned, inputs, job.profile, job.device, hooks, user=job.user)
            ]
    except Exception as e:  # noqa: BLE001 - one cell's failure must not stop the sweep
        return failed_cells(job, e, time.monotonic() - started, traceback.format_exc())
    wall_s = time.monotonic() - started
    return [
        CellResult(
            index,
            outcome.ref.key,
            cached=outcome.cached,
            metrics=outcome.ref.manifest.get("metrics", {}),
            wall_s=wall_s,
        )
        for (index, _), outcome in zip(job.cells, outcomes, strict=True)
    ]


def failed_cells(
    job: CellJob, error: BaseException | str, wall_s: float = 0.0, trace: str | None = None
) -> list[CellResult]:
    """The results of a job that failed as a whole: ``error`` for each of its cells."""
    if isinstance(error, BaseException):
        message = str(error).strip().splitlines()[0] if str(error).strip() else ""
        error = f"{type(error).__name__}: {message}"
    return [
        CellResult(index, planned.key, error=error, wall_s=wall_s, traceback=trace)
        for index, planned in job.cells
    ]


# -- local processes ------------------------------------------------------------------------
_EVENTS: multiprocessing.Queue | None = None  # the worker's end of the driver's queue
_IN_CELL = False  # the worker is making a cell (a stop request interrupts it, else exits)
STOP_GRACE_S = 8.0  # after a stop request, how long running cells get to leave cleanly


def _init_worker(events: multiprocessing.Queue) -> None:
    """Worker start: remember the queue; leave Ctrl-C to the driver (it arrives at the whole
    process group) and take the driver's stop request (SIGTERM) instead; die with the driver
    (Linux), so a killed sweep leaves no orphan training (its cells resume from their
    checkpoints on the rerun)."""
    global _EVENTS
    _EVENTS = events
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle
    signal.signal(signal.SIGTERM, _on_stop)
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


def _on_stop(signum, frame) -> None:
    """The driver's stop request: a cell in progress is interrupted like a Ctrl-C'd command
    (its unpublished output removed, its lock released, its checkpoints kept); an idle worker
    exits at once, taking no further cell."""
    if _IN_CELL:
        raise KeyboardInterrupt
    os._exit(130)


def _run_in_worker(job: CellJob) -> list[CellResult]:
    global _IN_CELL
    assert _EVENTS is not None
    _IN_CELL = True
    try:
        return run_cell(job, _EVENTS.put)
    except KeyboardInterrupt:
        os._exit(130)  # the cell has cleaned up on its way out; take no further cell
    finally:
        _IN_CELL = False


class LocalPool:
    """``workers`` spawned processes that make jobs as they are submitted (``run_local`` submits
    a sweep's all at once; ``repro --jobs`` submits each node when its inputs are built).

    Use it as a context manager: leaving it by an exception (Ctrl-C, the consumer closing a
    generator) stops it (``stop``), leaving it normally waits for the workers to exit.
    """

    def __init__(self, workers: int) -> None:
        context = multiprocessing.get_context("spawn")
        self.events = context.Queue()
        self.pool = ProcessPoolExecutor(
            workers, mp_context=context, initializer=_init_worker, initargs=(self.events,)
        )
        self.pending: dict = {}  # future -> its job, while not finished

    def __enter__(self) -> LocalPool:
        return self

    def __exit__(self, kind, value, trace) -> None:
        if kind is None:
            self.pool.shutdown(wait=True)
        else:
            self.stop()

    def submit(self, job: CellJob) -> None:
        self.pending[self.pool.submit(_run_in_worker, job)] = job

    def poll(self, timeout: float = 0.2) -> Iterator[Event | CellResult]:
        """Wait up to ``timeout`` s for a job to finish; yield the events that came meanwhile,
        then the results of every job that finished (one per cell)."""
        done, _ = wait(self.pending, timeout=timeout, return_when=FIRST_COMPLETED)
        yield from _drain(self.events)
        for future in done:
            job = self.pending.pop(future)
            error = future.exception()
            if error is not None:  # the worker process itself died
                yield from failed_cells(job, f"worker died: {error}")
            else:
                yield from future.result()

    def stop(self) -> None:
        """Cancel what has not started; running cells get the stop request and up to
        ``STOP_GRACE_S`` to leave (a second Ctrl-C kills them at once)."""
        _stop_workers(self.pool)


def run_local(jobs: list[CellJob], workers: int) -> Iterator[Event | CellResult]:
    """Run ``jobs`` in ``workers`` spawned processes; yield progress events and results as
    they come (a result once per cell).

    Interrupted (Ctrl-C, or the consumer closing the generator), it stops the sweep: queued
    cells are cancelled, running ones get the stop request and up to ``STOP_GRACE_S`` to
    leave (a second Ctrl-C kills them at once), then the interrupt goes on.
    """
    with LocalPool(workers) as pool:
        for job in jobs:
            pool.submit(job)
        while pool.pending:
            yield from pool.poll()
        yield from _drain(pool.events)


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and ask every worker to stop (SIGTERM: ``_on_stop``); wait
    up to ``STOP_GRACE_S`` for them, then, or at a second Ctrl-C, kill what is left."""
    workers = multiprocessing.active_children()  # the pool's processes (the driver has no other)
    pool.shutdown(wait=False, cancel_futures=True)
    for process in workers:
        _signal(process.pid, signal.SIGTERM)
    deadline = time.monotonic() + STOP_GRACE_S
    try:
        for process in workers:
            process.join(max(0.0, deadline - time.monotonic()))
    except KeyboardInterrupt:
        pass  # a second Ctrl-C: no more waiting
    for process in workers:
        if process.is_alive():
            _signal(process.pid, signal.SIGKILL)


def _signal(pid: int | None, signum: int) -> None:
    if pid is None:
        return
    try:
        os.kill(pid, signum)
    except ProcessLookupError:
        pass  # it has exited already


def _drain(events) -> Iterator[Event]:
    while True:
        try:
            yield events.get_nowait()
        except (queue.Empty, OSError, EOFError):
            return


# -- Ray ------------------------------------------------------------------------------------
RAY_MISSING = "--executor ray needs Ray: pip install 'domain-pipe[ray]' (or pip install ray)"


def _ray():
    try:
        import ray
    except ImportError:
        raise UserError(RAY_MISSING) from None
    return ray


def require_ray() -> None:
    """Refuse ``--executor ray`` where Ray is not installed, before anything is planned (looks
    for the package without importing it)."""
    import importlib.util

    if importlib.util.find_spec("ray") is None:
        raise UserError(RAY_MISSING)


# an info line of Ray's C++ core (``[2026-12-17 03:17:57,023 I 10755 10755] file.cc:421: ...``)
_RAY_INFO_LINE = re.compile(r"^\[[^\]]* I \d+ \d+\] ")


@contextlib.contextmanager
def _info_lines_dropped() -> Iterator[None]:
    """Run the body with the process's stderr (fd 2, which Ray's C++ core writes to) caught,
    then pass on every line but the core's info lines ("Generated new authentication token and
    saved to ~/.ray/auth_token" on a machine's first local instance): warnings and errors
    still reach the user, after the body."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as caught:
        os.dup2(caught.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            caught.seek(0)
            text = caught.read().decode(errors="replace")
            kept = [line for line in text.splitlines(True) if not _RAY_INFO_LINE.match(line)]
            sys.stderr.write("".join(kept))


@dataclass(frozen=True)
class RayCluster:
    """The Ray cluster a build runs on, as it was when the driver connected."""

    address: str | None  # as given (None: a local instance started here)
    cpus: float  # CPUs of every node together
    gpus: float  # GPUs of every node together

    def device(self, device: str) -> str:
        """``--device`` resolved against the cluster, not the driver (which may have no GPU):
        auto -> cuda where the cluster has a GPU, else cpu.

        Raises:
            UserError: cuda on a cluster without a GPU (a task asking for one would wait
                forever).
        """
        if device == "cuda" and self.gpus < 1:
            raise UserError(f"--device cuda: the Ray cluster ({self.where}) has no GPU")
        if device == "auto":
            return "cuda" if self.gpus >= 1 else "cpu"
        return device

    def slots(self, cpus: float, gpus: float) -> int:
        """How many tasks of ``cpus`` CPUs and ``gpus`` GPUs the cluster holds at once.

        Raises:
            UserError: not even one (a task would wait forever).
        """
        fits = int(self.cpus // cpus) if cpus > 0 else 1 << 30
        if gpus > 0:
            fits = min(fits, int(self.gpus // gpus))
        if fits < 1:
            raise UserError(
                f"the Ray cluster ({self.where}: {self.cpus:g} CPUs, {self.gpus:g} GPUs) cannot "
                f"hold one task of {cpus:g} CPU(s) and {gpus:g} GPU(s) (lower --threads)"
            )
        return fits

    @property
    def where(self) -> str:
        return self.address or "a local instance"


@contextlib.contextmanager
def ray_cluster(address: str | None) -> Iterator[RayCluster]:
    """Ray for the body: connected to ``address`` ("auto", "HOST:PORT"), or, for None, a new
    local instance on this process's cores (shut down after the body). Already initialised
    (a caller's ``ray_cluster``), it is used as it is and left running.

    Raises:
        UserError: Ray is not installed, or there is no cluster at ``address``.
    """
    ray = _ray()
    started_here = not ray.is_initialized()
    if started_here:
        _check_reachable(address)
        local = {"num_cpus": available_cores()} if address is None else {}
        try:
            with _info_lines_dropped():
                ray.init(
                    address=address or "local",  # not a cluster found in $RAY_ADDRESS or /tmp
                    include_dashboard=False,
                    log_to_driver=False,
                    logging_level=logging.WARNING,
                    **local,
                )
        except (ConnectionError, ValueError, RuntimeError) as e:
            raise UserError(f"--address {address}: no Ray cluster there ({e})") from None
    try:
        resources = ray.cluster_resources()
        yield RayCluster(address, resources.get("CPU", 0.0), resources.get("GPU", 0.0))
    finally:
        if started_here:
            ray.shutdown()


CONNECT_TIMEOUT_S = 5.0  # for a HOST:PORT address to answer before Ray is asked to join it


def _check_reachable(address: str | None) -> None:
    """Refuse a HOST:PORT (or ray://HOST:PORT) address where nothing answers, in seconds (Ray
    itself retries such an address for minutes); other addresses are left to Ray."""
    host, _, port = (address or "").removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as e:
        reason = e.strerror or type(e).__name__
        raise UserError(f"--address {address}: no Ray cluster there ({reason})") from None


class RayPool:
    """Ray tasks that make jobs as they are submitted, each holding ``cpus`` CPUs and ``gpus``
    GPUs (``run_ray`` submits a sweep's all at once; ``repro --executor ray`` submits each
    node when its inputs are built). Ray must be initialised (``ray_cluster``).

    The interface is ``LocalPool``'s: a context manager (leaving it by an exception stops it)
    with submit / poll / stop. ``slots`` is the caller's limit (``run_parallel``'s jobs); Ray
    queues what its resources cannot hold yet.
    """

    def __init__(self, slots: int, cpus: float = 1.0, gpus: float = 0.0) -> None:
        self.ray = _ray()
        from ray.util.queue import Queue

        self.slots = slots
        self.events = Queue()
        self.task = self.ray.remote(num_cpus=cpus, num_gpus=gpus)(_run_ray_task)
        self.pending: dict = {}  # task ref -> its job, while not finished

    def __enter__(self) -> RayPool:
        return self

    def __exit__(self, kind, value, trace) -> None:
        if kind is not None:
            self.stop()

    def submit(self, job: CellJob) -> None:
        """Submit ``job`` as a task; its paths are made absolute here (a worker's working
        directory is not the driver's): every node must see them at the same path."""
        job = replace(job, graph=Path(job.graph).absolute())
        self.pending[self.task.remote(job, self.events)] = job

    def poll(self, timeout: float = 0.2) -> Iterator[Event | CellResult]:
        """Wait up to ``timeout`` s for a task to finish; yield the events that came
        meanwhile, then the results of the task that finished (one per cell)."""
        done, _ = self.ray.wait(list(self.pending), num_returns=1, timeout=timeout)
        yield from _drain_ray(self.events)
        for ref in done:
            job = self.pending.pop(ref)
            try:
                results = self.ray.get(ref)
            except Exception as e:  # noqa: BLE001 - the task's worker died
                results = failed_cells(job, f"ray task failed: {_first_line(e)}")
            yield from results

    def stop(self) -> None:
        """Cancel every unfinished task (``_cancel_ray_tasks``)."""
        _cancel_ray_tasks(self.ray, list(self.pending))
        self.pending.clear()


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return f"{type(error).__name__}: {text.splitlines()[0] if text else ''}"


def run_ray(
    jobs: list[CellJob],
    address: str | None,
    cpus_per_cell: float,
    gpus_per_cell: float,
) -> Iterator[Event | CellResult]:
    """Run each job as a Ray task with the declared resources; yield events and results.
    Interrupted, it cancels the tasks (``_cancel_ray_tasks``), then the interrupt goes on.

    Args:
        address: a running cluster ("auto", "HOST:PORT"); None starts a local Ray instance
            on this machine's cores.
    """
    with ray_cluster(address), RayPool(len(jobs), cpus_per_cell, gpus_per_cell) as pool:
        for job in jobs:
            pool.submit(job)
        while pool.pending:
            yield from pool.poll()
        yield from _drain_ray(pool.events)


def _cancel_ray_tasks(ray, refs: list) -> None:
    """Stop a sweep's tasks: queued ones are cancelled, running ones interrupted (Ray raises
    KeyboardInterrupt in them, so a cell leaves as a Ctrl-C'd command does); wait up to
    ``STOP_GRACE_S`` for them to leave (a second Ctrl-C stops the wait)."""
    for ref in reversed(refs):  # the queued ones first (the last submitted), so that no
        try:  # queued task starts in a place a cancelled one frees
            ray.cancel(ref)
        except Exception:  # noqa: BLE001 - finished or unknown meanwhile: nothing to cancel
            pass
    if not refs:
        return
    try:
        ray.wait(refs, num_returns=len(refs), timeout=STOP_GRACE_S)
    except KeyboardInterrupt:
        pass


def _run_ray_task(job: CellJob, events) -> list[CellResult]:
    return run_cell(job, events.put)


def _drain_ray(events) -> Iterator[Event]:
    while not events.empty():
        yield events.get()
