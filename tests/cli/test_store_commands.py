"""`gc`, `list` and `show` on a store holding a user's own work: a stage command's run, a sweep
(its cells and table) and a robustness grid (its cells and collector) are user runs, which gc
keeps, while an unreachable artifact that nobody asked for goes.

Commands run in process on a copy of the session's smoke store (its hopper policy feeds the
robustness grid)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from domain_pipe.core.project import PROJECT
from domain_pipe.store.pipeline import Pipeline, load_pipeline
from domain_pipe.store.store import Store

SMOKE = ("--profile", "smoke", "--device", "cpu")
REPO = Path(__file__).resolve().parents[2]


def _json(res) -> dict:
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def _user_work(cli, smoke_store, store: Path) -> dict[str, set[str]]:
    """Run a sweep, a robustness grid and a stage command into ``store``. Returns: the
    command -> the "STAGE/KEY" of every artifact it made."""
    where = ("--store", str(store), *SMOKE, "--json")
    sweep = _json(
        cli("sweep", "--dataset", "toy", "--algo", "combo", "--steps", "20", "--seeds", "0-1",
            "--workers", "1", *where)
    )  # fmt: skip
    policy = next(
        s for s in smoke_store.fig8["stages"] if s["node"] == "t2-domain-hopper-medium-s0"
    )
    robustness = _json(
        cli("robustness", "--policy", policy["key"], "--gravity", "1.5", "--friction", "1",
            "--epsilon", "0", "--attacks", "none", "--episodes", "1", "--workers", "1", *where)
    )  # fmt: skip
    run = _json(cli("train-policy", "--env", "toy", "--algo", "combo", "--steps", "20",
                    "--seed", "7", *where))  # fmt: skip
    made = {}
    for name, grid in (("sweep", sweep), ("robustness", robustness)):
        cell_stage = "train-policy" if name == "sweep" else "eval-robustness"
        stages = {f"{cell_stage}/{c['key']}" for c in grid["cells"]}
        assert all(not c["cached"] for c in grid["cells"]), name  # made by this command
        made[name] = stages | {f"{grid['table']['stage']}/{grid['table']['key']}"}
    made["train-policy"] = {f"train-policy/{run['key']}"}
    return made


def test_gc_keeps_every_kind_of_user_run_and_removes_an_orphan(run_cli, smoke_store, tmp_path):
    store = smoke_store.copy(tmp_path / "store")
    made = _user_work(run_cli, smoke_store, store)
    assert [len(refs) for refs in made.values()] == [3, 2, 1]  # 2 cells + table, 1 + collector
    # an unreachable artifact no command asked for (built in process, as a graph build would)
    pipeline = Pipeline(load_pipeline(REPO / "stages.yaml"), Store(store), PROJECT)
    orphan = pipeline.run(
        [pipeline.plan_stage("make-dataset-toy", "smoke", {"transitions": 123})], "smoke"
    )[-1].ref
    s = ("--store", str(store))

    dry = run_cli("gc", *s)
    assert dry.returncode == 0, dry.stderr
    assert f"make-dataset-toy/{orphan.key}" in dry.stdout
    for refs in made.values():
        assert not any(ref.split("/")[1] in dry.stdout for ref in refs), dry.stdout

    listed = {
        f"{r['stage']}/{r['key']}": r for r in _json(run_cli("list", *s, "--json"))["artifacts"]
    }
    for command, refs in made.items():
        assert {listed[ref]["made_by"] for ref in refs} == {command}
        assert all(listed[ref]["user"] for ref in refs)
    (table,) = [ref for ref in made["sweep"] if ref.startswith("sweep-table/")]
    shown = run_cli("show", table.split("/")[1], *s)
    assert "yes, made by sweep" in shown.stdout, shown.stdout

    assert run_cli("gc", "--delete", *s).returncode == 0
    left = {f"{ref.stage}/{ref.key}" for ref in Store(store).artifacts()}
    assert set().union(*made.values()) <= left
    assert f"make-dataset-toy/{orphan.key}" not in left
    assert not orphan.path.exists()


@pytest.fixture(scope="module")
def grid_store(tmp_path_factory, in_process_at) -> tuple[Path, dict]:
    """A 4-cell toy sweep (omega_at state / batch × seeds 0-1, one evaluation each), made in
    process once for the module (tests read it, or write beside it). Returns: the store, the
    sweep's JSON."""
    from domain_pipe.orchestration import executors

    def run_local(jobs, workers):  # each cell in this process, in turn (what a worker runs)
        for job in jobs:
            events = []
            results = executors.run_cell(job, events.append)
            yield from events
            yield from results

    root = tmp_path_factory.mktemp("grid")
    (root / "cwd").mkdir()
    store = root / "store"
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(executors, "run_local", run_local)
        made = _json(
            in_process_at(root / "cwd")(
                "sweep", "--dataset", "toy", "--grid", "method.omega_at=state,batch", "--seeds",
                "0-1", "--steps", "100", "--store", str(store), *SMOKE, "--json",
            )
        )  # fmt: skip
    return store, made


