"""``repro --jobs N`` (``orchestration/parallel.py``): independent nodes are built side by side in
worker processes, never more than N at once and never before their inputs; a rerun reuses
them; a failure names its node; Ctrl-C stops every worker within seconds and a rerun resumes
each node from its scratch state.

The graph is a throw-away package (``tmp_package``): three ``count`` nodes that each count to
``steps`` (``pause`` seconds a step, the count kept in the key's scratch, so an interrupted node
resumes where it was), a ``join`` over them, a node that fails, one that fails on bad input,
and joins that need the failing node (directly or not). Every stage appends
``start NAME t`` / ``end NAME t`` lines to ``$DPT_EVENTS``.

The same walk runs on Ray (``--executor ray``: ``RayPool``): its Ctrl-C test, and a smoke build
of a model and two runs that read it, are at the end (slow: a local Ray instance).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

from domain_pipe.core.errors import StageError, UserError
from domain_pipe.core.project import PROJECT
from domain_pipe.orchestration.executors import run_cell
from domain_pipe.orchestration.parallel import Failure, _failed, run_parallel
from domain_pipe.store.pipeline import Hooks, open_pipeline

COUNT = '''\
"""Counts to ``steps``, one step every ``pause`` s, its count kept in scratch (resumable)."""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass

from domain_pipe.store.stage import RunContext, StageResult, StageSpec


@dataclass(frozen=True)
class Params:
    name: str = "c"
    steps: int = 3
    pause: float = 0.3


def _event(what: str, name: str) -> None:
    with open(os.environ["DPT_EVENTS"], "a") as f:
        f.write(f"{what} {name} {time.time()}\\n")


def run(ctx: RunContext) -> StageResult:
    _event("start", ctx.params.name)
    saved = ctx.scratch_dir / "count.json"
    done = json.loads(saved.read_text())["count"] if saved.exists() else 0
    resumed_at = done
    while done < ctx.params.steps:
        time.sleep(ctx.params.pause)
        done += 1
        saved.write_text(json.dumps({"count": done}))
        ctx.progress("count", done, ctx.params.steps)
    (ctx.out_dir / "count.json").write_text(json.dumps({"count": done}))
    _event("end", ctx.params.name)
    return StageResult(
        outputs={"count": "count.json"}, metrics={"count": done, "resumed_at": resumed_at}
    )


STAGE = StageSpec(name="count", params_type=Params, inputs=(), run=run, module=__name__)
'''

JOIN = '''\
"""The sum of its inputs' counts."""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass

from domain_pipe.store.stage import RunContext, StageResult, StageSpec


@dataclass(frozen=True)
class Params:
    pass


def run(ctx: RunContext) -> StageResult:
    with open(os.environ["DPT_EVENTS"], "a") as f:
        f.write(f"start join {time.time()}\\n")
    total = sum(json.loads(ref.file("count").read_text())["count"] for ref in ctx.inputs.values())
    (ctx.out_dir / "total.json").write_text(json.dumps({"total": total}))
    return StageResult(outputs={"total": "total.json"}, metrics={"total": total})


