"""A non-editable install runs anywhere: the graph ships inside the package and is found.

The wheel tests build a wheel from a copy of this repository offline (``pip wheel
--no-build-isolation``: setuptools comes from the test extra), install it with ``--no-deps``
into a fresh venv whose only link to this one is a ``.pth`` line naming this venv's
site-packages (so torch and friends import without a download, while the editable
domain_pipe of this venv stays invisible: ``.pth`` files in a directory added that way are not
processed), and run the console script from an empty directory.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from domain_pipe.core import graph_file
from domain_pipe.core.errors import UserError

REPO = Path(__file__).resolve().parents[1]
TOP_LEVEL_SKIPPED = {".git", ".venv", "artifacts", "build", "dist", "MUJOCO_LOG.TXT"}
SKIPPED_ANYWHERE = {"__pycache__", ".pytest_cache", ".ruff_cache"}
OUR_ENV = (
    "DOMAIN_PIPE_GRAPH",
    "DOMAIN_PIPE_STAGES",
    "DOMAIN_PIPE_STORE",
    "DOMAIN_PIPE_TEST_HANG_AT",
)


# --------------------------------------------------------------------------- the two copies


def test_shipped_graph_matches_top_level() -> None:
    top, shipped = REPO / "stages.yaml", REPO / "domain_pipe" / "stages.yaml"
    assert graph_file.top_level_graph() == top
    assert graph_file.SHIPPED.resolve() == shipped
    assert shipped.is_file(), f"{shipped} is missing: run `python -m domain_pipe.core.graph_file`"
    assert shipped.read_bytes() == top.read_bytes(), (
        f"{shipped} (shipped in the wheel) differs from {top} (the one you edit): "
        "run `python -m domain_pipe.core.graph_file` to copy it over"
    )
    assert graph_file.in_sync()
    assert graph_file.source_root() == REPO


# --------------------------------------------------------------------------- lookup order


@pytest.fixture
def graphs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, Path]:
    """Three candidate graphs and an empty cwd ('cwd'), neither variable set."""
    for var in (graph_file.GRAPH_ENV, graph_file.LEGACY_ENV):
        monkeypatch.delenv(var, raising=False)
    made = {}
    for name in ("explicit", "graph_env", "legacy_env"):
        made[name] = tmp_path / f"{name}.yaml"
        made[name].write_text(f"# {name}\n")
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    made["cwd"] = cwd
    return made


def test_find_graph_order(graphs: dict[str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    find = graph_file.find_graph
    assert find() == graph_file.SHIPPED  # nothing else: the copy inside the package
    assert graph_file.SHIPPED.is_file()

    (graphs["cwd"] / "stages.yaml").write_text("# local\n")
    assert find() == Path("stages.yaml")
    assert find().resolve() == (graphs["cwd"] / "stages.yaml").resolve()

    monkeypatch.setenv(graph_file.LEGACY_ENV, str(graphs["legacy_env"]))
    assert find() == graphs["legacy_env"]  # the old variable beats ./stages.yaml

    monkeypatch.setenv(graph_file.GRAPH_ENV, "")
    assert find() == graphs["legacy_env"]  # set but empty counts as unset

    monkeypatch.setenv(graph_file.GRAPH_ENV, str(graphs["graph_env"]))
    assert find() == graphs["graph_env"]  # the new variable beats the old one

    assert find(graphs["explicit"]) == graphs["explicit"]  # --graph beats everything
    assert find(str(graphs["explicit"])) == graphs["explicit"]


def test_find_graph_missing_paths_are_usage_errors(
    graphs: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    (graphs["cwd"] / "stages.yaml").write_text("# local: never a silent fallback\n")

    with pytest.raises(UserError, match=r"^--graph x\.yaml: no such file$") as info:
        graph_file.find_graph(Path("x.yaml"))
    assert info.value.exit_code == 2

    with pytest.raises(UserError, match="--graph .*: not a file"):
        graph_file.find_graph(graphs["cwd"])

    for var in (graph_file.LEGACY_ENV, graph_file.GRAPH_ENV):  # GRAPH_ENV last: it wins
        monkeypatch.setenv(var, "gone.yaml")
        with pytest.raises(UserError, match=rf"^\${var}=gone\.yaml: no such file$") as info:
            graph_file.find_graph()
        assert info.value.exit_code == 2


def test_sync_refuses_outside_a_checkout(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(graph_file, "top_level_graph", lambda: tmp_path / "stages.yaml")
    with pytest.raises(UserError, match="source checkout"):
        graph_file.sync()
    assert graph_file.main(["--check"]) == 1


# --------------------------------------------------------------------------- the wheel


def _clean_env(**extra: str) -> dict[str, str]:
    """The environment without our variables or anything that could point at this checkout."""
    dropped = (*OUR_ENV, "PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "PYTHONSTARTUP")
    env = {k: v for k, v in os.environ.items() if k not in dropped and not k.startswith("PIP_")}
    env.update(
        OMP_NUM_THREADS="1",
        PYTHONNOUSERSITE="1",
        PIP_NO_INDEX="1",  # offline: nothing may be downloaded
        PIP_DISABLE_PIP_VERSION_CHECK="1",
        PIP_NO_INPUT="1",
        **extra,
    )
    return env


def _run(cmd: list, cwd: Path, timeout: float = 180, **env: str):
    """Run ``cmd`` (never from this checkout: ``python -c`` and ``-m`` import from the cwd)."""
    res = subprocess.run(
        [str(c) for c in cmd],
        cwd=cwd,
        env=_clean_env(**env),
        text=True,
        capture_output=True,
        timeout=timeout,
    )
    assert res.returncode == 0, (
        f"{' '.join(map(str, cmd))} -> {res.returncode}\n"
        f"stdout:\n{res.stdout[-4000:]}\nstderr:\n{res.stderr[-4000:]}"
    )
    return res


def copy_repo(dst: Path) -> Path:
    """The repository as a fresh checkout has it: no venv, store, caches or build outputs."""

    def ignore(directory: str, names: list[str]) -> set[str]:
        top = Path(directory) == REPO
        return {
            n
            for n in names
            if n in SKIPPED_ANYWHERE
            or n.endswith((".egg-info", ".pyc"))
            or (top and n in TOP_LEVEL_SKIPPED)
        }

    shutil.copytree(REPO, dst, ignore=ignore, symlinks=True)
    return dst


def build_wheel(src: Path, dist: Path) -> Path:
    """``pip wheel`` of ``src`` offline with this interpreter's setuptools."""
    found = importlib.util.find_spec("setuptools") and importlib.metadata.version("setuptools")
    assert found and tuple(map(int, found.split(".")[:2])) >= (70, 1), (
        f"the wheel is built without build isolation, with the setuptools of {sys.executable}: "
        f"it needs setuptools>=70.1 (bdist_wheel built in), found {found or 'none'}; "
        "`pip install -e '.[test]'` installs it"
    )
    _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation"]
        + ["--no-index", "-q", "-w", dist, src],
        cwd=src.parent,
    )
    (wheel,) = dist.glob("domain_pipe-*.whl")
    return wheel


