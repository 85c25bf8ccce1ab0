"""`domain-pipe sweep`: cells with train-policy's keys, a failing cell that stops nothing, a
killed sweep that resumes, the Ray executor against the local one, and the named grids.

The sweep driver runs in process (``run_cli``; its cells still run in spawned worker processes),
except the sweep that is killed (kill -9 of the real console script)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pandas as pd
import pytest

from domain_pipe.store.store import Store

CPU = ("--device", "cpu")
SMOKE = ("--profile", "smoke", *CPU)
STEPS = 100  # per cell: one checkpoint (the smoke profile's checkpoint_every) and evaluation
# COMBO's penalty on DOMAIN's engine: the cheapest critic penalty (published COMBO, --algo combo,
# values 30 actions on every row), so that the sweeps here keep the timings they were tuned at
UNIFORM = ("--set", "method.omega=uniform")
TOY_GRID = ("--dataset", "toy", *UNIFORM, "--steps", str(STEPS), *SMOKE)
HANG = {"DOMAIN_PIPE_TEST_HANG_AT": "before-publish"}


def _json(res) -> dict:
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def _dry_keys(run_cli, *args) -> list[str]:
    return [s["key"] for s in _json(run_cli(*args, "--dry-run", "--json"))["stages"]]


def _cell_keys(run_cli, *args) -> list[str]:
    """The planned train-policy keys (the cells), in order: after the dataset and the models
    (one per seed), before the table."""
    stages = _json(run_cli(*args, "--dry-run", "--json"))["stages"]
    return [s["key"] for s in stages if s["stage"] == "train-policy"]


def test_every_cell_has_the_key_of_its_train_policy_command(run_cli, tmp_path):
    store = ("--store", str(tmp_path / "s"))
    cells = _cell_keys(
        run_cli,
        "sweep",
        *TOY_GRID,
        "--lambda",
        "0.5,5",
        "--rollout-length",
        "1,3",
        "--seeds",
        "0-1",
        *store,
    )
    assert len(cells) == 8 and len(set(cells)) == 8
    commands = [
        _dry_keys(
            run_cli,
            "train-policy",
            *TOY_GRID,
            "--lambda",
            lam,
            "--rollout-length",
            h,
            "--seed",
            s,
            *store,
        )[-1]
        for lam in ("0.5", "5")
        for h in ("1", "3")
        for s in ("0", "1")
    ]
    assert cells == commands


def test_grid_fields_sweep_any_parameter_with_the_keys_of_train_policy_set(
    run_cli, tmp_path, cells_in_process
):
    """`--grid FIELD=V1,V2` sweeps any parameter: each cell is the `train-policy --set
    FIELD=V` run (same key); `--set` on a grid sets every cell."""
    store = ("--store", str(tmp_path / "s"))
    grid = ("--dataset", "toy", "--steps", "20", *SMOKE, "--set", "method.disc_hidden=32")
    res = _json(
        run_cli("sweep", *grid, "--grid", "method.omega_at=state,batch", "--seeds", "0-1",
                *store, "--json")
    )  # fmt: skip
    assert all(c["ok"] and not c["cached"] for c in res["cells"])
    labels = [c["label"] for c in res["cells"]]
    assert labels == [
        f"toy domain λ=5 H=5 s{seed} omega_at={at}" for seed in (0, 1) for at in ("state", "batch")
    ]
    commands = [
        _dry_keys(run_cli, "train-policy", "--env", "toy", "--steps", "20", *SMOKE, "--set",
                  f"method.omega_at={at}", "--set", "method.disc_hidden=32", "--seed", seed,
                  *store)[-1]
        for seed in ("0", "1")
        for at in ("state", "batch")
    ]  # fmt: skip
    assert [c["key"] for c in res["cells"]] == commands
    rows = pd.read_csv(Path(res["table"]["path"]) / "cells.csv")
    assert list(rows.key) == commands


def _scratch_checkpoint(store: Path, key: str) -> Path:
    return Store(store).scratch_dir("train-policy", key) / "run" / "checkpoint.pt"


@pytest.fixture
def cells_in_process(monkeypatch):
    """The local executor without its process pool: each cell made in this process, in turn, by
    ``run_cell`` (what every worker process runs), its events then its results."""
    from domain_pipe.orchestration import executors

    def run_local(jobs, workers):
        assert workers >= 1
        for job in jobs:
            events = []
            results = executors.run_cell(job, events.append)
            yield from events
            yield from results

    monkeypatch.setattr(executors, "run_local", run_local)


@pytest.mark.parametrize(
    "executor",
    [
        "cells-in-process",
        pytest.param("worker-processes", marks=pytest.mark.slow),  # 2 spawned workers, twice
    ],
)
def test_a_failing_cell_is_reported_and_the_others_finish(run_cli, tmp_path, request, executor):
    if executor == "cells-in-process":
        request.getfixturevalue("cells_in_process")
    store = tmp_path / "s"
    grid = ("--dataset", "toy", *UNIFORM, "--steps", "20", *SMOKE)  # no evaluation
    args = ("sweep", *grid, "--lambda", "1,5", "--seeds", "0-1", "--store", str(store))
    keys = _cell_keys(run_cli, *args)
    bad = _scratch_checkpoint(store, keys[2])  # a run-time failure: an unreadable checkpoint
    bad.parent.mkdir(parents=True)
    bad.write_bytes(b"not a checkpoint")

    res = run_cli(*args, "--workers", "2")
    assert res.returncode == 1, res.stderr
    assert "1 failed" in res.stdout
    (failed,) = [line for line in res.stdout.splitlines() if "failed:" in line]
    assert "toy domain λ=5 H=5 s0" in failed and keys[2] in failed
    built = {p.name for p in (store / "train-policy").iterdir()}
    assert built == {keys[0], keys[1], keys[3]}  # the other three finished
    assert not (store / "sweep-table").exists()  # no table from a partial sweep

    bad.unlink()  # fixed: the rerun trains only that cell
    rerun = _json(run_cli(*args, "--workers", "2", "--json"))
    assert [c["cached"] for c in rerun["cells"]] == [True, True, False, True]
    assert rerun["table"] is not None
    rows = list(csv.DictReader(open(Path(rerun["table"]["path"]) / "cells.csv")))
    assert [r["key"] for r in rows] == keys


def test_stacked_cells_are_one_job_with_the_keys_of_lone_cells(
    run_cli, tmp_path, cells_in_process, monkeypatch
):
    """--stack: the cells that differ only in the seed train as one job (one stack), each
    published under its lone cell's key, its numbers within float tolerance of the lone run."""
    from domain_pipe.orchestration import executors

    jobs = []
    real_run_cell = executors.run_cell
    monkeypatch.setattr(
        executors, "run_cell", lambda job, report: jobs.append(job) or real_run_cell(job, report)
    )
    grid = ("--dataset", "toy", *UNIFORM, "--steps", str(STEPS), *SMOKE)
    args = ("sweep", *grid, "--lambda", "1,5", "--seeds", "0-1", "--json")
    stacked = _json(run_cli(*args, "--stack", "--shared-model", "--store", str(tmp_path / "a")))
    assert [len(job.cells) for job in jobs] == [2, 2]  # λ = 1 and λ = 5, two seeds each
    lone = _json(run_cli(*args, "--no-stack", "--shared-model", "--store", str(tmp_path / "b")))
    assert [len(job.cells) for job in jobs[2:]] == [1, 1, 1, 1]
    # a model per seed (the default): each seed reads its own model, so nothing stacks
    jobs.clear()
    one_lambda = ("sweep", "--dataset", "toy", *UNIFORM, "--steps", "20", *SMOKE,
                  "--lambda", "1", "--seeds", "0-1", "--json", "--stack")  # fmt: skip
    own = _json(run_cli(*one_lambda, "--store", str(tmp_path / "c")))
    assert [len(job.cells) for job in jobs] == [1, 1]
    store = Store(tmp_path / "c")
    for job in jobs:  # cells s0 and s1, each on the model fitted with its seed
        model = store.get(*job.inputs["model"])
        assert model.manifest["params"]["seed"] == job.planned.params.seed
    assert len({job.inputs["model"] for job in jobs}) == 2
    assert all(c["ok"] for c in own["cells"])
    assert [c["key"] for c in stacked["cells"]] == [c["key"] for c in lone["cells"]]
    for got, want in zip(stacked["cells"], lone["cells"]):
        assert got["ok"] and not got["cached"]
        assert got["metrics"]["final_return"] == pytest.approx(
            want["metrics"]["final_return"], rel=1e-3
        )
    assert stacked["table"] is not None


