"""StageSpec.input_defaults: parameter values derived at planning from the upstream artifacts
and from the values the other layers request (``input_defaults(upstream, requested)``).

The derived layer sits over the stages.yaml profile values and under node-level values,
``--seed``, ``--set`` and a stage command's values; a graph node and the equivalent stage
command with the same values (its inputs given as artifacts or as planned nodes) get the same
key.
"""

from __future__ import annotations

import sys

import pytest

from domain_pipe.store.pipeline import Pipeline, PipelineError, Project, load_pipeline
from domain_pipe.store.store import Store

STAGE_UP = """\
from __future__ import annotations

import json
from dataclasses import dataclass

from domain_pipe.store.stage import RunContext, StageResult, StageSpec


@dataclass(frozen=True)
class Params:
    n: int = 3
    scale: float = 1.0


def run(ctx: RunContext) -> StageResult:
    (ctx.out_dir / "up.json").write_text(json.dumps({"n": ctx.params.n}))
    return StageResult(outputs={"up": "up.json"})


STAGE = StageSpec(name="up", params_type=Params, inputs=(), run=run, module=__name__)
"""

STAGE_DOWN = """\
from __future__ import annotations

import json
from dataclasses import dataclass, field

from domain_pipe.store.stage import RunContext, StageResult, StageSpec

CALLS = []  # the (upstream, requested) arguments input_defaults was called with
RETURN = {}  # when set, input_defaults returns this instead
MUTATE = []  # when set, input_defaults scribbles over its arguments


@dataclass(frozen=True)
class Inner:
    lr: float = 0.5
    depth: int = 1


@dataclass(frozen=True)
class Params:
    k: int = 0
    seed: int = 0
    tag: str = "none"
    inner: Inner = field(default_factory=Inner)


def derive(upstream, requested):
    CALLS.append((upstream, requested))
    if RETURN:
        return RETURN["value"]
    stage, params = upstream["src"]
    if MUTATE:
        requested["inner"]["depth"] = -1
        params["n"] = -1
    # a requested tag "wide" (node value, --set or command value) widens the derived lr
    lr = params["scale"] if requested.get("tag") == "wide" else params["scale"] / 10
    return {"k": params["n"] * 10, "seed": params["n"] + 100, "tag": stage, "inner.lr": lr}


def run(ctx: RunContext) -> StageResult:
    (ctx.out_dir / "down.json").write_text(json.dumps({"k": ctx.params.k}))
    return StageResult(outputs={"down": "down.json"})


STAGE = StageSpec(name="down", params_type=Params, inputs=("src",), run=run, module=__name__,
                  input_defaults=derive)
"""

STAGES_YAML = """\
default_profile: dev
profiles: {dev: small}
stages:
  up: {module: PKG.stage_up}
  down:
    module: PKG.stage_down
    params:
      dev: {k: 99, tag: from-profile, inner: {depth: 4}}
nodes:
  u: {stage: up, params: {n: 4, scale: 2.0}}
  d: {stage: down, inputs: {src: u}}
  d-node: {stage: down, params: {k: 7, inner.lr: 0.9}, inputs: {src: u}}
  d-wide: {stage: down, params: {tag: wide}, inputs: {src: u}}
targets:
  t: [d, d-node]
  wide: [d-wide]
"""


@pytest.fixture
def pipe(tmp_package, tmp_path) -> Pipeline:
    pkg = tmp_package()
    pkg.write("stage_up.py", STAGE_UP)
    pkg.write("stage_down.py", STAGE_DOWN)
    yaml_path = tmp_path / "stages.yaml"
    yaml_path.write_text(STAGES_YAML.replace("PKG", pkg.name))
    return Pipeline(load_pipeline(yaml_path), Store(tmp_path / "S"), Project(package=pkg.name))


def down_module(pipe: Pipeline):
    """The imported module of stage down (imported now if need be)."""
    return sys.modules[pipe.stage("down").module]


def by_node(plan) -> dict:
    return {p.node: p for p in plan}


def test_derived_values_beat_the_profile_and_lose_to_node_values(pipe) -> None:
    plan = by_node(pipe.plan("t", "dev"))
    d, d_node = plan["d"].params, plan["d-node"].params
    # derived (k = 10 n, tag = upstream stage, inner.lr = scale / 10) over the profile values
    assert (d.k, d.seed, d.tag, d.inner.lr) == (40, 104, "up", 0.2)
    assert d.inner.depth == 4  # a nested profile value the derived layer leaves alone
    # node-level values over the derived ones
    assert (d_node.k, d_node.inner.lr, d_node.tag, d_node.inner.depth) == (7, 0.9, "up", 4)
    assert plan["d"].key != plan["d-node"].key


def test_hook_gets_upstream_stage_and_plain_params(pipe) -> None:
    pipe.plan("t", "dev")
    calls = down_module(pipe).CALLS
    assert [up for up, _ in calls] == [{"src": ("up", {"n": 4, "scale": 2.0})}] * 2  # per node