STAGE = StageSpec(name="join", params_type=Params, inputs=("x", "y", "z"), run=run, module=__name__)
'''

BOOM = """\
from __future__ import annotations

from dataclasses import dataclass

from domain_pipe.store.stage import RunContext, StageResult, StageSpec


@dataclass(frozen=True)
class Params:
    pass


def run(ctx: RunContext) -> StageResult:
    raise RuntimeError("boom: deliberate failure")


STAGE = StageSpec(name="boom", params_type=Params, inputs=(), run=run, module=__name__)
"""

BAD = """\
from __future__ import annotations

from dataclasses import dataclass

from domain_pipe.core.errors import UserError
from domain_pipe.store.stage import RunContext, StageResult, StageSpec


@dataclass(frozen=True)
class Params:
    pass


def run(ctx: RunContext) -> StageResult:
    raise UserError("bad input: the dataset is empty")


STAGE = StageSpec(name="bad", params_type=Params, inputs=(), run=run, module=__name__)
"""

GRAPH = """\
default_profile: dev
profiles:
  dev: small
  long: a count long enough to be interrupted
stages:
  count:
    module: PKG.count
    params:
      long: {steps: 40, pause: 0.2}  # 8 s a count: interrupted after ~1 s
  join:
    module: PKG.join
  boom:
    module: PKG.boom
  bad:
    module: PKG.bad
nodes:
  c{i}:
    foreach: {i: [1, 2, 3]}
    stage: count
    params: {name: "c{i}"}
  total: {stage: join, inputs: {x: c1, y: c2, z: c3}}
  nboom: {stage: boom}
  nbad: {stage: bad}
  after: {stage: join, inputs: {x: nboom, y: c1, z: c2}}
  after2: {stage: join, inputs: {x: after, y: c1, z: c3}}
  after-bad: {stage: join, inputs: {x: nbad, y: c1, z: c2}}
targets:
  fan: [total]
  fails: [c1, nboom]
  keeps-going: [after2, total]
  bad-input: [after-bad, total]
"""


@pytest.fixture
def fan(tmp_package, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict:
    pkg = tmp_package()
    for name, text in (("count.py", COUNT), ("join.py", JOIN), ("boom.py", BOOM), ("bad.py", BAD)):
        pkg.write(name, text)
    graph = pkg.src / "stages.yaml"
    graph.write_text(GRAPH.replace("PKG", pkg.name))
    events = tmp_path / "events.log"
    env = {
        "DOMAIN_PIPE_GRAPH": str(graph),
        "PYTHONPATH": os.pathsep.join(p for p in (str(pkg.src), os.environ.get("PYTHONPATH")) if p),
        "DPT_EVENTS": str(events),
    }
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    return {"graph": graph, "events": events, "env": env, "store": tmp_path / "S"}


def _events(path: Path) -> dict[str, dict[str, float]]:
    """{"start": {name: t}, "end": {name: t}} (the last of each)."""
    out: dict[str, dict[str, float]] = {"start": {}, "end": {}}
    for line in path.read_text().splitlines():
        what, name, t = line.split()
        out[what][name] = float(t)
    return out


def _most_at_once(events: dict) -> int:
    """The most nodes between their start and their end at one time."""
    edges = sorted(
        [(t, 1) for n, t in events["start"].items() if n in events["end"]]
        + [(t, -1) for t in events["end"].values()]
    )
    running = most = 0
    for _, change in edges:
        running += change
        most = max(most, running)
    return most


def test_jobs_build_side_by_side_never_more_than_asked_and_inputs_first(run_cli, fan) -> None:
    store = str(fan["store"])
    env = fan["env"]
    res = run_cli("repro", "fan", "--jobs", "2", "--store", store, "--json", env=env)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["ran"] == 4
    total = next(s for s in out["stages"] if s["node"] == "total")
    assert total["metrics"]["total"] == 9
    events = _events(fan["events"])
    assert _most_at_once(events) == 2  # two counts side by side, never three
    assert events["start"]["join"] >= max(events["end"].values())  # after all its inputs
    assert "runs beside: c1" in res.stderr  # the log says which run side by side
    again = json.loads(
        run_cli("repro", "fan", "--jobs", "2", "--store", store, "--json", env=env).stdout
    )
    assert again["ran"] == 0 and all(s["cached"] for s in again["stages"])


def test_jobs_1_builds_one_after_another_with_the_same_keys(run_cli, fan, tmp_path) -> None:
    env = fan["env"]
    two = json.loads(
        run_cli("repro", "fan", "--store", str(fan["store"]), "--json", env=env).stdout
    )
    fan["events"].write_text("")
    one_store = str(tmp_path / "one")
    one = run_cli("repro", "fan", "--jobs", "1", "--store", one_store, "--json", env=env)
    one = json.loads(one.stdout)
    assert _most_at_once(_events(fan["events"])) == 1
    assert [(s["node"], s["key"]) for s in one["stages"]] == [
        (s["node"], s["key"]) for s in two["stages"]
    ]


class InlinePool:
    """A pool of ``workers`` that runs each job in this process when polled (the scheduler's
    logic without processes); records how many jobs were out at once, and what ran."""

    def __init__(self, workers: int) -> None:
        self.workers, self.queued, self.most, self.ran = workers, [], 0, []

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass

    def submit(self, job) -> None:
        self.queued.append(job)
        self.most = max(self.most, len(self.queued))
        assert len(self.queued) <= self.workers

    def poll(self, timeout: float = 0.2):
        job = self.queued.pop(0)
        self.ran.append(job.planned.node)
        yield from run_cell(job, lambda event: None)


def _inline(pools: list[InlinePool]):
    def pool(workers: int) -> InlinePool:
        pools.append(InlinePool(workers))
        return pools[-1]

    return pool


def test_a_failed_node_is_named_and_the_nodes_beside_it_finish(fan) -> None:
    pipeline = open_pipeline(fan["graph"], fan["store"], PROJECT)
    plan = pipeline.plan("fails", "dev")
    pools: list[InlinePool] = []
    with pytest.raises(StageError, match=r"1 node\(s\) failed: nboom \(\w+\): RuntimeError: boom"):
        run_parallel(pipeline, plan, "dev", "cpu", 2, 1, Hooks(), pool=_inline(pools))
    assert pools[0].most == 2  # c1 and nboom were out together
    assert pipeline.store.get("count", plan[0].key) is not None  # c1 still finished


def test_a_failed_node_skips_its_dependants_and_the_others_go_on(fan) -> None:
    """nboom fails: after (needs it) and after2 (needs after) are skipped and named; the
    independent c1-c3 and total are all built, even those that start after the failure."""
    pipeline = open_pipeline(fan["graph"], fan["store"], PROJECT)
    plan = pipeline.plan("keeps-going", "dev")
    pools: list[InlinePool] = []
    logged: list[str] = []
    with pytest.raises(StageError) as caught:
        run_parallel(
            pipeline, plan, "dev", "cpu", 1, 1, Hooks(log=logged.append), pool=_inline(pools)
        )
    message = str(caught.value)
    assert message.startswith("1 node(s) failed: nboom (")
    assert message.endswith("2 node(s) skipped, as they need a failed one: after, after2")
    assert caught.value.exit_code == 1
    assert pools[0].ran.index("nboom") < pools[0].ran.index("total")  # went on after it
    assert sorted(pools[0].ran) == ["c1", "c2", "c3", "nboom", "total"]
    built = {p.node for p in plan if pipeline.store.get(p.stage.name, p.key) is not None}
    assert built == {"c1", "c2", "c3", "total"}
    assert any("nboom failed (RuntimeError: boom" in line for line in logged)
    # a rerun has only the failed branch left: the rest is cached
    with pytest.raises(StageError, match="nboom"):
        run_parallel(pipeline, plan, "dev", "cpu", 1, 1, Hooks(), pool=_inline(pools))
    assert pools[1].ran == ["nboom"]


def test_a_node_failing_on_bad_input_is_exit_2_and_names_what_it_skipped(run_cli, fan) -> None:
    res = run_cli("repro", "bad-input", "--jobs", "2", "--store", str(fan["store"]), env=fan["env"])
    assert res.code == 2, res.stderr
    line = res.stderr.strip().splitlines()[-1]
    assert line.startswith("error: nbad (")
    assert line.endswith(
        "bad input: the dataset is empty; 1 node(s) skipped, as they need a failed one: after-bad"
    )
    pipeline = open_pipeline(fan["graph"], fan["store"], PROJECT)
    total = next(p for p in pipeline.plan("fan", "dev") if p.node == "total")
    assert pipeline.store.get("join", total.key) is not None  # the other branch was built


@pytest.mark.parametrize(
    "errors,kind,message",
    [
        (["UserError: empty"], UserError, "n0 (k0): empty"),
        (["UserError: a", "UserError: b"], UserError, "2 node(s) failed: n0 (k0): a; n1 (k1): b"),
        (
            ["UserError: a", "RuntimeError: b"],
            StageError,
            "2 node(s) failed: n0 (k0): a; n1 (k1): ",
        ),
    ],
)
def test_the_exit_code_is_2_only_when_every_failure_was_bad_input(errors, kind, message) -> None:
    failures = [Failure(f"n{i}", f"k{i}", e) for i, e in enumerate(errors)]
    error = _failed(failures, [])
    assert type(error) is kind and str(error).startswith(message)


def test_an_error_names_ten_skipped_nodes_then_counts_the_rest() -> None:
    error = _failed([Failure("n", "k", "RuntimeError: x")], [f"s{i}" for i in range(12)])
    assert str(error).endswith("12 node(s) skipped, as they need a failed one: s0, s1, s2, s3, "
                               "s4, s5, s6, s7, s8, s9 and 2 more")  # fmt: skip


def test_jobs_must_be_positive(run_cli, fan) -> None:
    res = run_cli("repro", "fan", "--jobs", "0", "--store", str(fan["store"]), env=fan["env"])
    assert res.returncode == 2 and res.stderr.strip() == "error: --jobs: must be > 0, got 0"
    assert not fan["store"].exists() or not list(fan["store"].glob("count/*"))


@pytest.mark.parametrize(
    "executor",
    [
        ("--jobs", "2"),
        pytest.param(("--executor", "ray"), marks=pytest.mark.slow),  # a local Ray instance
    ],
    ids=["local", "ray"],
)
def test_ctrl_c_stops_every_job_within_seconds_and_a_rerun_resumes_each(
    dp, fan, terminal, executor
) -> None:
    """Two nodes counting when the signal comes (on Ray: the local instance's two CPUs hold
    two tasks): exit 130 within 10 s, nothing published, no worker left counting; the rerun
    resumes both where they were and counts the third from 0."""
    if "ray" in executor:
        pytest.importorskip("ray", reason="the test extra installs ray; CI runs this test")
    store = fan["store"]
    args = ("repro", "fan", "--profile", "long", *executor, "--store", str(store))
    proc = dp.popen(*args, env=fan["env"], preexec_fn=terminal.preexec)
    deadline = time.monotonic() + 120
    scratch = store / ".scratch" / "count"
    while len(list(scratch.glob("*/count.json"))) < 2:  # both jobs have counted
        assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read()
        time.sleep(0.2)
    time.sleep(1.0)
    code, _, took, err = terminal.ctrl_c(proc, wait_s=30)
    assert code == 130, err
    assert took < 10, f"exited {took:.1f} s after the signal"
    assert "interrupted; rerun the same command to resume" in err
    assert not list(store.glob("count/*/manifest.json"))  # nothing published
    time.sleep(0.5)
    counted = [json.loads(p.read_text())["count"] for p in scratch.glob("*/count.json")]
    assert len(counted) == 2 and all(0 < c < 40 for c in counted)
    assert _alive_workers(fan["graph"]) == []  # no orphan worker goes on counting

    rerun = dp(*args, "--json", env=fan["env"])
    assert rerun.returncode == 0, rerun.stderr
    counts = [s for s in json.loads(rerun.stdout)["stages"] if s["stage"] == "count"]
    resumed = sorted(s["metrics"]["resumed_at"] for s in counts)
    assert resumed[0] == 0 and sorted(resumed[1:]) == sorted(counted)  # two went on, one new
    assert all(s["metrics"]["count"] == 40 for s in counts)


def _alive_workers(graph: Path) -> list[int]:
    """Processes whose environment names this test's graph (the build's workers)."""
    alive = []
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            environ = (proc / "environ").read_bytes()
        except OSError:
            continue
        if f"DOMAIN_PIPE_GRAPH={graph}".encode() in environ and int(proc.name) != os.getpid():
            alive.append(int(proc.name))
    return alive


def test_the_log_says_how_many_at_once_and_names_progress_by_node(run_cli, fan) -> None:
    res = run_cli("repro", "fan", "--jobs", "3", "--store", str(fan["store"]), env=fan["env"])
    assert res.returncode == 0, res.stderr
    assert "4 node(s), 4 to build: up to 3 at a time, 1 torch thread(s) each" in res.stderr
    lines = res.stderr.splitlines()
    assert {
        name for name in ("c1", "c2", "c3") if any(ln.startswith(f"{name} 1/3") for ln in lines)
    } == {
        "c1",
        "c2",
        "c3",
    }


@pytest.mark.slow  # a local Ray instance: ~20 s
def test_on_ray_a_failed_node_skips_its_dependants_and_the_others_are_built(run_cli, fan) -> None:
    pytest.importorskip("ray", reason="the test extra installs ray; CI runs this test")
    store = fan["store"]
    res = run_cli(
        "repro", "keeps-going", "--executor", "ray", "--store", str(store), env=fan["env"]
    )
    assert res.code == 1, res.stderr
    line = res.stderr.strip().splitlines()[-1]
    assert line.startswith("error: 1 node(s) failed: nboom (")
    assert "RuntimeError: boom: deliberate failure" in line
    assert line.endswith("2 node(s) skipped, as they need a failed one: after, after2")
    pipeline = open_pipeline(fan["graph"], store, PROJECT)
    built = {
        p.node
        for p in pipeline.plan("keeps-going", "dev")
        if pipeline.store.get(p.stage.name, p.key)
    }
    assert built == {"c1", "c2", "c3", "total"}


# a model and two runs that read it, at the smoke profile: the repo's profiles and stages, these
# nodes (the toy's, without the toy target's pinned params, so that the smoke budget applies)
SMOKE_NODES = {
    "toy-dataset": {"stage": "make-dataset-toy"},
    "toy-model": {"stage": "fit-model", "inputs": {"dataset": "toy-dataset"}},
    **{
        f"run-s{seed}": {
            "stage": "train-policy",
            "inputs": {"dataset": "toy-dataset", "model": "toy-model"},
            "params": {"seed": seed, "method": {"algo": "combo"}},
        }
        for seed in (0, 1)
    },
}


def smoke_graph(repo: Path, path: Path) -> Path:
    """``path``: the repo's stages.yaml with only SMOKE_NODES and the target model-and-runs."""
    import yaml

    graph = yaml.safe_load((repo / "stages.yaml").read_text())
    graph["nodes"] = SMOKE_NODES
    graph["targets"] = {"model-and-runs": ["run-s0", "run-s1"]}
    path.write_text(yaml.safe_dump(graph, sort_keys=False))
    return path


@pytest.mark.slow  # a local Ray instance and a smoke model and two runs: ~1 min on 2 cores
def test_ray_builds_a_model_then_the_runs_that_read_it_and_a_rerun_is_all_cached(
    run_cli, repo_root, tmp_path
) -> None:
    pytest.importorskip("ray", reason="the test extra installs ray; CI runs this test")
    graph = smoke_graph(repo_root, tmp_path / "smoke.yaml")
    store = tmp_path / "store"
    args = ("--graph", str(graph), "repro", "model-and-runs", "--profile", "smoke")
    args += ("--device", "cpu", "--store", str(store), "--executor", "ray", "--json")
    built = run_cli(*args)
    assert built.code == 0, built.stderr
    out = json.loads(built.stdout)
    assert out["ran"] == 4 and [s["node"] for s in out["stages"]] == list(SMOKE_NODES)
    assert "4 node(s), 4 to build on Ray (a local instance: 2 CPUs" in built.stderr
    assert "run-s1 runs beside: run-s0" in built.stderr  # the two runs side by side
    model = next(s for s in out["stages"] if s["node"] == "toy-model")
    for run in (s for s in out["stages"] if s["node"].startswith("run-")):
        manifest = json.loads((Path(run["path"]) / "manifest.json").read_text())
        assert manifest["inputs"]["model"]["key"] == model["key"]  # read the published model
        assert run["metrics"]["steps"] == 300  # the smoke budget
    again = run_cli(*args)
    assert again.code == 0, again.stderr
    rerun = json.loads(again.stdout)
    assert rerun["ran"] == 0 and all(s["cached"] for s in rerun["stages"])
    assert "on Ray" not in again.stderr  # nothing to build: no cluster needed
