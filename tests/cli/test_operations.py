"""Operating ``domain-pipe``: a read-only store end to end, ``--json`` failures, a closed stdout
pipe, missing stores, ``--version``, ``dataset info`` of data not built yet, plain progress lines
in a log file, help texts (and their defaults against stages.yaml), and where ``repro`` says its
results are.

Commands run in process through ``main(argv)``, on the session's shared smoke store
(``smoke_store``: its four toy stage commands) or a copy of it; only the closed-pipe cases run
the real console script (a closed pipe is the process's). We run as root, so chmod does not stop
writes: the read-only store is a read-only bind mount (skipped where mounting is not permitted).
"""

from __future__ import annotations

import hashlib
import importlib
import json
import re
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path
from typing import Any

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
Cli = Any  # conftest.InProcessCli: runs one command in this process, in a temp cwd

SMOKE = ("--profile", "smoke", "--device", "cpu")
BUILDS = {  # the four stage commands, in order (each reuses the previous ones' artifacts)
    "make-dataset": ("make-dataset", "toy"),
    "fit-model": ("fit-model", "--dataset", "toy"),
    "train-policy": ("train-policy", "--env", "toy", "--algo", "combo"),
    "eval-model-error": ("eval-model-error", "--dataset", "toy"),
}  # the smoke store ran these (conftest.TOY_COMMANDS) with SMOKE
STAGE_OF = {
    "make-dataset": "make-dataset-toy",
    "fit-model": "fit-model",
    "train-policy": "train-policy",
    "eval-model-error": "eval-model-error",
}


def ok(res, code: int = 0):
    """``res`` (a Result or a CompletedProcess) after checking its exit code."""
    assert res.returncode == code, (
        f"rc={res.returncode} (expected {code})\nstdout:\n{res.stdout}\nstderr:\n{res.stderr}"
    )
    return res


def one_error_line(res) -> str:
    """The one stderr line of a failed command (no traceback, nothing else)."""
    lines = res.stderr.splitlines()
    assert len(lines) == 1, f"expected one stderr line, got:\n{res.stderr}"
    assert lines[0].startswith("error: ") and "Traceback" not in res.stderr
    return lines[0]


def run_all(cli: Cli, cases: dict, **kw) -> dict:
    """Each case's Result, one after the other (in process: one command at a time)."""
    return {name: cli(*args, **kw) for name, args in cases.items()}


def snapshot(root: Path) -> dict[str, tuple]:
    """Every path under ``root``: (mtime, content digest for files)."""
    out = {}
    for p in sorted(root.rglob("*")):
        digest = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None
        out[p.relative_to(root).as_posix()] = (p.lstat().st_mtime_ns, digest)
    return out


def normalised(text: str) -> str:
    """Help text with Click's line wrapping undone."""
    return " ".join(text.split())


# --------------------------------------------------------------------------- the built store


@dataclass
class Built:
    cli: Cli
    root: Path  # this module's temp dir (the store is elsewhere: shared, never written here)
    store: Path
    keys: dict[str, str]  # command -> key it built


@pytest.fixture(scope="module")
def built(tmp_path_factory, smoke_store) -> Built:
    """make-dataset, fit-model, train-policy, eval-model-error of the toy, smoke profile (built
    from clean by the shared smoke store: each of them built its artifact, none was cached)."""
    assert smoke_store.toy_commands == BUILDS and list(smoke_store.toy_keys) == list(BUILDS)
    for name, key in smoke_store.toy_keys.items():
        assert (smoke_store.store / STAGE_OF[name] / key / "manifest.json").is_file(), name
    root = tmp_path_factory.mktemp("ops")
    return Built(smoke_store.cli, root, smoke_store.store, dict(smoke_store.toy_keys))


@pytest.fixture(scope="module")
def ro(built, read_only_mount):
    """The built store, bind-mounted read-only at another path; unmounted at teardown."""
    with read_only_mount(built.store, built.root / "ro") as dst:
        yield dst


READ_ONLY_READS = ("status", "list", "list-json", "show", "verify", "gc", "dataset-info")


