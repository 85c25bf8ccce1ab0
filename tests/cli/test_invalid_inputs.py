"""Every command refuses every class of invalid input the same way: exit 2, one ``error:`` line
on stderr naming the offending option, nothing run (no build starts, the store's file list is
unchanged), and with ``--json`` one ``{"error", "exit_code"}`` object on stdout.

The cases run in process through ``domain_pipe.cli.main(argv)`` (``run_cli``); that the console
script turns the same exit code and lines into its process's is tested in tests/cli/test_cli.py.

The cases are a table: (id, command line, what the error line must contain, --store). Command
lines may use ``{hopper}`` (a hopper-shaped D4RL file, obs 11 / act 3, with a neutral name),
``{walker}`` (a walker-shaped one, obs 17 / act 6, named ``data.hdf5``: halfcheetah and walker2d
share those dims) and, as --store, ``{store}`` (a store holding one toy dataset), ``{file}`` (a
regular file) or ``/does/not/exist``.
"""

from __future__ import annotations

import json
import shlex
from dataclasses import dataclass
from pathlib import Path

import pytest

STORE, FILE, MISSING = "{store}", "{file}", "/does/not/exist"
NO_KEY = "0123456789abcdef0123"  # a well-formed key that no artifact has


def case(case_id: str, command: str, *needles: str, store: str = STORE):
    """One invalid invocation: ``command`` (gets ``--store STORE`` appended) must fail with an
    error line containing every one of ``needles``."""
    return pytest.param(command, needles, store, id=case_id)


NEGATIVE_OR_ZERO = [
    case("train-steps-0", "train-policy --env toy --steps 0", "--steps"),
    case("train-steps-negative", "train-policy --env toy --steps -5", "--steps"),
    case("train-lambda-negative", "train-policy --env toy --lambda -1", "--lambda"),
    case(
        "train-rollout-length-negative",
        "train-policy --env toy --rollout-length -3",
        "--rollout-length",
    ),
    case("train-rollout-length-0", "train-policy --env toy --rollout-length 0", "--rollout-length"),
    case("train-seed-negative", "train-policy --env toy --seed -1", "--seed"),
    case("fit-max-epochs-0", "fit-model --dataset toy --max-epochs 0", "--max-epochs"),
    case("fit-lr-negative", "fit-model --dataset toy --lr -1", "--lr"),
    case("fit-lr-0", "fit-model --dataset toy --lr 0", "--lr"),
    case("fit-seed-negative", "fit-model --dataset toy --seed -1", "--seed"),
    case("eval-starts-0", "eval-model-error --dataset toy --starts 0", "--starts"),
    case("make-toy-transitions-0", "make-dataset toy --transitions 0", "--transitions"),
    case("make-toy-transitions-negative", "make-dataset toy --transitions -1", "--transitions"),
    case("make-toy-episode-length-0", "make-dataset toy --episode-length 0", "--episode-length"),
    case(
        "make-toy-behaviour-std-negative",
        "make-dataset toy --behaviour-std -0.1",
        "--behaviour-std",
    ),
    case(
        "make-hopper-transitions-0", "make-dataset hopper medium --transitions 0", "--transitions"
    ),
    case(
        "repro-set-total-steps-0",
        "repro toy --set toy-domain-s0.method.total_steps=0",
        "toy-domain-s0",
        "total_steps",
    ),
    case("repro-seed-negative", "repro toy --seed -1", "--seed"),
    case("train-threads-0", "train-policy --env toy --threads 0", "--threads"),
    case("train-seeds-backwards", "train-policy --env toy --seeds 4-1", "--seeds"),
    case("train-seeds-text", "train-policy --env toy --seeds all", "--seeds"),
    case("repro-threads-negative", "repro toy --threads -2", "--threads"),
]