@pytest.mark.slow  # a sweep driver killed with its 2 spawned workers, then rerun: ~45 s
def test_a_killed_sweep_resumes_and_trains_no_cell_twice(dp, run_cli, tmp_path, read_until):
    store = tmp_path / "s"
    # one model for the seeds, fitted first: the first artifact to publish (and hang) is a cell
    args = ("sweep", *TOY_GRID, "--seeds", "0-2", "--shared-model", "--store", str(store),
            "--workers", "2")  # fmt: skip
    _json(run_cli("fit-model", "--dataset", "toy", *SMOKE, "--store", str(store), "--json"))
    proc = dp.popen(*args, env=HANG, stdout=None)  # so that a cell is the first to hang
    read_until(proc, proc.stderr, "test hang at before-publish")  # a cell trained, unpublished
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait() == -signal.SIGKILL
    proc.stderr.close()
    assert not (store / "train-policy").exists() or not any((store / "train-policy").iterdir())
    keys = _cell_keys(run_cli, *args)
    checkpointed = {k for k in keys if _scratch_checkpoint(store, k).exists()}
    assert checkpointed  # at least the cell that hung

    rerun = _json(run_cli(*args, "--json"))  # the workers died with the driver: no lock is held
    steps_run = {}
    for cell in rerun["cells"]:
        metrics = cell["metrics"]
        assert metrics["steps"] == STEPS
        if cell["key"] in checkpointed:
            assert metrics["resumed_at"] > 0  # resumed from its checkpoint
        steps_run[cell["key"]] = metrics["steps"] - metrics["resumed_at"]
    assert all(steps_run[k] < STEPS for k in checkpointed)
    assert all(steps_run[k] == STEPS for k in set(keys) - checkpointed)  # not checkpointed


