"""Shared fixtures: run ``domain-pipe`` in this process (``run_cli``) or as the real console
script (``dp``, for what crosses the process boundary: signals, closed pipes, exit statuses), the
smoke store every read-only CLI test shares, and throw-away stage packages."""

from __future__ import annotations

import importlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest

# One intra-op thread per test process (subprocesses inherit it). The test networks are tiny,
# and two OpenMP threads on a loaded 2-core machine spin-wait each other: measured here, the SAC
# resume test took 344 s with two threads under load and 16 s with one.
os.environ.setdefault("OMP_NUM_THREADS", "1")


def pytest_configure(config: pytest.Config) -> None:
    import torch

    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))


REPO = Path(__file__).resolve().parents[1]
_SCRIPT = Path(sys.executable).with_name("domain-pipe")
CLI = [str(_SCRIPT)] if _SCRIPT.exists() else [shutil.which("domain-pipe") or "domain-pipe"]
CLEARED_ENV = (
    "DOMAIN_PIPE_STORE",
    "DOMAIN_PIPE_TEST_HANG_AT",
    "DOMAIN_PIPE_GRAPH",
    "DOMAIN_PIPE_STAGES",
    "DOMAIN_PIPE_THREADS",
)


def cli_env(extra: dict | None = None) -> dict:
    """The caller's environment without our variables, with the repo's stages.yaml."""
    env = {k: v for k, v in os.environ.items() if k not in CLEARED_ENV}
    env["DOMAIN_PIPE_GRAPH"] = str(REPO / "stages.yaml")
    env.update(extra or {})
    return env


class Cli:
    """Runs ``domain-pipe`` in a subprocess (cwd: a temp dir, so ./stages.yaml is never picked
    up)."""

    def __init__(self, cwd: Path):
        self.cwd = cwd

    def popen(self, *args: str, env: dict | None = None, **kw) -> subprocess.Popen:
        kw.setdefault("stdout", subprocess.PIPE)
        kw.setdefault("stderr", subprocess.PIPE)
        return subprocess.Popen([*CLI, *args], cwd=self.cwd, env=cli_env(env), text=True, **kw)

    def __call__(
        self, *args: str, env: dict | None = None, timeout: float = 120
    ) -> subprocess.CompletedProcess:
        return subprocess.run(
            [*CLI, *args],
            cwd=self.cwd,
            env=cli_env(env),
            text=True,
            capture_output=True,
            timeout=timeout,
        )


@dataclass
class Result:
    """What one in-process command did: its exit code and everything it printed."""

    code: int
    stdout: str
    stderr: str

    @property
    def returncode(self) -> int:
        """As subprocess.CompletedProcess names it, so one assertion helper reads both."""
        return self.code


class InProcessCli:
    """Runs ``domain-pipe ARGS`` in this process through ``domain_pipe.cli.main(argv)``.

    The command sees what ``Cli`` gives a subprocess: our variables cleared, the repo's
    stages.yaml, ``env`` on top, ``cwd`` a temp dir; stdout and stderr are captured (the stderr
    console prints to whatever ``sys.stderr`` is at print time). What a command changes of this
    process (environment, cwd, torch's thread count) is put back afterwards.
    """

    def __init__(self, cwd: Path):
        self.cwd = cwd

    def __call__(self, *args: str, env: dict | None = None) -> Result:
        from domain_pipe.cli import main, ui

        out, err = io.StringIO(), io.StringIO()
        threads = _torch_threads()
        code: int | None = None
        with pytest.MonkeyPatch.context() as mp:
            for name in CLEARED_ENV:
                mp.delenv(name, raising=False)
            mp.setenv("DOMAIN_PIPE_GRAPH", str(REPO / "stages.yaml"))
            mp.setenv("OMP_NUM_THREADS", os.environ["OMP_NUM_THREADS"])  # set_threads writes it
            for name, value in (env or {}).items():
                mp.setenv(name, value)
            mp.chdir(self.cwd)
            mp.setattr(sys, "stdout", out)
            mp.setattr(sys, "stderr", err)
            # as on a pipe: no colour codes, even if the console was made on a terminal (-s)
            mp.setattr(ui.err_console, "_color_system", None)
            try:
                main(list(args))
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
            finally:
                _set_torch_threads(threads)
        assert code is not None, "main() returned instead of raising SystemExit"
        return Result(code, out.getvalue(), err.getvalue())