WRONG_CHOICE = [
    case("train-algo", "train-policy --env toy --algo foo", "--algo"),
    case("train-omega", "train-policy --env toy --omega bar", "--omega"),
    case("train-td-weight", "train-policy --env toy --td-weight x", "--td-weight"),
    case("train-env-typo", "train-policy --env hopperr", "--env", "hopperr"),
    case("train-device", "train-policy --env toy --device tpu", "--device"),
    case("make-device", "make-dataset toy --device tpu", "--device"),
    case("train-profile", "train-policy --env toy --profile nope", "--profile"),
    case("repro-profile", "repro toy --profile nope", "--profile"),
    case("repro-executor", "repro toy --executor slurm", "--executor", "slurm"),
    case("make-level-typo", "make-dataset hopper mediun", "mediun"),
    case("make-env-unknown", "make-dataset cheetah medium", "cheetah"),
    case("eval-policy", "eval-model-error --dataset toy --policy nope", "--policy"),
    case("gc-older-than", "gc --older-than 7x --include-runs", "--older-than"),
]

MISMATCHED = [
    case("repro-address-without-ray", "repro toy --address auto", "--address", "--executor ray"),
    case(
        "train-env-vs-dataset",
        "train-policy --env hopper --dataset walker2d-medium-v2",
        "--env",
    ),
    case("fit-hopper-file-as-walker2d", "fit-model --dataset {hopper} --env walker2d", "--env"),
    case(
        "train-hopper-file-as-walker2d", "train-policy --dataset {hopper} --env walker2d", "--env"
    ),
    case(
        "eval-agent-unknown",
        f"eval-model-error --dataset hopper-medium-v2 --agent {NO_KEY}",
        "--agent",
    ),
    case("train-model-unknown", "train-policy --env toy --model deadbeef", "--model"),
    case("fit-ambiguous-dims", "fit-model --dataset {walker}", "--env"),
    case("train-ambiguous-dims", "train-policy --dataset {walker}", "--env"),
]

BAD_STORE = [
    *(
        case(f"missing-store-{name}", command, "--store", store=MISSING)
        for name, command in [
            ("status", "status toy"),
            ("verify", "verify"),
            ("gc", "gc"),
            ("list", "list"),
            ("show", "show abcd"),
        ]
    ),
    *(
        case(f"file-store-{name}", command, "--store", "not a directory", store=FILE)
        for name, command in [
            ("make-dataset", "make-dataset toy"),
            ("fit-model", "fit-model --dataset toy"),
            ("eval-model-error", "eval-model-error --dataset toy"),
            ("train-policy", "train-policy --env toy"),
            ("repro", "repro toy"),
            ("status", "status toy"),
            ("list", "list"),
            ("dataset-validate", "dataset validate toy"),
        ]
    ),
    *(  # a store under a file: the file is named (not "read-only")
        case(
            f"under-a-file-store-{name}",
            command,
            "--store",
            "is a file, not a directory",
            store=FILE + "/sub",
        )  # fmt: skip
        for name, command in [("make-dataset", "make-dataset toy"), ("repro", "repro toy")]
    ),
]

UNKNOWN = [
    case("show-unknown-key", "show zzzz", "zzzz"),
    case("list-unknown-stage", "list nosuchstage", "nosuchstage"),
    case("repro-unknown-target", "repro nosuchtarget", "nosuchtarget"),
    case("status-set-unknown-node", "status toy --set nosuchnode.x=1", "--set", "nosuchnode"),
    case("validate-not-built", "dataset validate walker2d-medium-v2", "walker2d-medium-v2"),
]

CASES = [*NEGATIVE_OR_ZERO, *WRONG_CHOICE, *MISMATCHED, *BAD_STORE, *UNKNOWN]
# --json goes through the same one error path for every case (ui.fail); one case per class
# and per kind of check (click, a params range, planning, the store) keeps the suite short.
JSON_CASES = [CASES[0], *(group[-1] for group in (WRONG_CHOICE, MISMATCHED, BAD_STORE, UNKNOWN))]


# --------------------------------------------------------------------------- helpers


def tree(root: Path) -> list[str]:
    """Every path under ``root`` (files and directories), relative and sorted; [] when there is
    no directory there."""
    if not root.is_dir():
        return []
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))