def _ctrl_c_then_rerun(dp, run_cli, tmp_path, read_until, terminal, *executor: str) -> pd.DataFrame:
    """A 4-cell sweep, Ctrl-C'd (SIGINT to its process group, as a terminal sends it) 10 s
    after its first cell started (later if no cell has checkpointed yet): it exits 130 within
    10 s, no cell is published after the signal, and the rerun resumes the interrupted cells
    from their checkpoints, reuses the finished ones and trains the rest from step 0 (no cell
    trained twice). Returns: the rerun's table (cells.parquet without wall_s)."""
    store = tmp_path / "s"
    steps = 600  # ~15 s a cell on 2 cores: two cells run, two wait when the signal comes
    grid = ("--dataset", "toy", *UNIFORM, "--steps", str(steps), *SMOKE)
    args = ("sweep", *grid, "--seeds", "0-3", "--workers", "2", "--store", str(store), *executor)
    _json(run_cli("fit-model", "--dataset", "toy", *SMOKE, "--store", str(store), "--json"))

    proc = dp.popen(*args, stdout=subprocess.DEVNULL, preexec_fn=terminal.preexec)
    read_until(proc, proc.stderr, "running:", limit_s=180)
    started = time.monotonic()
    while time.monotonic() - started < 10 or not any(
        (store / ".scratch" / "train-policy").glob("*/run/checkpoint.pt")
    ):  # 10 s in, and a cell has checkpointed (so that the rerun has one to resume from)
        assert time.monotonic() - started < 120, "no cell checkpointed in 2 min"
        time.sleep(0.5)
    code, signalled, took, err = terminal.ctrl_c(proc, wait_s=60)
    assert code == 130, err
    assert took < 10, f"exited {took:.1f} s after the signal"
    assert "interrupted; rerun the same command to resume" in err
    published = {m.parent.name: json.loads(m.read_text())["timing"]["finished"]
                 for m in (store / "train-policy").glob("*/manifest.json")}  # fmt: skip
    assert all(finished < signalled for finished in published.values())
    keys = _cell_keys(run_cli, *args)
    checkpointed = {k for k in keys if _scratch_checkpoint(store, k).exists()}
    assert checkpointed - set(published)  # the interrupted cells kept their checkpoints

    rerun = _json(run_cli(*args, "--json"))
    for cell in rerun["cells"]:
        metrics = cell["metrics"]
        assert metrics["steps"] == steps
        if cell["key"] in published:
            assert cell["cached"]
        elif cell["key"] in checkpointed:
            # went on from its checkpoint; at ``steps`` when the signal came after its last
            # step's checkpoint and before its publish (the rerun then trains nothing)
            assert 0 < metrics["resumed_at"] <= steps
        else:
            assert metrics["resumed_at"] == 0  # had not started
    assert rerun["table"] is not None
    return pd.read_parquet(Path(rerun["table"]["path"]) / "cells.parquet").drop(columns=["wall_s"])


