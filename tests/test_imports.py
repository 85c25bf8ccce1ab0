"""Commands that train nothing import no torch (issue 19): the CLI, every stage module (the
pipeline imports them all to plan a graph) and the orchestration import only their params and
light helpers; the heavy implementations are imported inside ``run()``. Each check runs in a
fresh interpreter, since this test process has torch loaded already."""

from __future__ import annotations

import json
import os
import pkgutil
import subprocess
import sys
import textwrap
from pathlib import Path

import domain_pipe.orchestration
import domain_pipe.stages

REPO = Path(__file__).resolve().parents[1]
# what a planning command must not load: the training, env, plotting and table libraries
HEAVY = ("torch", "gymnasium", "mujoco", "matplotlib", "pandas", "minari")
CLEARED_ENV = ("DOMAIN_PIPE_STORE", "DOMAIN_PIPE_STAGES", "DOMAIN_PIPE_THREADS")


def _modules(package) -> list[str]:
    return [f"{package.__name__}.{m.name}" for m in pkgutil.iter_modules(package.__path__)]


def _heavy_after(code: str, cwd: Path = REPO) -> dict:
    """Run ``code`` in a fresh interpreter; it leaves its findings in ``out`` (a dict), to
    which the heavy modules then loaded are added under ``heavy``."""
    script = textwrap.dedent(code) + textwrap.dedent(
        f"""
        import json as _json, sys as _sys
        out["heavy"] = [m for m in {HEAVY!r} if m in _sys.modules]
        print("RESULT " + _json.dumps(out))
        """
    )
    env = {k: v for k, v in os.environ.items() if k not in CLEARED_ENV}
    env["DOMAIN_PIPE_GRAPH"] = str(REPO / "stages.yaml")
    done = subprocess.run(
        [sys.executable, "-c", script],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    assert done.returncode == 0 and lines, f"rc {done.returncode}\n{done.stdout}\n{done.stderr}"
    return json.loads(lines[-1][len("RESULT ") :])


def test_cli_stages_and_orchestration_import_no_heavy_library() -> None:
    modules = ["domain_pipe.cli", *_modules(domain_pipe.stages)]
    modules += _modules(domain_pipe.orchestration)
    found = _heavy_after(
        f"""
        import importlib
        for name in {modules!r}:
            importlib.import_module(name)
        out = {{}}
        """
    )
    assert found["heavy"] == [], f"importing {modules} loaded {found['heavy']}"


def test_planning_commands_and_refused_input_import_no_torch(tmp_path: Path) -> None:
    store = tmp_path / "store"
    store.mkdir()  # status reads an existing store: an empty one plans everything as missing
    found = _heavy_after(
        f"""
        import sys
        from domain_pipe.cli import main

        out = {{"codes": {{}}, "heavy_after": {{}}}}
        for argv in (
            ["status", "toy", "--store", {str(store)!r}],
            ["dag", "toy", "--store", {str(store)!r}],
            ["repro", "toy", "--dry-run", "--store", {str(store)!r}],
            ["train-policy", "--env", "toy", "--steps", "0", "--store", {str(store)!r}],
        ):
            try:
                main(argv)
                code = 0
            except SystemExit as e:
                code = e.code
            out["codes"][argv[0]] = code
            out["heavy_after"][argv[0]] = [m for m in {HEAVY!r} if m in sys.modules]
        """,
        cwd=tmp_path,
    )
    assert found["codes"] == {"status": 0, "dag": 0, "repro": 0, "train-policy": 2}, found
    assert found["heavy"] == [], f"loaded {found['heavy_after']}"


def test_code_fingerprint_imports_no_stage_implementation() -> None:
    found = _heavy_after(
        f"""
        from domain_pipe.store.hashing import code_fingerprint
        for name in {_modules(domain_pipe.stages)!r}:
            code_fingerprint(name, "domain_pipe")
        out = {{}}
        """
    )
    assert found["heavy"] == []


def test_help_loads_no_stage_module_until_a_command_asks_for_its_defaults() -> None:
    """``--help`` reads no graph and no stage (numpy, h5py stay unloaded); a command's own help
    fills its per-profile defaults from the graph."""
    found = _heavy_after(
        """
        import contextlib, io, sys
        from domain_pipe.cli import main

        out = {}
        for argv in (["--help"], ["train-policy", "--help"]):
            text = io.StringIO()
            with contextlib.redirect_stdout(text):
                try:
                    main(argv)
                except SystemExit as e:
                    out[" ".join(argv) + " code"] = e.code
            out[" ".join(argv)] = text.getvalue()
            out[" ".join(argv) + " loaded"] = [
                m for m in ("numpy", "h5py", "domain_pipe.stages.train_policy") if m in sys.modules
            ]
        """
    )
    assert found["--help code"] == 0 and found["train-policy --help code"] == 0
    assert found["--help loaded"] == []
    assert "<per-profile" not in found["train-policy --help"]
    assert "smoke 300, cpu 16000" in " ".join(found["train-policy --help"].split())
    assert "domain_pipe.stages.train_policy" in found["train-policy --help loaded"]
