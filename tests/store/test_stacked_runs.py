"""StageSpec.stack_param / run_stacked: runs of a stage that differ only in one param, made in
one call (``Runner.run(stack=True)``), each published under its own key as its lone run is."""

from __future__ import annotations

import json
import sys

import pytest

from domain_pipe.store.pipeline import Pipeline, Project, load_pipeline
from domain_pipe.store.stage import StageSpec
from domain_pipe.store.store import Store

STAGE = """\
from __future__ import annotations

import json
from dataclasses import dataclass

from domain_pipe.store.stage import RunContext, StageResult, StageSpec

CALLS = []  # the seeds of every run_stacked call
FAIL = []  # when set, run_stacked raises after writing its outputs


@dataclass(frozen=True)
class Params:
    seed: int = 0
    scale: int = 1


def run_stacked(ctxs: list[RunContext]) -> list[StageResult]:
    CALLS.append([ctx.params.seed for ctx in ctxs])
    for ctx in ctxs:
        (ctx.out_dir / "out.json").write_text(json.dumps(ctx.params.seed * ctx.params.scale))
        (ctx.scratch_dir / "resume").write_text("state")
    if FAIL:
        raise RuntimeError("the stacked run failed")
    return [StageResult(outputs={"out": "out.json"}) for _ in ctxs]


def run(ctx: RunContext) -> StageResult:
    return run_stacked([ctx])[0]


STAGE = StageSpec(name="seeded", params_type=Params, inputs=(), run=run, module=__name__,
                  stack_param="seed", run_stacked=run_stacked)
"""

STAGES_YAML = """\
default_profile: dev
profiles: {dev: small}
stages:
  seeded: {module: PKG.stage_seeded}
nodes:
  s{seed}:
    foreach: {seed: [0, 1, 2]}
    stage: seeded
    params: {seed: "{seed}"}
  wide-s0: {stage: seeded, params: {seed: 0, scale: 10}}
targets:
  all: [s0, wide-s0, s1, s2]
"""


@pytest.fixture
def pipe(tmp_package, tmp_path) -> Pipeline:
    pkg = tmp_package()
    pkg.write("stage_seeded.py", STAGE)
    yaml_path = tmp_path / "stages.yaml"
    yaml_path.write_text(STAGES_YAML.replace("PKG", pkg.name))
    return Pipeline(load_pipeline(yaml_path), Store(tmp_path / "S"), Project(package=pkg.name))


def stage_module(pipe: Pipeline):
    module = sys.modules[pipe.stage("seeded").module]
    module.CALLS.clear()
    module.FAIL.clear()
    return module


def outputs(pipe: Pipeline, outcomes) -> dict[str, int]:
    return {o.node: json.loads((o.ref.path / "out.json").read_text()) for o in outcomes}


def test_runs_that_differ_in_the_seed_are_made_in_one_call(pipe) -> None:
    module = stage_module(pipe)
    plan = pipe.plan("all", "dev")
    outcomes = pipe.run(plan, "dev", stack=True)
    assert module.CALLS == [[0, 1, 2], [0]]  # the seeds together; scale 10 is another run
    assert [o.node for o in outcomes] == [p.node for p in plan]
    assert outputs(pipe, outcomes) == {"s0": 0, "s1": 1, "s2": 2, "wide-s0": 0}
    assert len({o.ref.key for o in outcomes}) == 4
    assert all(o.ref.manifest["key"] == p.key for o, p in zip(outcomes, plan))


def test_a_stacked_run_publishes_what_lone_runs_publish(pipe, tmp_path) -> None:
    module = stage_module(pipe)
    stacked = pipe.run(pipe.plan("all", "dev"), "dev", stack=True)
    lone_pipe = Pipeline(pipe.spec, Store(tmp_path / "lone"), pipe.project)
    lone = lone_pipe.run(lone_pipe.plan("all", "dev"), "dev")
    assert module.CALLS[2:] == [[0], [0], [1], [2]]  # without stack=True: one run each
    assert {o.node: o.ref.key for o in stacked} == {o.node: o.ref.key for o in lone}
    assert outputs(pipe, stacked) == outputs(lone_pipe, lone)


def test_a_cached_run_is_left_out_of_the_stack(pipe) -> None:
    module = stage_module(pipe)
    plan = {p.node: p for p in pipe.plan("all", "dev")}
    pipe.run([plan["s1"]], "dev")
    outcomes = pipe.run(list(plan.values()), "dev", stack=True)
    assert module.CALLS == [[1], [0, 2], [0]]
    assert {o.node: o.cached for o in outcomes} == {
        "s0": False,
        "wide-s0": False,
        "s1": True,
        "s2": False,
    }


def test_a_failed_stack_publishes_nothing_and_keeps_each_scratch(pipe) -> None:
    module = stage_module(pipe)
    module.FAIL.append(True)
    plan = [p for p in pipe.plan("all", "dev") if p.node != "wide-s0"]
    with pytest.raises(RuntimeError, match="stacked run failed"):
        pipe.run(plan, "dev", stack=True)
    for planned in plan:
        assert pipe.store.get("seeded", planned.key) is None
        assert (pipe.store.scratch_dir("seeded", planned.key) / "resume").exists()
    assert not any((pipe.store.root / ".tmp").iterdir())


def test_stack_param_and_run_stacked_go_together() -> None:
    with pytest.raises(ValueError, match="go together"):
        StageSpec("s", dict, (), lambda ctx: None, __name__, stack_param="seed")