@pytest.fixture(scope="module")
def local_ctrl_c_table(
    tmp_path_factory, cli_at, in_process_at, read_until, terminal
) -> pd.DataFrame:
    """The local executor's Ctrl-C'd and resumed sweep (its checks run here), once per module:
    its table is also the reference of the Ray executor's."""
    root = tmp_path_factory.mktemp("ctrl-c-local")
    cwd = root / "cwd"
    cwd.mkdir()
    return _ctrl_c_then_rerun(cli_at(cwd), in_process_at(cwd), root, read_until, terminal)


@pytest.mark.slow  # a sweep on 2 spawned workers, Ctrl-C'd 10 s in, then rerun: ~50 s
def test_ctrl_c_stops_a_local_sweep_within_seconds_and_the_rerun_resumes(local_ctrl_c_table):
    assert len(local_ctrl_c_table) == 4


@pytest.mark.slow  # the same on a local Ray instance: ~2 min on 2 cores
def test_ctrl_c_stops_a_ray_sweep_within_seconds_and_resumes_to_the_local_table(
    dp, run_cli, tmp_path, read_until, terminal, local_ctrl_c_table
):
    """Ray's Ctrl-C'd and resumed sweep ends in the local one's table: the same keys and, on
    CPU, the same scores (exact resume, and the executor changes no number)."""
    pytest.importorskip("ray", reason="the test extra installs ray; CI runs this test")
    ray = _ctrl_c_then_rerun(dp, run_cli, tmp_path, read_until, terminal, "--executor", "ray")
    pd.testing.assert_frame_equal(local_ctrl_c_table, ray)


def test_repro_table5_builds_the_grid_and_sweep_finds_it_done(table5_smoke, smoke_store, tmp_path):
    dp, _, built = table5_smoke  # repro table5 --profile smoke from a clean store
    store = smoke_store.copy(tmp_path / "store")  # the sweep records its run there
    assert built["ran"] == len(built["stages"])
    (table,) = [s for s in built["stages"] if s["stage"] == "sweep-table"]
    cells = pd.read_csv(Path(table["path"]) / "cells.csv")
    assert sorted(zip(cells.cql_lambda, cells.rollout_length)) == [
        (0.5, 1),
        (0.5, 5),
        (5.0, 1),
        (5.0, 5),
    ]
    assert set(cells.dataset) == {"hopper-medium-replay"} and set(cells.seed) == {0}
    assert cells.final_score.notna().all()
    # each hopper run logged where its penalty went and how well ℓ saw the simulator's error
    for stage in (s for s in built["stages"] if s["stage"] == "train-policy"):
        records = [json.loads(line) for line in Path(stage["outputs"]["eval_log"]).open()]
        assert all(1 <= r["penalty_states_effective"] <= 128 for r in records)
        assert all(0 <= r["g_floor_share"] <= 1 for r in records)
        assert all(-1 <= r["true_error_spearman"] <= 1 for r in records)
        assert all(0 <= r["velocity_clip_share"] <= 1 for r in records)
    swept = _json(dp("sweep", "table5", *SMOKE, "--store", str(store), "--json"))
    assert all(c["cached"] for c in swept["cells"])  # the same nodes, the same keys
    assert swept["table"]["key"] == table["key"] and swept["table"]["cached"]


