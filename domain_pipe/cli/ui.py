"""Terminal plumbing shared by every command: stderr console, progress, JSON, exit codes."""

from __future__ import annotations

import json
import os
import sys
import time
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console
from rich.markup import escape

from domain_pipe.core.errors import CommandError, UserError
from domain_pipe.core.graph_file import find_graph
from domain_pipe.core.host import EMULATED, cpu_has_bf16_units
from domain_pipe.core.project import PROJECT
from domain_pipe.core.runtime import set_threads
from domain_pipe.store.pipeline import Hooks, Outcome, Pipeline, PlannedNode
from domain_pipe.store.pipeline import open_pipeline as _open_pipeline

if TYPE_CHECKING:
    from rich.progress import Progress

err_console = Console(stderr=True, highlight=False, soft_wrap=True)  # log files: no hard wraps
STORE_ENV = "DOMAIN_PIPE_STORE"
PROGRESS_ENV = "DOMAIN_PIPE_PROGRESS_EVERY"  # seconds between plain progress lines (no TTY)
PLAIN_PROGRESS_EVERY_S = 30.0


class GlobalOptions:
    """Options given before the command (``domain-pipe --graph PATH COMMAND``)."""

    graph: Path | None = None  # --graph: the pipeline graph [default: see graph_file.find_graph]


def store_root(store: Path | None) -> Path:
    """--store, else $DOMAIN_PIPE_STORE, else ./artifacts."""
    return store or Path(os.environ.get(STORE_ENV) or "artifacts")


def open_pipeline(
    store: Path | None,
    *,
    existing: bool = False,
    graph: Path | None = None,
    device: str = "auto",
) -> Pipeline:
    """This project's pipeline, on the graph of ``find_graph(--graph)``.

    Args:
        store: the store directory [default: $DOMAIN_PIPE_STORE, else ./artifacts].
        existing: the command only reads the store (status, verify, gc, list, show), so it must
            exist already.
        graph: the pipeline graph [default: ``find_graph(--graph)``].
        device: the command's --device: params left at ``auto`` (the cpu profile's precision)
            are chosen for it when planning (``core/host.py``).
    Raises:
        UserError: the store path, or the nearest existing path above it, is a file, or
            (``existing``) there is no store there.
    """
    root = store_root(store)
    if root.exists() and not root.is_dir():
        raise UserError(f"--store {root}: not a directory")
    above = next((p for p in root.parents if p.exists()), None)  # where it would be created
    if above is not None and not above.is_dir():
        raise UserError(f"--store {root}: {above} is a file, not a directory")
    if existing and not root.is_dir():
        raise UserError(f"--store {root}: no store there (nothing was built with this --store)")
    host = PROJECT.host(device) if PROJECT.host else None
    return _open_pipeline(graph or find_graph(GlobalOptions.graph), root, PROJECT, host)


def note_if_no_store(pipeline: Pipeline) -> None:
    """A plan shown against a store that does not exist yet (``--dry-run``, ``dag``): say so
    on stderr, so that a misspelled --store is not read as "everything is missing"."""
    root = pipeline.store.root
    if not root.is_dir():
        err_console.print(
            f"note: no store at {root} yet (nothing was built with this --store): every node "
            "is missing",
            markup=False,
            highlight=False,
        )


def check_compute(device: str, threads: int | None) -> None:
    """Refuse a bad ``--device`` or ``--threads`` before anything is planned (imports no torch)."""
    if device not in ("auto", "cpu", "cuda"):
        raise UserError(f"--device must be auto, cpu or cuda, not {device!r}")
    if threads is not None and threads < 1:
        raise UserError(f"--threads: must be > 0, got {threads}")