@dataclass
class World:
    """What every case runs against (built once per module)."""

    store: Path  # holds one toy dataset (make-dataset toy)
    file: Path  # a regular file, given as --store
    hopper: Path  # hopper-shaped D4RL file with a neutral name
    walker: Path  # walker-shaped D4RL file named data.hdf5
    env: dict  # no local D4RL / Minari data: a name like hopper-medium-v2 means generated data

    def argv(self, command: str, store: str) -> list[str]:
        paths = {"store": self.store, "file": self.file}
        paths |= {"hopper": self.hopper, "walker": self.walker}
        return [*shlex.split(command.format(**paths)), "--store", store.format(**paths)]

    def snapshot(self, cwd: Path) -> dict:
        """The file list of every store a case may name, the --store file's bytes, and the
        command's cwd (where a default ./artifacts store would appear)."""
        return {
            "store": tree(self.store),
            "missing": tree(Path(MISSING)) + ([MISSING] if Path(MISSING).exists() else []),
            "file": self.file.read_bytes() if self.file.is_file() else None,
            "cwd": tree(cwd),
        }


@pytest.fixture(scope="module")
def world(tmp_path_factory, in_process_at, write_random_d4rl) -> World:
    root = tmp_path_factory.mktemp("invalid_inputs")
    (root / "empty").mkdir()
    env = {"D4RL_DATASET_DIR": str(root / "empty"), "MINARI_DATASETS_PATH": str(root / "empty")}
    store = root / "S"
    built = in_process_at(root)(
        "make-dataset", "toy", "--store", str(store), "--device", "cpu", env=env
    )
    assert built.code == 0, built.stderr
    assert any(p.name == "manifest.json" for p in store.rglob("*")), tree(store)
    file = root / "not-a-store"
    file.write_text("a regular file, not a store\n")
    return World(
        store=store,
        file=file,
        hopper=write_random_d4rl(root / "hopper" / "mydata.hdf5", 11, 3, n=12, episode=6),
        walker=write_random_d4rl(root / "walker" / "data.hdf5", 17, 6, n=12, episode=6),
        env=env,
    )


def describe(res, before: dict, after: dict) -> str:
    added = sorted(set(after["store"]) - set(before["store"]))
    changed = [k for k in before if before[k] != after[k]]
    return (
        f"rc={res.code}\nstderr:\n{res.stderr}\nstdout:\n{res.stdout}\n"
        f"changed: {changed or 'nothing'}; added to the store: {added}"
    )


# --------------------------------------------------------------------------- the test


@pytest.fixture
def no_build(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any build the command starts fails loudly (exit 1 naming it): a refused command must
    stop before the store is asked for any artifact to be made."""
    from domain_pipe.store.store import Store

    def build(self, stage: str, key: str, *args, **kwargs):
        raise AssertionError(f"a refused command started building {stage}/{key}")

    monkeypatch.setattr(Store, "build", build)


@pytest.mark.parametrize(("command", "needles", "store"), CASES)
def test_invalid_input_exits_2_with_one_line_and_runs_nothing(
    run_cli, no_build, world: World, command: str, needles: tuple[str, ...], store: str
) -> None:
    check_refused(run_cli, world, command, needles, store, "text")


@pytest.mark.parametrize(("command", "needles", "store"), JSON_CASES)
def test_invalid_input_with_json_prints_the_error_object(
    run_cli, no_build, world: World, command: str, needles: tuple[str, ...], store: str
) -> None:
    check_refused(run_cli, world, command, needles, store, "json")


def check_refused(
    run_cli, world: World, command: str, needles: tuple[str, ...], store: str, output: str
) -> None:
    """Exit 2, one error line naming ``needles``, nothing changed; ``output`` text or json."""
    argv = world.argv(command, store) + (["--json"] if output == "json" else [])
    before = world.snapshot(run_cli.cwd)
    res = run_cli(*argv, env=world.env)
    after = world.snapshot(run_cli.cwd)
    why = f"{shlex.join(argv)}\n{describe(res, before, after)}"

    assert res.code == 2, why
    lines = res.stderr.splitlines()
    assert len(lines) == 1, why
    line = lines[0]
    assert line.startswith("error:") and line[len("error:") :].strip(), why
    for needle in needles:
        assert needle in line, f"{needle!r} not in the error line\n{why}"
    if output == "json":
        assert len(res.stdout.splitlines()) == 1, why
        payload = json.loads(res.stdout)
        assert set(payload) == {"error", "exit_code"} and payload["exit_code"] == 2, why
        assert isinstance(payload["error"], str) and payload["error"].strip(), why
        assert all(needle in payload["error"] for needle in needles), why
    else:
        assert res.stdout == "", why
    assert after == before, why