def _torch_threads() -> int | None:
    torch = sys.modules.get("torch")
    return torch.get_num_threads() if torch is not None else None


def _set_torch_threads(threads: int | None) -> None:
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(threads or int(os.environ["OMP_NUM_THREADS"]))


@pytest.fixture(scope="session")
def cli_at():
    """Cli(cwd) (console-script subprocesses) for fixtures wider than one test."""
    return Cli


@pytest.fixture(scope="session")
def in_process_at():
    """InProcessCli(cwd) for fixtures wider than one test."""
    return InProcessCli


@pytest.fixture
def dp(tmp_path: Path) -> Cli:
    """The real console script in a subprocess (cwd: tmp_path/cwd)."""
    work = tmp_path / "cwd"
    work.mkdir(exist_ok=True)
    return Cli(work)


@pytest.fixture
def run_cli(tmp_path: Path) -> InProcessCli:
    """``run_cli(*argv, env=...) -> Result(code, stdout, stderr)``: one command, in this
    process (cwd: tmp_path/cwd, the same as ``dp``'s)."""
    work = tmp_path / "cwd"
    work.mkdir(exist_ok=True)
    return InProcessCli(work)


# --------------------------------------------------------------------------- the smoke store

SMOKE_ARGS = ("--profile", "smoke", "--device", "cpu")
TOY_COMMANDS = {  # the four stage commands on the toy, in order (each reuses the previous ones)
    "make-dataset": ("make-dataset", "toy"),
    "fit-model": ("fit-model", "--dataset", "toy"),
    "train-policy": ("train-policy", "--env", "toy", "--algo", "combo"),  # DOMAIN: 17 s, not 7
    "eval-model-error": ("eval-model-error", "--dataset", "toy"),
}


@dataclass
class SmokeStore:
    """A store where ``repro table5``, ``repro fig8`` (smoke profile) and the four toy stage
    commands (smoke profile) ran from clean, in that order, in one session."""

    root: Path  # tmp dir of the fixture (the store is root/store)
    store: Path
    cli: InProcessCli  # cwd: root/cwd
    table5: dict  # `repro table5 --json`
    fig8: dict  # `repro fig8 --json`
    toy_keys: dict[str, str] = field(default_factory=dict)  # toy stage command -> key it built
    toy_commands: dict[str, tuple] = field(default_factory=lambda: dict(TOY_COMMANDS))

    def copy(self, dst: Path) -> Path:
        """A private copy of the store at ``dst`` (for a test that builds or records into it:
        the shared one stays as built)."""
        shutil.copytree(self.store, dst, symlinks=True)
        return dst


def _published(store: Path) -> tuple:
    """What a write would change: the artifacts' manifests and the event index."""
    index = store / "index.jsonl"
    manifests = sorted(p.relative_to(store).as_posix() for p in store.glob("*/*/manifest.json"))
    return manifests, index.read_bytes() if index.exists() else b""


def build_smoke_store(root: Path) -> dict:
    """Build the smoke store at ``root/store`` from clean, in this process (cwd ``root/cwd``):
    ``{"table5", "fig8"}`` (the repro JSONs) and ``{"toy_keys"}``, also written to
    ``root/built.json``."""
    (root / "cwd").mkdir(parents=True, exist_ok=True)
    cli, store = InProcessCli(root / "cwd"), root / "store"

    def run(*args: str) -> dict:
        res = cli(*args, *SMOKE_ARGS, "--store", str(store), "--json")
        assert res.code == 0, f"{args}: rc={res.code}\n{res.stderr}"
        return json.loads(res.stdout)

    built = {"table5": run("repro", "table5"), "fig8": run("repro", "fig8"), "toy_keys": {}}
    for name, args in TOY_COMMANDS.items():
        out = run(*args)
        assert out["cached"] is False, (name, out)
        built["toy_keys"][name] = out["key"]
    (root / "built.json").write_text(json.dumps(built))
    return built


# A child process that builds the smoke store while this one runs the tests that need none: the
# suite runs on one core (one torch thread), the build (~2-3 min) on the other.
_BUILD_IN_CHILD = """
import sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
import conftest
conftest.build_smoke_store(Path(sys.argv[2]))
"""
_BACKGROUND: dict = {}  # "build": (Popen, root) while the child runs