def setup_compute(device: str, threads: int | None = None) -> str:
    """Set torch's intra-op threads (``--threads``, else ``runtime.default_threads()``) and
    resolve ``--device``: 'auto' -> cuda when available, else cpu; 'cuda' without a GPU is a
    usage error. Imports torch unless the device is 'cpu', so commands call it only when they
    are about to run a stage.

    Returns: "cpu" or "cuda".
    """
    check_compute(device, threads)
    set_threads(threads)
    if device == "cpu":
        return "cpu"
    import torch

    if torch.cuda.is_available():
        return "cuda"
    if device == "cuda":
        raise UserError("--device cuda: no CUDA device is available here")
    return "cpu"


def warn_emulated_bf16(pipeline: Pipeline, plan: list[PlannedNode], device: str) -> None:
    """One line on stderr where ``plan`` is about to train at a forced bf16 (``--precision
    bf16``, ``--set NODE.precision=bf16``; ``auto`` never picks bf16 there) on a CPU that has
    no bf16 units: torch then emulates them, 16–24× slower than fp32 (docs/design.md §7.2)."""
    if device != "cpu" or cpu_has_bf16_units() is not False:
        return
    bf16 = [
        p.node
        for p in plan
        if getattr(p.params, "precision", None) == "bf16"
        and pipeline.store.get(p.stage.name, p.key) is None
    ]
    if bf16:
        err_console.print(
            f"warning: {len(bf16)} run(s) ({bf16[0]}{', ...' if len(bf16) > 1 else ''}) train at "
            "bf16 and this CPU has no bf16 units (no amx_bf16 or avx512_bf16 in /proc/cpuinfo): "
            f"torch emulates them, {EMULATED}; --precision auto or fp32 (--set "
            "NODE.precision=auto) trains fp32 (other keys, other numbers)",
            markup=False,
            highlight=False,
        )


class RichHooks(Hooks):
    """Runner callbacks drawing one progress bar per running stage on stderr."""

    def __init__(self, quiet: bool = False):
        super().__init__()
        self.quiet = quiet
        self._progress: Progress | None = None
        self._tasks: dict[str, int] = {}
        self._plain = None if err_console.is_terminal else PlainProgress(_plain_every())
        self.on_start = self._start
        self.on_done = self._done
        self.on_wait = self._wait
        self.progress = self._advance
        self.log = lambda message: self._log(message, markup=False)  # stage text: no markup

    def _start(self, planned: PlannedNode) -> None:
        self._log(f"[bold]running[/] {planned.node} ({planned.stage.name}) key {planned.key}")

    def _done(self, outcome: Outcome) -> None:
        self._stop_bar()
        what = "cached" if outcome.cached else "built"
        self._log(
            f"{'[dim]' if outcome.cached else '[green]'}{what}[/] {outcome.node:<22} "
            f"{outcome.ref.stage}/{outcome.ref.key}"
        )

    def _wait(self, planned: PlannedNode, holder: dict) -> None:
        who = f"pid {holder.get('pid')} on {holder.get('host')}" if holder else "another process"
        self._log(f"waiting: {planned.node} key {planned.key} is being built by {who}")

    def _advance(self, description: str, completed: float, total: float | None) -> None:
        if self.quiet:
            return
        if self._plain is not None:
            line = self._plain.update(description, completed, total)
            if line:
                self._log(line, markup=False)
            return
        if self._progress is None:
            from rich.progress import (  # a terminal bar: not loaded by commands that refuse
                BarColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                TextColumn("{task.completed:.0f}/{task.total:.0f}"),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                console=err_console,
                transient=True,
            )
            self._progress.start()
        key = description.split(" ")[0]
        if key not in self._tasks:
            self._tasks[key] = self._progress.add_task(description, total=total)
        self._progress.update(
            self._tasks[key], completed=completed, total=total, description=description
        )

    def _stop_bar(self) -> None:
        if self._plain is not None:
            self._plain.reset()
        if self._progress is not None:
            self._progress.stop()
            self._progress, self._tasks = None, {}

    def _log(self, message: str, markup: bool = True) -> None:
        if not self.quiet:
            err_console.print(message, markup=markup, highlight=False)