def test_every_reading_runs_on_smoke_hopper_and_show_prints_where_its_penalty_went(
    smoke_store, run_cli, tmp_path
):
    """The four readings, on the smoke store's hopper data and model: each logs
    penalty_states_effective and g_floor_share at every evaluation, keeps them as final
    metrics, and ``show`` prints both (the uniform-ω controls, which have no g, are checked
    per update in tests/agents/test_model_based.py)."""
    store = smoke_store.copy(tmp_path / "store")
    res = run_cli(
        "sweep",
        "--dataset",
        "hopper-medium-replay",
        *SMOKE,
        "--steps",
        "40",
        *("--set", "method.rollout_every=20", "--set", "method.eval_every=20"),
        *("--set", "method.checkpoint_every=20", "--set", "method.rollout_batch=100"),
        *("--grid", "method.omega_at=state,action,batch,factored"),
        *("--store", str(store), "--workers", "1", "--json"),
    )
    cells = _json(res)["cells"]
    assert len(cells) == 4 and all(c["ok"] for c in cells)
    readings = set()
    for cell in cells:
        ref = Store(store).get("train-policy", cell["key"])
        readings.add(ref.manifest["resolved"]["omega_at"])
        records = [json.loads(line) for line in ref.file("eval_log").open()]
        assert len(records) == 2
        assert all(1 <= r["penalty_states_effective"] <= 128 for r in records)
        assert all(0 <= r["g_floor_share"] <= 1 for r in records)
        metrics = ref.manifest["metrics"]
        assert 1 <= metrics["penalty_states_effective"] <= metrics["penalty_states"] == 128
        shown = run_cli("show", cell["key"], "--store", str(store))
        assert shown.returncode == 0, shown.stderr
        assert "penalty_states_effective" in shown.stdout and "g_floor_share" in shown.stdout
    assert readings == {"state", "action", "batch", "factored"}


@pytest.mark.parametrize(
    "args,message",
    [
        (("--lambda", "-1"), "error: --lambda: must be >= 0, got -1.0"),
        (("--lambda", "x"), "error: --lambda 'x': expected a comma-separated list of float values"),
        (("--seeds", "2-1"), "error: --seeds '2-1': 2-1 is not a range of seeds >= 0"),
        (("--executor", "slurm"), "error: --executor: must be one of local, ray, got 'slurm'"),
        (("--workers", "0"), "error: --workers: must be > 0, got 0"),
        (("--lambda", "1,1"), "error: --lambda '1,1': a value is given twice"),
        (
            ("--grid", "method.omega_at=state,nope"),
            "error: --grid method.omega_at: must be one of state, action, batch, factored, "
            "got 'nope'",
        ),
        (
            ("--grid", "method.cql_lambda=1,2", "--lambda", "3"),
            "error: --grid method.cql_lambda and --lambda both set method.cql_lambda: give one "
            "of them",
        ),
        (
            ("--grid", "method.omega_at"),
            "error: --grid 'method.omega_at': expected FIELD=V1,V2 (e.g. "
            "method.omega_at=state,batch)",
        ),
        (
            ("--set", "method.disc_normalize=maybe"),
            "error: --set method.disc_normalize: expected true/false, got 'maybe'",
        ),
    ],
)
def test_bad_grids_are_refused_before_any_cell_runs(run_cli, tmp_path, args, message):
    res = run_cli("sweep", *TOY_GRID, *args, "--store", str(tmp_path / "s"))
    assert res.returncode == 2 and res.stderr.strip() == message
    assert not (tmp_path / "s" / "train-policy").exists()