@pytest.fixture(scope="module")
def ro_runs(built, ro) -> dict:
    """Every command of the read-only checks, run on the mount, with the source store's
    snapshot (and index bytes) before and after all of them."""
    before, index = snapshot(built.store), (built.store / "index.jsonl").read_bytes()
    cases = {
        **{name: (*args, *SMOKE) for name, args in BUILDS.items()},
        "status": ("status", "toy", "--profile", "smoke"),
        "list": ("list",),
        "list-json": ("list", "train-policy", "--json"),
        "show": ("show", built.keys["train-policy"][:8]),
        "verify": ("verify",),
        "gc": ("gc",),
        "dataset-info": ("dataset", "info", "toy", "--profile", "smoke"),
        "build": ("make-dataset", "toy", "--transitions", "500", *SMOKE),
    }
    runs = run_all(built.cli, {k: (*a, "--store", str(ro)) for k, a in cases.items()})
    runs["before"], runs["after"] = before, snapshot(built.store)
    runs["index-before"], runs["index-after"] = index, (built.store / "index.jsonl").read_bytes()
    return runs


@pytest.mark.parametrize("command", list(BUILDS))
def test_read_only_rerun_reuses_the_cached_artifact(ro_runs, built, ro, command) -> None:
    res = ok(ro_runs[command])
    first = res.stdout.splitlines()[0]
    key = built.keys[command]
    assert first == f"{STAGE_OF[command]} {key} (reused cached artifact)"
    assert f"path: {ro / STAGE_OF[command] / key}" in res.stdout
    assert not [x for x in res.stderr.splitlines() if x.startswith(("error:", "running "))]


@pytest.mark.parametrize("command", READ_ONLY_READS)
def test_read_only_reads_exit_0(ro_runs, built, ro, command) -> None:
    res = ok(ro_runs[command])
    out = res.stdout
    if command == "status":
        states = {line.split()[1]: line.split()[0] for line in out.splitlines() if line.strip()}
        assert states["toy-dataset"] == "cached", out
    elif command == "list":
        assert all(key in out for key in built.keys.values()), out
        assert out.splitlines()[-1].endswith(f"artifact(s) in {ro}")
    elif command == "list-json":
        listed = json.loads(out)
        assert listed["store"] == str(ro)
        assert {a["stage"] for a in listed["artifacts"]} == {"train-policy"}
        assert built.keys["train-policy"] in [a["key"] for a in listed["artifacts"]]
    elif command == "show":
        assert out.splitlines()[0] == f"train-policy/{built.keys['train-policy']}"
    elif command == "verify":
        assert out.splitlines()[-1].endswith("artifact(s) checked, 0 problem(s)"), out
    elif command == "gc":
        assert out.splitlines()[-1].startswith("would remove") and "dry run" in out
    elif command == "dataset-info":
        assert "transitions: 1000" in out and "env:         toy" in out, out


def test_read_only_build_exits_2_with_one_line(ro_runs, ro) -> None:
    res = ok(ro_runs["build"], code=2)
    line = one_error_line(res)
    assert "store is read-only" in line and str(ro) in line
    assert res.stdout == ""


def test_read_only_commands_change_nothing_in_the_store(ro_runs) -> None:
    assert ro_runs["index-after"] == ro_runs["index-before"]
    before, after = ro_runs["before"], ro_runs["after"]
    assert sorted(after) == sorted(before), "files added or removed"
    assert after == before, "files or directories rewritten"


# --------------------------------------------------------------------------- --json failures


def assert_json_failure(res, code: int) -> dict:
    """stdout is exactly one JSON object {"error": str, "exit_code": code}; stderr one line."""
    assert res.returncode == code, (res.returncode, res.stdout, res.stderr)
    lines = res.stdout.splitlines()
    assert len(lines) == 1, f"stdout is not one line:\n{res.stdout}"
    obj = json.loads(lines[0])
    assert set(obj) == {"error", "exit_code"} and isinstance(obj["error"], str), obj
    assert obj["exit_code"] == code
    line = one_error_line(res)
    assert line == f"error: {obj['error']}"
    return obj