def test_compare_tabulates_what_differs_and_overlays_a_metric(run_cli, grid_store, tmp_path):
    store, made = grid_store
    s = ("--store", str(store))
    table = made["table"]["key"]
    res = _json(run_cli("compare", "--sweep", table[:6], *s, "--sort", "final_return", "--json"))
    assert res["differing"] == ["method.omega_at", "seed"]
    assert sorted(r["key"] for r in res["runs"]) == sorted(c["key"] for c in made["cells"])
    returns = [r["final_return"] for r in res["runs"]]
    assert returns == sorted(returns, reverse=True)
    assert {r["method.omega_at"] for r in res["runs"]} == {"state", "batch"}

    two = [c["key"][:8] for c in made["cells"][:2]]  # state and batch, seed 0
    out = tmp_path / "figs" / "penalty.svg"
    res = _json(run_cli("compare", *two, *s, "--plot", "penalty", "--out", str(out), "--json"))
    assert res["differing"] == ["method.omega_at"]  # only seeds would be "all"
    assert res["plot"]["variants"] == ["omega_at=state", "omega_at=batch"]
    assert out.read_text().startswith("<?xml") and "n=1" in out.read_text()

    text = run_cli("compare", "--sweep", table, *s)
    assert text.returncode == 0 and text.stdout.splitlines()[0].split()[:4] == [
        "key", "node", "dataset", "method.omega_at"
    ]  # fmt: skip
    for args, message in [
        (("--plot", "nope"), "error: --plot nope: no run logged it (their eval.jsonl has: "),
        ((two[0][:2],), "key prefix"),
        ((made["cells"][0]["key"], "--sort", "nope"), "error: --sort nope: no such column"),
        ((), "error: name the runs: compare KEY [KEY ...] or --sweep KEY"),
        (("--sweep", made["cells"][0]["key"]), "a train-policy artifact, not a sweep-table"),
    ]:
        bad = run_cli("compare", *(args if args[:1] != ("--plot",) else (*two, *args)), *s)
        assert bad.returncode == 2 and message in bad.stderr, (args, bad.stderr)


def test_report_runs_of_a_sweep_and_all_runs_go_beside_the_store(run_cli, grid_store):
    store, made = grid_store
    s = ("--store", str(store))
    res = _json(run_cli("report", "--runs", made["table"]["key"][:6], *s, "--json"))
    out = store.parent / "store-runs-report"
    assert res["out"] == str(out)  # beside the store, not the checkout's reports/
    names = sorted(Path(f).name for f in res["files"])
    assert names == sorted(
        [
            "README.md",
            "runs.csv",
            "runs.md",
            "curves-toy.png",
            f"sweep-{made['table']['key'][:8]}.md",
        ]
    )
    rows = (out / "runs.md").read_text().splitlines()
    assert rows[0].startswith("| key | node | dataset | method.omega_at | seed | final_score")
    assert len(rows) == 2 + 4
    every = _json(run_cli("report", "--all-runs", *s, "--out", str(store.parent / "all"), "--json"))
    assert (store.parent / "all" / "runs.csv").read_text() == (out / "runs.csv").read_text()
    assert len(every["files"]) == len(res["files"])