@pytest.hookimpl(trylast=True)  # after -m / -k deselected what will not run
def pytest_collection_modifyitems(session, config, items) -> None:
    """When a selected test needs the smoke store: start building it in a child process, and run
    the modules that need it last (so that the build overlaps every other module)."""
    needs = {i.nodeid.split("::")[0] for i in items if "smoke_store" in i.fixturenames}
    if not needs or "build" in _BACKGROUND or config.option.collectonly:
        return
    items[:] = [i for i in items if i.nodeid.split("::")[0] not in needs] + [
        i for i in items if i.nodeid.split("::")[0] in needs
    ]
    root = Path(tempfile.mkdtemp(prefix="domain-pipe-smoke-"))
    with open(root / "build.log", "w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-c", _BUILD_IN_CHILD, str(Path(__file__).parent), str(root)],
            cwd=root,
            env=cli_env({"OMP_NUM_THREADS": os.environ["OMP_NUM_THREADS"]}),
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    _BACKGROUND["build"] = (proc, root)


def pytest_unconfigure(config) -> None:
    """A build nobody waited for (the session stopped early) is stopped; its files go."""
    if "build" in _BACKGROUND:
        proc, root = _BACKGROUND.pop("build")
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="session")
def smoke_store(tmp_path_factory) -> Iterator[SmokeStore]:
    """Built once per test run, from clean (in the background child started at collection, else
    here). Tests only read it (status, list, show, verify, gc dry runs, dataset info, a
    read-only mount of it); a test that runs a command which may write (repro, sweep,
    robustness, report, a stage command) works on ``smoke_store.copy()``. At the end of the
    session the store must hold what it held when it was built."""
    if "build" in _BACKGROUND:
        proc, root = _BACKGROUND["build"]
        code = proc.wait()
        assert code == 0, (
            f"building the smoke store failed (rc={code}):\n"
            + ((root / "build.log").read_text()[-6000:])
        )
        built = json.loads((root / "built.json").read_text())
    else:
        root = tmp_path_factory.mktemp("smoke")
        built = build_smoke_store(root)
    store = root / "store"
    smoke = SmokeStore(
        root, store, InProcessCli(root / "cwd"), built["table5"], built["fig8"], built["toy_keys"]
    )
    published = _published(store)
    yield smoke
    assert _published(store) == published, "a test wrote into the shared smoke store"


@pytest.fixture(scope="session")
def table5_smoke(smoke_store) -> tuple[InProcessCli, Path, dict]:
    """(in-process cli, shared smoke store, `repro table5 --profile smoke --json` from clean):
    the smoke grid is hopper-medium-replay, λ × H, seed 0. Read only: copy the store to write."""
    return smoke_store.cli, smoke_store.store, smoke_store.table5


def read_until(
    proc: subprocess.Popen, stream, marker: str, limit_s: float = 60.0
) -> tuple[str, list[str]]:
    """Read ``stream`` line by line until a line containing ``marker``; fail at EOF.

    The watchdog only kills a process that never shows the marker (a broken hook), so a
    failing test ends instead of hanging; it is not used to synchronise anything.
    """
    watchdog = threading.Timer(limit_s, proc.kill)
    watchdog.start()
    seen = []
    try:
        for line in stream:
            seen.append(line.rstrip("\n"))
            if marker in line:
                return line.rstrip("\n"), seen
    finally:
        watchdog.cancel()
    pytest.fail(f"process ended (rc={proc.wait()}) before printing {marker!r}; saw {seen}")