def test_json_usage_error_found_by_click(run_cli, tmp_path) -> None:
    s = tmp_path / "S"
    res = run_cli("train-policy", "--env", "toy", "--steps", "abc", "--json", "--store", str(s))
    obj = assert_json_failure(res, 2)
    assert "--steps" in obj["error"]
    assert not s.exists()


def test_json_usage_error_found_by_the_code(run_cli, tmp_path) -> None:
    s = tmp_path / "S"
    res = run_cli(
        "train-policy", "--env", "toy", "--steps", "0", "--json", "--store", str(s), *SMOKE
    )
    obj = assert_json_failure(res, 2)
    assert obj["error"].startswith("--steps: must be > 0")
    assert not (s / "train-policy").exists()


def test_json_stage_failure_of_a_corrupt_artifact(run_cli, tmp_path) -> None:
    s = str(tmp_path / "S")
    out = json.loads(ok(run_cli("make-dataset", "toy", *SMOKE, "--store", s, "--json")).stdout)
    target = Path(out["outputs"]["dataset"])  # --json gives each output's path
    assert target.parent == Path(out["path"])
    data = bytearray(target.read_bytes())
    data[len(data) // 2] ^= 0x01
    target.write_bytes(bytes(data))
    obj = assert_json_failure(run_cli("make-dataset", "toy", *SMOKE, "--store", s, "--json"), 1)
    assert f"{out['stage']}/{out['key']} is corrupt" in obj["error"]
    assert "domain-pipe verify --repair" in obj["error"]


# --------------------------------------------------------------------------- closed stdout

CLOSED_PIPE = {
    # name: (args, lines read before closing, PYTHONUNBUFFERED)
    "list-closed-at-once": (("list",), 0, ""),
    "list-closed-at-once-unbuffered": (("list",), 0, "1"),
    "list-json-closed-at-once": (("list", "--json"), 0, ""),
    "status-paper-one-line": (("status", "paper"), 1, ""),
    "status-paper-one-line-unbuffered": (("status", "paper"), 1, "1"),
    "status-paper-json-closed-at-once": (("status", "paper", "--json"), 0, ""),
}


@pytest.mark.parametrize("case", list(CLOSED_PIPE))
def test_closed_stdout_exits_0_quietly(dp, built, case) -> None:
    """The real console script: the pipe is the process's stdout."""
    args, read, unbuffered = CLOSED_PIPE[case]
    proc = dp.popen(*args, "--store", str(built.store), env={"PYTHONUNBUFFERED": unbuffered})
    for _ in range(read):
        assert proc.stdout.readline()
    proc.stdout.close()
    err = proc.stderr.read()
    proc.stderr.close()
    assert proc.wait(timeout=120) == 0, f"rc={proc.returncode}, stderr:\n{err}"
    assert "Traceback" not in err and "BrokenPipe" not in err, err


# --------------------------------------------------------------------------- missing stores

READ_COMMANDS = {
    "verify": ("verify",),
    "status": ("status", "toy"),
    "gc": ("gc",),
    "list": ("list",),
    "show": ("show", "abcd"),
}
MISSING = Path("/does/not/exist")


@pytest.fixture(scope="module")
def bad_store_runs(tmp_path_factory, in_process_at) -> dict:
    root = tmp_path_factory.mktemp("badstore")
    (root / "cwd").mkdir()
    afile = root / "a-file"
    afile.write_text("not a store\n")
    cases = {}
    for name, args in READ_COMMANDS.items():
        cases[(name, "missing")] = (*args, "--store", str(MISSING))
        cases[(name, "file")] = (*args, "--store", str(afile))
    runs = run_all(in_process_at(root / "cwd"), cases)
    return {**runs, "file": afile, "cwd": root / "cwd"}


@pytest.mark.parametrize("command", list(READ_COMMANDS))
@pytest.mark.parametrize("kind", ["missing", "file"])
def test_read_commands_on_a_bad_store_exit_2(bad_store_runs, command, kind) -> None:
    res = ok(bad_store_runs[(command, kind)], code=2)
    line = one_error_line(res)
    assert res.stdout == ""
    if kind == "missing":
        assert f"--store {MISSING}" in line and "no store there" in line, line
        assert not MISSING.exists()
    else:
        assert line == f"error: --store {bad_store_runs['file']}: not a directory"
        assert bad_store_runs["file"].read_text() == "not a store\n"
    assert list(bad_store_runs["cwd"].iterdir()) == []  # no ./artifacts either


def test_plans_on_a_missing_store_say_there_is_none(run_cli, tmp_path) -> None:
    """``--dry-run`` and ``dag`` plan against a store not made yet (a fresh machine's first
    command) and say so, so a misspelled --store does not read as "all missing"."""
    store = tmp_path / "not-yet"
    for args in (
        ("repro", "toy", "--dry-run"),
        ("dag", "toy"),
        ("make-dataset", "toy", "--dry-run"),
    ):
        res = ok(run_cli(*args, "--store", str(store)))
        assert res.stderr.startswith(f"note: no store at {store} yet"), (args, res.stderr)
        assert not store.exists()
    built = tmp_path / "built"
    ok(
        run_cli(
            "make-dataset", "toy", "--transitions", "100", "--store", str(built), "--device", "cpu"
        )
    )
    assert (
        "note: no store"
        not in ok(run_cli("repro", "toy", "--dry-run", "--store", str(built))).stderr
    )


# --------------------------------------------------------------------------- --version


def test_version_is_the_installed_dist(run_cli) -> None:
    res = ok(run_cli("--version"))
    assert res.stdout == f"domain-pipe {version('domain-pipe')}\n"


# --------------------------------------------------------------------------- dataset info


@pytest.fixture
def no_local_data(tmp_path) -> dict:
    """No local D4RL files or Minari datasets: a name means generated data."""
    empty = tmp_path / "no-data"
    empty.mkdir()
    return {"D4RL_DATASET_DIR": str(empty), "MINARI_DATASETS_PATH": str(empty)}


WALKER = ("walker2d-medium-v2", "--profile", "smoke")


@pytest.mark.parametrize("store_exists", [True, False], ids=["empty-store", "no-store"])
def test_dataset_info_of_data_not_built_says_what_would_be_built(
    run_cli, tmp_path, no_local_data, store_exists
) -> None:
    s = tmp_path / "S"
    if store_exists:
        s.mkdir()
    res = ok(run_cli("dataset", "info", *WALKER, "--store", str(s), env=no_local_data))
    assert "sac-walker2d" in res.stdout and "walker2d-medium" in res.stdout, res.stdout
    assert "domain-pipe make-dataset walker2d medium" in res.stdout
    as_json = json.loads(
        ok(
            run_cli("dataset", "info", *WALKER, "--store", str(s), "--json", env=no_local_data)
        ).stdout
    )
    assert as_json["built"] is False
    assert as_json["would_build"] == ["sac-walker2d", "walker2d-medium"]
    bad = ok(run_cli("dataset", "validate", *WALKER, "--store", str(s), env=no_local_data), code=2)
    assert "make-dataset walker2d medium" in one_error_line(bad)
    assert (list(s.iterdir()) == []) if store_exists else not s.exists()
    assert list(run_cli.cwd.iterdir()) == []  # no ./artifacts


# --------------------------------------------------------------------------- plain progress

PROGRESS_SEED = "12345"  # a new seed: only train-policy runs (data and model are cached)
# COMBO: the smoke budget's 300 steps (3 progress lines) in ~7 s; DOMAIN's take ~17 s
PROGRESS_ALGO, PROGRESS_NAME = "combo", "COMBO"
PROGRESS_LINE = re.compile(r"^(?P<task>\S+) (?P<n>\d+)/(?P<m>\d+) \((?P<p>\d+)%\)(?P<rest>.*)$")
DESCRIBE = re.compile(
    rf"^train-policy: {PROGRESS_NAME} λ=\S+ (?:\S+ )*H=\d+ (?:\S+ )*steps=\d+ fp32 "
    r"seed=(?P<seed>\d+) "
    r"on toy \(.+\)$"
)


@pytest.fixture(scope="module")
def progress_run(built, smoke_store):
    """train-policy with stderr not a TTY and a plain line for every update (on a copy of the
    smoke store: it builds)."""
    store = smoke_store.copy(built.root / "progress-store")
    args = ("train-policy", "--env", "toy", "--algo", PROGRESS_ALGO, "--seed", PROGRESS_SEED)
    args += SMOKE
    env = {"DOMAIN_PIPE_PROGRESS_EVERY": "0"}
    return ok(built.cli(*args, "--store", str(store), env=env))


def test_non_tty_progress_is_plain_lines_with_rate_and_eta(progress_run) -> None:
    err = progress_run.stderr
    assert "\x1b[" not in err and "\r" not in err, "terminal codes in a log file"
    by_task: dict[str, list[re.Match]] = {}
    for line in err.splitlines():
        if m := PROGRESS_LINE.match(line):
            by_task.setdefault(m["task"], []).append(m)
    assert PROGRESS_ALGO in by_task, err
    lines = by_task[PROGRESS_ALGO]
    assert len(lines) >= 3, err
    done = [int(m["n"]) for m in lines]
    assert done == sorted(set(done)), f"N does not increase: {done}"
    assert {int(m["m"]) for m in lines} == {300}  # the smoke profile's steps
    assert all(m["p"] == f"{100 * int(m['n']) / int(m['m']):.0f}" for m in lines)
    assert done[-1] == 300
    for m in lines[1:]:
        assert re.search(r" \| [\d.e+]+/s", m["rest"]) and " | ETA " in m["rest"], m[0]


def test_non_tty_train_policy_describes_the_run_before_it(progress_run) -> None:
    err = progress_run.stderr
    flat = normalised(err)
    assert re.search(
        rf"train-policy: {PROGRESS_NAME} λ=\S+ (?:\S+ )*H=\d+ (?:\S+ )*steps=300 fp32 "
        rf"seed={PROGRESS_SEED} "
        r"on toy \(",
        flat,
    ), err
    assert flat.index(f"train-policy: {PROGRESS_NAME}") < flat.index("running train-policy")


def test_non_tty_log_lines_are_not_wrapped(progress_run) -> None:
    """A log file keeps each message on one line, however long (no wrap at 80 columns)."""
    lines = progress_run.stderr.splitlines()
    described = [line for line in lines if DESCRIBE.match(line)]
    assert len(described) == 1, "\n".join(lines[:3])
    assert DESCRIBE.match(described[0])["seed"] == PROGRESS_SEED


# --------------------------------------------------------------------------- help

HELP = {
    " ".join(c): c
    for c in [
        ("make-dataset",),
        ("fit-model",),
        ("eval-model-error",),
        ("train-policy",),
        ("sweep",),
        ("robustness",),
        ("repro",),
        ("report",),
        ("status",),
        ("dag",),
        ("list",),
        ("show",),
        ("verify",),
        ("gc",),
        ("dataset", "info"),
        ("dataset", "validate"),
    ]
}


@pytest.fixture(scope="module")
def helps(tmp_path_factory, in_process_at) -> dict:
    cwd = tmp_path_factory.mktemp("help")
    return run_all(in_process_at(cwd), {name: (*c, "--help") for name, c in HELP.items()})


@pytest.mark.parametrize("command", list(HELP))
def test_help_has_an_example_and_real_defaults(helps, command) -> None:
    res = ok(helps[command])
    text = normalised(res.stdout)
    assert text.startswith(f"Usage: domain-pipe {command} ")
    assert "Example" in text
    assert "the profile's" not in text
    assert res.stderr == ""
    for option in re.split(r"\s(?=--[a-z])", text.split("Options:", 1)[-1]):
        assert option.count("[default:") <= 1, f"{command}: a default shown twice: {option}"


@pytest.fixture(scope="module")
def graph() -> dict:
    return yaml.safe_load((REPO / "stages.yaml").read_text())


def profile_defaults(graph: dict, stage: str, path: str, paper) -> dict[str, str]:
    """{profile: value} of a stage parameter: stages.yaml's per-profile params, else the
    params dataclass default (``paper``); None is shown as 'none'."""
    out = {}
    for profile in graph["profiles"]:
        value = (graph["stages"][stage].get("params") or {}).get(profile) or {}
        for part in path.split("."):
            value = value.get(part) if isinstance(value, dict) else None
        value = paper if value is None and profile == "paper" else value
        out[profile] = "none" if value is None else str(value)
    return out


def quoted_defaults(help_text: str, option: str) -> dict[str, str]:
    """{profile: value} of ``[default: smoke 300, cpu 20000, paper 1000000]`` in an option's
    help."""
    text = normalised(help_text)
    m = re.search(rf"{re.escape(option)} \S+ [^\[]*\[default: ([^\]]*)\]", text)
    assert m, f"no [default: ...] for {option} in:\n{text}"
    return dict(re.findall(r"\b(smoke|cpu|paper) (\w+)", m[1]))


def test_profile_defaults_in_help_match_stages_yaml(helps, graph) -> None:
    from domain_pipe.agents.model_based_config import ModelBasedConfig
    from domain_pipe.dynamics.ensemble_config import EnsembleConfig
    from domain_pipe.stages.eval_robustness import RobustnessCellParams

    mujoco = importlib.import_module(graph["stages"]["make-dataset-mujoco"]["module"])
    cases = {
        ("train-policy", "--steps"): (
            "train-policy",
            "method.total_steps",
            ModelBasedConfig().total_steps,
        ),
        ("fit-model", "--max-epochs"): (
            "fit-model",
            "ensemble.max_epochs",
            EnsembleConfig().max_epochs,
        ),
        ("make-dataset", "--transitions"): (
            "make-dataset-mujoco",
            "transitions",
            mujoco.STAGE.params_type().transitions,
        ),
        ("sweep", "--steps"): (
            "train-policy",
            "method.total_steps",
            ModelBasedConfig().total_steps,
        ),
        ("robustness", "--episodes"): (
            "eval-robustness",
            "episodes",
            RobustnessCellParams().episodes,
        ),
    }
    for (command, option), (stage, path, paper) in cases.items():
        quoted = quoted_defaults(ok(helps[command]).stdout, option)
        expected = profile_defaults(graph, stage, path, paper)
        assert quoted == expected, f"{command} {option}: help {quoted}, stages.yaml {expected}"
    # the ones the brief names, so a silent change of both sides still shows
    assert quoted_defaults(helps["train-policy"].stdout, "--steps") == {
        "smoke": "300",
        "cpu": "16000",
        "paper": "1000000",
    }


def test_profile_help_names_the_default_profile_of_stages_yaml(helps, graph) -> None:
    with_profile = [name for name, res in helps.items() if "--profile" in res.stdout]
    assert len(with_profile) >= 7, with_profile  # stage commands, repro, status, dag, dataset
    for name in with_profile:
        text = normalised(helps[name].stdout)
        m = re.search(r"--profile \S+ Budget profile: ([^\[]*)\[default: (\w+)", text)
        assert m, f"{name}: no --profile default in:\n{text}"
        assert m[2] == graph["default_profile"], name
        assert set(m[1].replace("|", " ").split()) == set(graph["profiles"]), name


# --------------------------------------------------------------------------- repro


def test_repro_says_where_the_figures_are(run_cli, tmp_path) -> None:
    s = tmp_path / "S"
    res = ok(run_cli("repro", "toy-fig6a", *SMOKE, "--store", str(s)))
    lines = res.stdout.splitlines()
    assert "figures and tables:" in lines, res.stdout
    after = lines[lines.index("figures and tables:") + 1 :]
    assert after, res.stdout
    path = Path(after[0].split()[-1])
    assert after[0].split()[0] == "toy-fig6a:"
    assert path.is_file() and path.is_relative_to(s), after[0]