def test_a_named_grid_takes_no_cell_options(run_cli, tmp_path):
    res = run_cli("sweep", "table5", "--lambda", "1", *SMOKE, "--store", str(tmp_path / "s"))
    assert res.returncode == 2 and "table5 is a named grid" in res.stderr
    res = run_cli("sweep", "toy", *SMOKE, "--store", str(tmp_path / "s"))
    assert res.returncode == 2 and "toy is not a named grid" in res.stderr


def test_the_plain_view_prints_one_line_per_start_and_end(capsys):
    from domain_pipe.cli.sweep_commands import SweepView
    from domain_pipe.orchestration.executors import CellResult

    view = SweepView(["a λ=1", "b λ=5"])
    with view:
        view.event((0, "start", None))
        view.event((0, "progress", ("combo score 9.7", 100, 300)))
        view.result(CellResult(0, "k0", metrics={"final_score": None, "final_return": 8.5}))
        view.result(CellResult(1, "k1", error="StageError: boom"))
    assert view.state == ["done", "failed"] and view.score[0] == "8.50"
    lines = capsys.readouterr().err.splitlines()
    assert lines == [
        "cell 1/2 running: a λ=1",
        "cell 1/2 done: a λ=1 final 8.50",
        "cell 2/2 failed: b λ=5: StageError: boom",
    ]


def test_the_live_table_shows_states_as_text_and_a_running_cells_wall_and_eta(monkeypatch):
    """The terminal table: states are plain styled text (no markup left in a cell), a running
    cell's wall time and ETA come from its elapsed time and step rate."""
    from rich.console import Console

    from domain_pipe.cli import sweep_commands
    from domain_pipe.orchestration.executors import CellResult

    clock = iter([100.0, 160.0])  # the start, then the table drawn 60 s later
    monkeypatch.setattr(sweep_commands.time, "monotonic", lambda: next(clock))
    view = sweep_commands.SweepView(["a [λ=1]", "b λ=5"], quiet=True)
    view.event((0, "start", None))
    view.event((0, "progress", ("domain step", 100, 400)))  # 100 of 400 steps done
    view.result(CellResult(1, "k1", metrics={"final_score": 61.5}, wall_s=12.0))
    console = Console(width=120, record=True)
    console.print(view._table())
    text = console.export_text()
    assert "[green]" not in text and "[/]" not in text
    (running,) = [line for line in text.splitlines() if "a [λ=1]" in line]
    assert "running" in running and "60s" in running and "180s" in running  # 300 steps left
    (done,) = [line for line in text.splitlines() if "b λ=5" in line]
    assert "done" in done and "61.50" in done and "12s" in done


@pytest.mark.parametrize(
    "grid, profile, cells, models",
    [
        ("table2-hopper", "cpu", 36, 9),  # 3 datasets × 4 methods × seeds 0-2, a model per seed
        ("table2-hopper", "smoke", 12, 3),
        ("readings-hopper", "cpu", 12, 3),  # state, action, factored + the t2 batch runs
        ("readings-hopper", "smoke", 4, 1),
    ],
)
def test_the_hopper_grids_plan_their_cells_and_a_model_per_seed(
    run_cli, tmp_path, grid, profile, cells, models
):
    stages = _json(
        run_cli(
            "sweep", grid, "--profile", profile, "--store", str(tmp_path), "--dry-run", "--json"
        )
    )["stages"]
    kinds = [s["stage"] for s in stages]
    assert kinds.count("train-policy") == cells and kinds.count("fit-model") == models
    assert kinds.count("train-sac-online") == 1 and kinds[-1] == "sweep-table"