class TmpPackage:
    """A throw-away top-level package on sys.path, with edits that always change the mtime."""

    def __init__(self, root: Path):
        self.src = root
        self.name = f"dpt_{uuid.uuid4().hex[:10]}"
        self.dir = root / self.name
        self.dir.mkdir(parents=True)
        (self.dir / "__init__.py").write_text("")

    def path(self, rel: str) -> Path:
        return self.dir / rel

    def write(self, rel: str, text: str) -> Path:
        path = self.dir / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        existed = path.exists()
        old = path.stat().st_mtime_ns if existed else 0
        path.write_text(textwrap.dedent(text).replace("PKG", self.name))
        if existed:
            # hashing.py caches digests by (path, mtime_ns) and .pyc files by whole-second
            # mtime + size: make every edit visible to both, however fast the test runs.
            st = path.stat()
            new = max(st.st_mtime_ns, old) + 2_000_000_000
            os.utime(path, ns=(st.st_atime_ns, new))
        importlib.invalidate_caches()
        return path

    def edit(self, rel: str, old: str, new: str) -> None:
        text = (self.dir / rel).read_text()
        assert old in text, f"{old!r} not in {rel}"
        self.write(rel, text.replace(old, new, 1))

    def purge(self) -> None:
        """Forget the imported modules (as a new process would)."""
        for mod in [m for m in sys.modules if m == self.name or m.startswith(self.name + ".")]:
            del sys.modules[mod]
        importlib.invalidate_caches()


