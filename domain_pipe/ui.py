"""Terminal plumbing shared by every command: stderr console, progress, JSON, exit codes."""

from __future__ import annotations

import json
import os
import sys
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from .errors import CommandError, UserError
from .store.pipeline import Hooks, Outcome, Pipeline, PlannedNode, Project
from .store.pipeline import open_pipeline as _open_pipeline

err_console = Console(stderr=True, highlight=False)
STORE_ENV = "DOMAIN_PIPE_STORE"
STAGES_ENV = "DOMAIN_PIPE_STAGES"
PACKAGE_DIR = Path(__file__).resolve().parent

PROJECT = Project(
    package="domain_pipe",
    exclude=("domain_pipe.store", "domain_pipe.cli"),  # plumbing: never part of a stage's key
    keyed_packages=("torch", "mujoco", "gymnasium"),  # major versions enter every key
    recorded_packages=(
        "torch",
        "numpy",
        "mujoco",
        "gymnasium",
        "h5py",
        "minari",
        "pandas",
        "matplotlib",
        "typer",
        "rich",
        "pyyaml",
        "domain-pipe",
    ),
    repo_root=PACKAGE_DIR.parent,
    command="domain-pipe",
    verify_hint="run `domain-pipe verify`",
    hang_env="DOMAIN_PIPE_TEST_HANG_AT",  # test hook: block at a named point so a test can kill -9
)
"""This project as the store sees it: what enters keys and manifests, and its messages."""


def stages_file() -> Path:
    """stages.yaml: $DOMAIN_PIPE_STAGES, else ./stages.yaml, else the one beside the package."""
    if os.environ.get(STAGES_ENV):
        return Path(os.environ[STAGES_ENV])
    local = Path("stages.yaml")
    return local if local.exists() else PACKAGE_DIR.parent / "stages.yaml"


def open_pipeline(store: Path | None, stages: Path | None = None) -> Pipeline:
    """This project's pipeline.

    Args:
        store: the store directory [default: $DOMAIN_PIPE_STORE, else ./artifacts].
        stages: the stages.yaml [default: ``stages_file()``].
    """
    root = store or Path(os.environ.get(STORE_ENV, "artifacts"))
    return _open_pipeline(stages or stages_file(), root, PROJECT)


def resolve_device(device: str) -> str:
    """'auto' -> cuda when available, else cpu; 'cuda' without a GPU is a usage error."""
    if device not in ("auto", "cpu", "cuda"):
        raise UserError(f"--device must be auto, cpu or cuda, not {device!r}")
    if device == "cpu":
        return "cpu"
    import torch

    if torch.cuda.is_available():
        return "cuda"
    if device == "cuda":
        raise UserError("--device cuda: no CUDA device is available here")
    return "cpu"


class RichHooks(Hooks):
    """Runner callbacks drawing one progress bar per running stage on stderr."""

    def __init__(self, quiet: bool = False):
        super().__init__()
        self.quiet = quiet
        self._progress: Progress | None = None
        self._tasks: dict[str, int] = {}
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
        if self._progress is None:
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
        if self._progress is not None:
            self._progress.stop()
            self._progress, self._tasks = None, {}

    def _log(self, message: str, markup: bool = True) -> None:
        if not self.quiet:
            err_console.print(message, markup=markup, highlight=False)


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


def fail(message: str, code: int) -> None:
    err_console.print(f"[red]error:[/] {escape(message)}", soft_wrap=True)
    raise SystemExit(code)


@contextmanager
def exit_codes(debug: bool) -> Iterator[None]:
    """Map exceptions to the exit-code contract: 2 bad input, 1 a stage failed."""
    try:
        yield
    except CommandError as e:
        if debug:
            traceback.print_exc()
        fail(str(e), e.exit_code)
    except KeyboardInterrupt:
        fail("interrupted; rerun the same command to resume", 130)
    except Exception as e:  # noqa: BLE001 - the contract is one line unless --debug
        if debug:
            traceback.print_exc()
        fail(f"{type(e).__name__}: {e} (rerun with --debug for the traceback)", 1)