def base_python() -> Path:
    """The interpreter this venv was made from (same version: this venv's torch imports)."""
    base = Path(getattr(sys, "_base_executable", "") or sys.executable)
    if not base.exists():
        base = Path(sys.base_prefix) / "bin" / "python3"
    return base


def fresh_venv(root: Path, wheel: Path) -> Path:
    """A new venv with only ``wheel`` installed in it, seeing this venv's third-party packages.

    The wheel goes in before the ``.pth`` link, so that pip cannot see (nor uninstall) the
    editable domain-pipe of this venv.
    """
    _run([base_python(), "-m", "venv", root], cwd=root.parent)
    python = root / "bin" / "python"
    _run([python, "-m", "pip", "install", "--no-deps", "--no-index", "-q", wheel], cwd=root)
    purelib = _run(
        [python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], cwd=root
    )
    ours = dict.fromkeys(sysconfig.get_path(k) for k in ("purelib", "platlib"))
    Path(purelib.stdout.strip(), "zz_parent_venv.pth").write_text("\n".join(ours) + "\n")
    return root


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("wheel")
    return build_wheel(copy_repo(work / "repo"), work / "dist")


def test_wheel_contains_graph(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    assert "domain_pipe/stages.yaml" in names
    assert "domain_pipe/core/graph_file.py" in names
    assert not [n for n in names if n.startswith("tests/")], names
    assert "stages.yaml" not in names  # only the package's copy: nothing at site-packages/
    shipped = zipfile.ZipFile(wheel).read("domain_pipe/stages.yaml")
    assert shipped == (REPO / "domain_pipe" / "stages.yaml").read_bytes()


@pytest.mark.slow  # a fresh venv, and the installed console script run three times
def test_wheel_install_runs_from_empty_dir(wheel: Path, tmp_path: Path) -> None:
    venv = fresh_venv(tmp_path / "fresh", wheel)
    python, cli = venv / "bin" / "python", venv / "bin" / "domain-pipe"
    assert cli.exists()

    empty, store = tmp_path / "empty", tmp_path / "store"
    empty.mkdir()
    probe = (
        "import torch, domain_pipe.core.graph_file as g; print(g.__file__); print(g.source_root())"
    )
    where = _run([python, "-c", probe], cwd=empty).stdout.split()
    installed = Path(where[0]).resolve()
    assert where[1] == "None"  # installed: no source checkout, so no git state to record
    assert installed.is_relative_to(venv.resolve()), (
        f"the fresh venv imports domain_pipe from {installed}, not from its own install"
    )
    plan = _run([cli, "repro", "toy", "--dry-run"], cwd=empty)
    assert "make-dataset-toy/" in plan.stdout, plan.stdout

    made = _run([cli, "make-dataset", "toy", "--store", store, "--json"], cwd=empty)
    out = json.loads(made.stdout.strip().splitlines()[-1])
    artifact = Path(out["path"])
    assert artifact.is_dir() and artifact.resolve().is_relative_to(store.resolve()), out
    for path in out["outputs"].values():
        assert Path(path).exists() and Path(path).parent == artifact, path