@pytest.fixture
def tmp_package(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """A factory of TmpPackage under tmp_path/src (on sys.path for this test only)."""
    src = tmp_path / "src"
    src.mkdir()
    monkeypatch.syspath_prepend(str(src))
    made: list[TmpPackage] = []

    def make() -> TmpPackage:
        pkg = TmpPackage(src)
        made.append(pkg)
        return pkg

    yield make
    for pkg in made:
        pkg.purge()


class Terminal:
    """Ctrl-C as a terminal sends it: ``preexec`` starts a child in its own process group with
    SIGINT not ignored; ``ctrl_c`` sends SIGINT to that group and waits for the process."""

    @staticmethod
    def preexec() -> None:
        os.setpgrp()
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    @staticmethod
    def ctrl_c(proc: subprocess.Popen, wait_s: float) -> tuple[int, float, float, str]:
        """(exit code, time.time() of the signal, seconds to exit, its stderr, then closed)."""
        signalled, start = time.time(), time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        try:
            code = proc.wait(timeout=wait_s)
        finally:
            proc.kill()
        took = time.monotonic() - start
        err = proc.stderr.read()
        proc.stderr.close()
        return code, signalled, took, err


@pytest.fixture(scope="session")
def terminal() -> type[Terminal]:
    return Terminal


@pytest.fixture(name="read_until", scope="session")  # a function: fixtures of any scope take it
def _read_until_fixture():
    return read_until


@pytest.fixture
def repo_root() -> Path:
    return REPO


def _sh(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True)


@contextmanager
def read_only_mount(src: Path, dst: Path) -> Iterator[Path]:
    """``src`` bind-mounted read-only at ``dst`` (created), unmounted on exit. As root, chmod
    stops no write, so a read-only store needs a mount; the test is skipped, saying why, where
    mounting is not permitted."""
    dst.mkdir()
    try:
        res = _sh("mount", "--bind", str(src), str(dst))
    except OSError as e:
        pytest.skip(f"read-only store tests need `mount` (bind mounts): {e}")
    if res.returncode != 0:
        pytest.skip(f"read-only store tests need permission to bind-mount: {res.stderr.strip()}")
    try:
        res = _sh("mount", "-o", "remount,ro,bind", str(dst))
        if res.returncode != 0:
            pytest.skip(f"cannot remount a bind mount read-only: {res.stderr.strip()}")
        with pytest.raises(OSError):  # the mount really refuses writes
            (dst / "probe").write_text("x")
        yield dst
    finally:
        if _sh("umount", str(dst)).returncode != 0:
            _sh("umount", "-l", str(dst))


@pytest.fixture(name="read_only_mount", scope="session")
def _read_only_mount_fixture():
    return read_only_mount


def write_random_d4rl(
    path: Path, obs_dim: int, act_dim: int, n: int = 1000, episode: int = 100
) -> Path:
    """A valid D4RL file of ``n`` random transitions, episodes of ``episode`` steps ending by
    time limit (the last one too); its name says nothing of the env unless ``path`` does."""
    import h5py
    import numpy as np

    rng = np.random.default_rng(0)
    timeouts = (np.arange(n) % episode) == episode - 1
    timeouts[-1] = True
    arrays = {
        "observations": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
        "rewards": rng.normal(size=n).astype(np.float32),
        "next_observations": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "terminals": np.zeros(n, bool),
        "timeouts": timeouts,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        for key, value in arrays.items():
            f.create_dataset(key, data=value)
    return path


@pytest.fixture(name="write_random_d4rl", scope="session")
def _write_random_d4rl_fixture():
    return write_random_d4rl


STAGE_A = '''\
"""Stage a: n -> helper.scale(n)."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass

from domain_pipe.store.stage import RunContext, StageResult, StageSpec

from . import helper


@dataclass(frozen=True)
class Params:
    n: int = 3
    seed: int = 0


def run(ctx: RunContext) -> StageResult:
    with open(os.environ["DPT_CALLS"], "a") as f:
        f.write("a\\n")
    value = helper.scale(ctx.params.n)
    (ctx.out_dir / "a.json").write_text(json.dumps({"value": value}))
    return StageResult(outputs={"a": "a.json"}, metrics={"value": value})


STAGE = StageSpec(name="a", params_type=Params, inputs=(), run=run, module=__name__)
'''

STAGE_B = '''\
"""Stage b: a's value + k."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass

from domain_pipe.store.stage import RunContext, StageResult, StageSpec


@dataclass(frozen=True)
class Params:
    k: int = 1


def run(ctx: RunContext) -> StageResult:
    with open(os.environ["DPT_CALLS"], "a") as f:
        f.write("b\\n")
    value = json.loads(ctx.inputs["a"].file("a").read_text())["value"] + ctx.params.k
    (ctx.out_dir / "b.json").write_text(json.dumps({"value": value}))
    return StageResult(outputs={"b": "b.json"}, metrics={"value": value})


STAGE = StageSpec(name="b", params_type=Params, inputs=("a",), run=run, module=__name__)
'''

HELPER = '''\
"""Helper imported by stage a (a transitive project import)."""


def scale(x):
    return x * 2
'''

STAGE_BOOM = '''\
"""A stage that fails like ordinary code does."""
from __future__ import annotations

from dataclasses import dataclass

from domain_pipe.store.stage import RunContext, StageResult, StageSpec


@dataclass(frozen=True)
class Params:
    pass


def run(ctx: RunContext) -> StageResult:
    (ctx.out_dir / "half.txt").write_text("partial")
    raise RuntimeError("boom: deliberate failure")


STAGE = StageSpec(name="boom", params_type=Params, inputs=(), run=run, module=__name__)
'''

STAGES_YAML = """\
default_profile: dev
profiles:
  dev: small
  big: larger
stages:
  a:
    module: PKG.stage_a
    params:
      big: {n: 5}
  b:
    module: PKG.stage_b
  boom:
    module: PKG.stage_boom
nodes:
  na: {stage: a}
  nb: {stage: b, inputs: {a: na}}
  nboom: {stage: boom}
targets:
  t: [nb]
  all: [t]
  fails: [nboom]
"""


class MiniPipeline:
    """A two-stage pipeline (na -> nb, plus a failing nboom) in a TmpPackage."""

    def __init__(self, pkg: TmpPackage, calls: Path):
        self.pkg = pkg
        self.calls = calls
        pkg.write("helper.py", HELPER)
        pkg.write("stage_a.py", STAGE_A)
        pkg.write("stage_b.py", STAGE_B)
        pkg.write("stage_boom.py", STAGE_BOOM)
        self.yaml = pkg.src / "stages.yaml"
        self.yaml.write_text(STAGES_YAML.replace("PKG", pkg.name))

    def module(self, short: str) -> str:
        return f"{self.pkg.name}.{short}"

    def take_calls(self) -> list[str]:
        """Stage runs since the last call (each run appends its stage name)."""
        text = self.calls.read_text() if self.calls.exists() else ""
        self.calls.write_text("")
        return text.split()

    def env(self) -> dict:
        """Environment for a CLI subprocess using this pipeline."""
        path = os.pathsep.join([str(self.pkg.src), os.environ.get("PYTHONPATH", "")]).rstrip(
            os.pathsep
        )
        return {
            "DOMAIN_PIPE_GRAPH": str(self.yaml),
            "PYTHONPATH": path,
            "DPT_CALLS": str(self.calls),
        }


@pytest.fixture
def mini(tmp_package, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> MiniPipeline:
    calls = tmp_path / "calls.log"
    monkeypatch.setenv("DPT_CALLS", str(calls))
    return MiniPipeline(tmp_package(), calls)