def _plain_every() -> float:
    try:
        return float(os.environ.get(PROGRESS_ENV) or PLAIN_PROGRESS_EVERY_S)
    except ValueError:
        return PLAIN_PROGRESS_EVERY_S


class PlainProgress:
    """Progress as a plain line every ``every_s`` seconds (stderr is a log file, not a TTY):
    ``domain 1200/2000 (60%) score 12.3 | 41/s | ETA 00:00:19``.

    Args:
        every_s: seconds between lines of one task (its first update always prints).
    """

    def __init__(self, every_s: float, clock=time.monotonic):
        self.every_s = every_s
        self.clock = clock
        self.reset()

    def reset(self) -> None:
        self._first: dict[str, tuple[float, float]] = {}  # task -> (time, completed)
        self._last: dict[str, float] = {}  # task -> time of its last line

    def update(self, description: str, completed: float, total: float | None) -> str | None:
        """The line to print for this update, or None when the last one is too recent."""
        task, now = description.split(" ")[0], self.clock()
        start_t, start_done = self._first.setdefault(task, (now, completed))
        if task in self._last and now - self._last[task] < self.every_s:
            if total is None or completed < total:
                return None
        self._last[task] = now
        rate = (completed - start_done) / (now - start_t) if now > start_t else None
        done = f"{completed:.0f}/{total:.0f} ({100 * completed / total:.0f}%)" if total else ""
        eta = f" | ETA {_hms((total - completed) / rate)}" if rate and total else ""
        speed = f" | {rate:.3g}/s" if rate else ""
        rest = description[len(task) :].strip()
        return " ".join(p for p in (task, done or f"{completed:.0f}", rest) if p) + speed + eta


def _hms(seconds: float) -> str:
    """``27:46:40`` (hours are not wrapped at a day)."""
    minutes, secs = divmod(max(0, round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours:02d}:{minutes:02d}:{secs:02d}"


def emit_json(obj: dict) -> None:
    """The one machine-readable result on stdout."""
    sys.stdout.write(json.dumps(obj, indent=None, sort_keys=True, default=str) + "\n")
    sys.stdout.flush()


def print_outcome(outcome: Outcome, as_json: bool) -> None:
    """A stage command's result: the key it produced or reused (stdout)."""
    if as_json:
        emit_json(outcome.as_json())
        return
    what = "reused cached artifact" if outcome.cached else "built"
    print(f"{outcome.ref.stage} {outcome.ref.key} ({what})")
    print(f"  path: {outcome.ref.path}")
    for name, rel in outcome.ref.manifest.get("outputs", {}).items():
        print(f"  {name}: {outcome.ref.path / rel}")


def fail(message: str, code: int, as_json: bool = False) -> None:
    """One line on stderr (and, with --json, ``{"error", "exit_code"}`` on stdout), then exit."""
    err_console.print(f"[red]error:[/] {escape(message)}", soft_wrap=True)
    if as_json:
        emit_json({"error": message, "exit_code": code})
    raise SystemExit(code)


@contextmanager
def exit_codes(debug: bool, as_json: bool = False) -> Iterator[None]:
    """Map exceptions to the exit-code contract: 2 bad input, 1 a stage failed (a closed stdout
    pipe is left to ``quiet_broken_pipe``)."""
    try:
        yield
    except BrokenPipeError:
        quiet_broken_pipe()  # here: click would turn it into exit 1
    except CommandError as e:
        if debug:
            traceback.print_exc()
        fail(str(e), e.exit_code, as_json)
    except KeyboardInterrupt:
        fail("interrupted; rerun the same command to resume", 130, as_json)
    except Exception as e:  # noqa: BLE001 - the contract is one line unless --debug
        if debug:
            traceback.print_exc()
        fail(f"{type(e).__name__}: {e} (rerun with --debug for the traceback)", 1, as_json)


def quiet_broken_pipe() -> None:
    """``domain-pipe list | head -1``: the reader left; exit 0 without a traceback (stdout is
    pointed at /dev/null so the interpreter's final flush cannot fail again)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    raise SystemExit(0)