def test_hook_gets_the_requested_values_nested(pipe) -> None:
    """requested: profile values <- node values <- --seed <- --set, merged and nested (dotted
    names too), not yet coerced; without the derived layer."""
    pipe.plan("t", "dev", {"d-node": {"inner.depth": "6", "tag": "x"}}, seed=3)
    (_, for_d), (_, for_d_node) = down_module(pipe).CALLS
    assert for_d == {"k": 99, "tag": "from-profile", "inner": {"depth": 4}, "seed": 3}
    assert for_d_node == {"k": 7, "tag": "x", "inner": {"depth": "6", "lr": 0.9}, "seed": 3}


def test_derived_values_may_depend_on_node_and_set_values(pipe) -> None:
    """The hook reads a node-level value and a --set value; the derived layer follows them,
    still loses to explicit values, and equal values give equal keys on every path."""
    base = by_node(pipe.plan("t", "dev"))
    wide = by_node(pipe.plan("wide", "dev"))["d-wide"]  # node-level tag: wide
    assert (wide.params.tag, wide.params.inner.lr, wide.params.k) == ("wide", 2.0, 40)
    assert base["d"].params.inner.lr == 0.2 and wide.key != base["d"].key
    by_set = by_node(pipe.plan("t", "dev", {"d": {"tag": "wide"}}))["d"]  # --set d.tag=wide
    assert by_set.params == wide.params and by_set.key == wide.key
    explicit = by_node(pipe.plan("wide", "dev", {"d-wide": {"inner.lr": "0.3"}}))["d-wide"]
    assert explicit.params.inner.lr == 0.3  # --set still beats the derived value
    # a stage command with the same values plans the same key as the graph node
    command = pipe.plan_stage("down", "dev", {"tag": "wide"}, {"src": base["u"]})
    assert command.params == wide.params and command.key == wide.key
    assert down_module(pipe).CALLS[-1][1] == {"k": 99, "tag": "wide", "inner": {"depth": 4}}


def test_seed_and_set_beat_derived_values(pipe) -> None:
    plan = by_node(pipe.plan("t", "dev", {"d": {"k": "5", "inner.lr": "0.3"}}, seed=3))
    d = plan["d"].params
    assert (d.k, d.inner.lr, d.seed, d.tag) == (5, 0.3, 3, "up")
    assert plan["d-node"].params.seed == 3


def test_upstream_change_changes_derived_params_and_key(pipe) -> None:
    base = by_node(pipe.plan("t", "dev"))
    other = by_node(pipe.plan("t", "dev", {"u": {"n": "6"}}))
    assert other["d"].params.k == 60 and other["d-node"].params.k == 7
    assert other["d"].key != base["d"].key


def test_graph_node_and_stage_command_share_the_key(pipe) -> None:
    plan = by_node(pipe.plan("t", "dev"))
    up_ref = pipe.run([plan["u"]], "dev")[0].ref
    from_artifact = pipe.plan_stage("down", "dev", {}, {"src": up_ref})
    assert from_artifact.key == plan["d"].key and from_artifact.params == plan["d"].params
    assert from_artifact.inputs == {"src": up_ref.key}
    from_plan = pipe.plan_stage("down", "dev", {}, {"src": plan["u"]})
    assert from_plan.key == plan["d"].key and from_plan.inputs == {"src": "u"}
    # a command's values sit where node-level values do
    with_values = pipe.plan_stage("down", "dev", {"k": 7, "inner.lr": 0.9}, {"src": up_ref})
    assert with_values.key == plan["d-node"].key
    assert down_module(pipe).CALLS[-1][0] == {"src": ("up", {"n": 4, "scale": 2.0})}


def test_hook_cannot_change_the_planned_upstream(pipe) -> None:
    mod = down_module(pipe)
    plan = by_node(pipe.plan("t", "dev"))
    mod.CALLS[0][0]["src"][1]["n"] = 1000  # the hook was given a copy
    assert plan["u"].material["params"]["n"] == 4


def test_hook_cannot_change_the_requested_values(pipe) -> None:
    mod = down_module(pipe)
    mod.MUTATE.append(True)  # the hook scribbles over both of its arguments
    plan = by_node(pipe.plan("t", "dev"))
    mod.MUTATE.clear()
    assert plan["u"].material["params"]["n"] == 4
    assert plan["d"].params.inner.depth == 4 and plan["d-node"].params.inner.depth == 4
    again = by_node(pipe.plan("t", "dev"))  # the profile values in the spec are intact
    assert again["d"].params.inner.depth == 4


def test_bad_return_values_are_pipeline_errors(pipe) -> None:
    mod = down_module(pipe)
    mod.RETURN["value"] = ["k", 1]
    with pytest.raises(PipelineError, match="input_defaults of stage down returned list"):
        pipe.plan("t", "dev")
    mod.RETURN["value"] = {"nope": 1}
    with pytest.raises(PipelineError, match="unknown parameter 'nope'"):
        pipe.plan("t", "dev")
