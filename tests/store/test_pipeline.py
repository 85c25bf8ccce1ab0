"""The DAG runner (docs/design.md §3): what reruns after a change, status --why, stages.yaml checks.

Most tests use a throw-away two-stage pipeline ``na -> nb`` (see conftest.MiniPipeline) whose
modules live in a temp package, so editing their code never touches the real package. Each
step builds a new Pipeline after forgetting the imported modules, as a new process would.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from domain_pipe.core.project import PROJECT
from domain_pipe.store.pipeline import (
    Pipeline,
    PipelineError,
    Project,
    first_difference,
    load_pipeline,
)
from domain_pipe.store.store import Store


@pytest.fixture
def store(tmp_path) -> Store:
    return Store(tmp_path / "S")


def pipeline(mini, store: Store) -> Pipeline:
    mini.pkg.purge()
    return Pipeline(load_pipeline(mini.yaml), store, Project(package=mini.pkg.name))


def repro(mini, store: Store, target: str = "t", profile: str = "dev", overrides=None, seed=None):
    """Run a target; return ({node: cached}, stages that executed, {node: outcome})."""
    p = pipeline(mini, store)
    outcomes = p.run(p.plan(target, profile, overrides, seed), profile)
    return {o.node: o.cached for o in outcomes}, mini.take_calls(), {o.node: o for o in outcomes}


def why(mini, store: Store, target: str = "t", overrides=None) -> dict[str, tuple[str, str]]:
    p = pipeline(mini, store)
    return {s.node: (s.state, s.why) for s in p.status(p.plan(target, "dev", overrides), "dev")}


def value(outcome) -> int:
    ref = outcome.ref
    return json.loads(ref.file(next(iter(ref.manifest["outputs"]))).read_text())["value"]


# --------------------------------------------------------------------------- reruns


def test_second_run_is_a_pure_cache_hit(mini, store) -> None:
    cached, ran, out = repro(mini, store)
    assert cached == {"na": False, "nb": False} and ran == ["a", "b"]
    assert value(out["na"]) == 6 and value(out["nb"]) == 7
    cached, ran, out2 = repro(mini, store)
    assert cached == {"na": True, "nb": True} and ran == []
    assert {n: o.ref.key for n, o in out2.items()} == {n: o.ref.key for n, o in out.items()}


def test_param_change_reruns_exactly_the_downstream_stages(mini, store) -> None:
    repro(mini, store)
    cached, ran, out = repro(mini, store, overrides={"nb": {"k": "10"}})
    assert cached == {"na": True, "nb": False} and ran == ["b"] and value(out["nb"]) == 16
    cached, ran, out = repro(mini, store, overrides={"na": {"n": "4"}})
    assert cached == {"na": False, "nb": False} and ran == ["a", "b"] and value(out["nb"]) == 9
    cached, ran, _ = repro(mini, store)  # back to the defaults: all still cached
    assert ran == [] and all(cached.values())


def test_profile_and_seed_enter_the_key(mini, store) -> None:
    repro(mini, store)
    cached, ran, out = repro(mini, store, profile="big")  # stages.yaml: big sets n: 5
    assert ran == ["a", "b"] and value(out["na"]) == 10
    cached, ran, out = repro(mini, store, seed=7)  # only stage a has a seed parameter
    assert ran == ["a", "b"] and out["na"].ref.manifest["params"]["seed"] == 7
    assert "seed" not in out["nb"].ref.manifest["params"]


def test_comment_docstring_and_formatting_edits_do_not_rerun(mini, store) -> None:
    _, _, before = repro(mini, store)
    mini.pkg.edit(
        "stage_a.py", '"""Stage a: n -> helper.scale(n)."""', '"""Stage a, reworded docstring."""'
    )
    mini.pkg.edit(
        "stage_a.py",
        "    value = helper.scale(ctx.params.n)",
        "    # a new comment\n    value = helper.scale(\n        ctx.params.n,\n    )",
    )
    mini.pkg.edit(
        "stage_b.py",
        "def run(ctx: RunContext) -> StageResult:",
        'def run(ctx: RunContext) -> StageResult:\n    """A docstring added later."""',
    )
    mini.pkg.edit("helper.py", "    return x * 2", "    return x*2  # same code")
    cached, ran, after = repro(mini, store)
    assert ran == [] and cached == {"na": True, "nb": True}
    assert {n: o.ref.key for n, o in after.items()} == {n: o.ref.key for n, o in before.items()}


def test_code_edit_reruns_the_stage_and_its_downstream(mini, store) -> None:
    repro(mini, store)
    mini.pkg.edit("stage_b.py", '["value"] + ctx.params.k', '["value"] + 2 * ctx.params.k')
    cached, ran, out = repro(mini, store)
    assert cached == {"na": True, "nb": False} and ran == ["b"] and value(out["nb"]) == 8
    mini.pkg.edit("stage_a.py", "helper.scale(ctx.params.n)", "helper.scale(ctx.params.n) + 1")
    cached, ran, out = repro(mini, store)
    assert cached == {"na": False, "nb": False} and ran == ["a", "b"]
    assert value(out["na"]) == 7 and value(out["nb"]) == 9  # the new code is what ran


def test_edit_of_an_imported_helper_reruns_the_stage(mini, store) -> None:
    repro(mini, store)
    mini.pkg.edit("helper.py", "x * 2", "x * 3")
    cached, ran, out = repro(mini, store)
    assert cached == {"na": False, "nb": False} and ran == ["a", "b"] and value(out["na"]) == 9
    code = out["na"].ref.manifest["material"]["code"]
    assert sorted(code) == [mini.module("helper"), mini.module("stage_a")]


# --------------------------------------------------------------------------- status --why


def test_status_missing_then_cached(mini, store) -> None:
    assert why(mini, store) == {
        "na": ("missing", "never built in this store"),
        "nb": ("missing", "never built in this store"),
    }
    repro(mini, store)
    assert why(mini, store) == {"na": ("cached", ""), "nb": ("cached", "")}
    assert mini.take_calls() == []  # status runs nothing


def test_status_why_names_the_param(mini, store) -> None:
    repro(mini, store)
    assert why(mini, store, overrides={"nb": {"k": "5"}}) == {
        "na": ("cached", ""),
        "nb": ("stale", "params.k: 1 -> 5"),
    }


def test_status_why_names_changed_code_and_stale_upstream(mini, store) -> None:
    _, _, out = repro(mini, store)
    old_a = out["na"].ref.key
    mini.pkg.edit("helper.py", "x * 2", "x - 2")
    status = why(mini, store)
    assert status["na"] == ("stale", f"code.{mini.module('helper')}: code changed")
    state, reason = status["nb"]
    assert state == "stale"
    assert reason.startswith(f"inputs.a: '{old_a}' -> '") and reason.endswith(
        "(upstream na is stale)"
    )
    mini.pkg.edit("stage_b.py", "+ ctx.params.k", "- ctx.params.k")
    repro(mini, store)  # rebuild everything with the new code...
    mini.pkg.edit("stage_b.py", "- ctx.params.k", "* ctx.params.k")
    assert why(mini, store) == {  # ...then change b alone
        "na": ("cached", ""),
        "nb": ("stale", f"code.{mini.module('stage_b')}: code changed"),
    }


def test_a_command_node_is_compared_with_nothing_and_an_interrupted_one_is_partial(
    mini, store
) -> None:
    """A stage command's node (named after the stage) is no later version of another run of
    that command: never built, not stale. An interrupted build of the very key is partial,
    with how far it got (the stage's progress note in its scratch)."""
    from domain_pipe.store.store import PROGRESS_FILE

    p = pipeline(mini, store)
    p.run([p.plan_stage("a", "dev", {"n": 3})], "dev", user="make-a")
    other = p.plan_stage("a", "dev", {"n": 4})
    states = [(s.state, s.why) for s in p.status([other], "dev")]
    assert states == [("missing", "never built in this store")]
    scratch = store.scratch_dir("a", other.key) / "run"
    scratch.mkdir(parents=True)
    (scratch / PROGRESS_FILE).write_text(json.dumps({"done": 200, "total": 600, "unit": "step"}))
    states = [(s.state, s.why) for s in p.status([other], "dev")]
    assert states == [("partial", "step 200 of 600, will resume")]


def test_first_difference_order_and_messages() -> None:
    old = {
        "scheme": 1,
        "stage": "s",
        "params": {"a": 1, "b": 2},
        "inputs": {"x": "k1"},
        "code": {"m.one": "d1", "m.two": "d2"},
        "versions": {"torch": "2"},
    }
    assert first_difference(old, old).startswith("no difference")
    assert (
        first_difference(old, {**old, "params": {"a": 1, "b": 3}, "inputs": {"x": "k2"}})
        == "params.b: 2 -> 3"
    )
    assert (
        first_difference(old, {**old, "code": {"m.one": "d1", "m.two": "zz"}})
        == "code.m.two: code changed"
    )
    assert first_difference(old, {**old, "code": {"m.one": "d1"}}) == "code.m.two: module removed"
    assert (
        first_difference(old, {**old, "versions": {"torch": "3"}}) == "versions.torch: '2' -> '3'"
    )


# --------------------------------------------------------------------------- stages.yaml


def test_plan_errors_are_pipeline_errors(mini, store) -> None:
    p = pipeline(mini, store)
    with pytest.raises(PipelineError, match="unknown target 'nope'"):
        p.plan("nope", "dev")
    with pytest.raises(PipelineError, match="unknown profile 'nope'"):
        p.plan("t", "nope")
    with pytest.raises(PipelineError, match="unknown node 'zz'"):
        p.plan("t", "dev", {"zz": {"k": 1}})
    with pytest.raises(PipelineError, match="unknown parameter 'q'"):
        p.plan("t", "dev", {"nb": {"q": 1}})
    with pytest.raises(PipelineError, match="nb.k: expected int"):
        p.plan("t", "dev", {"nb": {"k": "abc"}})


@pytest.mark.parametrize(
    "yaml_text, message",
    [
        ("stages: {s: {}}", "has no module"),
        ("stages: {s: {module: m}}\nnodes: {n: {stage: other}}", "unknown stage 'other'"),
        (
            "stages: {s: {module: m}}\nnodes: {n: {stage: s, inputs: {x: ghost}}}",
            "unknown node 'ghost'",
        ),
        (
            "stages: {s: {module: m}}\nnodes: {n: {stage: s}}\ntargets: {t: [ghost]}",
            "unknown node 'ghost'",
        ),
        ("profiles: {p: x}\nstages: {s: {module: m, params: {q: {}}}}", "unknown profile 'q'"),
        (
            "stages: {s: {module: m}}\nnodes:\n  a: {stage: s, inputs: {x: b}}\n"
            "  b: {stage: s, inputs: {x: a}}"
            "\ntargets: {t: [a]}",
            "cycle",
        ),
        ("stages: [unclosed", "not valid YAML"),
        (
            "stages: {s: {module: m}}\nnodes: {n: {stage: s, inputs: {'x_*': 'ghost-*'}}}",
            "matches no node",
        ),
        (
            "stages: {s: {module: m}}\nnodes: {n: {stage: s, inputs: {'x_*': 'a-*-*'}}}",
            "needs one \\* on each side",
        ),
    ],
)
def test_load_pipeline_rejects_bad_files(tmp_path: Path, yaml_text: str, message: str) -> None:
    path = tmp_path / "stages.yaml"
    path.write_text(yaml_text)
    with pytest.raises(PipelineError, match=message):
        load_pipeline(path)


def test_input_patterns_wire_one_input_per_matching_node(tmp_path: Path) -> None:
    path = tmp_path / "stages.yaml"
    path.write_text(
        "stages: {s: {module: m}}\n"
        "nodes:\n"
        "  run-{v}-s{seed}: {foreach: {v: [a, b], seed: [0, 1]}, stage: s}\n"
        "  other: {stage: s}\n"
        "  all: {stage: s, inputs: {base: other, 'r_*': 'run-*'}}\n"
    )
    inputs = load_pipeline(path).nodes["all"].inputs
    assert inputs == {
        "base": "other",
        "r_a-s0": "run-a-s0",
        "r_a-s1": "run-a-s1",
        "r_b-s0": "run-b-s0",
        "r_b-s1": "run-b-s1",
    }


def test_a_list_of_patterns_wires_every_match_named_after_its_node(tmp_path: Path) -> None:
    path = tmp_path / "stages.yaml"
    path.write_text(
        "stages: {s: {module: m}}\n"
        "nodes:\n"
        "  run-{v}-s{seed}: {foreach: {v: [a, b], seed: [0, 1, 2]}, stage: s}\n"
        "  some: {stage: s, inputs: {'r_*': ['run-*-s0', 'run-a-*']}}\n"
    )
    inputs = load_pipeline(path).nodes["some"].inputs
    names = ["run-a-s0", "run-b-s0", "run-a-s1", "run-a-s2"]
    assert inputs == {f"r_{n}": n for n in names}


def test_a_list_member_without_a_star_names_one_node(tmp_path: Path) -> None:
    path = tmp_path / "stages.yaml"
    text = (
        "stages: {s: {module: m}}\n"
        "nodes:\n"
        "  run-{v}-s{seed}: {foreach: {v: [a, b], seed: [0, 1]}, stage: s}\n"
        "  some: {stage: s, inputs: {'r_*': ['run-a-*', %s]}}\n"
    )
    path.write_text(text % "run-b-s1")
    inputs = load_pipeline(path).nodes["some"].inputs
    assert inputs == {f"r_{n}": n for n in ["run-a-s0", "run-a-s1", "run-b-s1"]}
    path.write_text(text % "run-c-s0")
    with pytest.raises(PipelineError, match="'run-c-s0' is no node"):
        load_pipeline(path)


def test_a_target_may_name_other_members_per_profile(tmp_path: Path) -> None:
    path = tmp_path / "stages.yaml"
    path.write_text(
        "profiles: {big: b, small: s, mid: m}\n"
        "stages: {s: {module: m}}\n"
        "nodes: {full: {stage: s}, tiny: {stage: s}}\n"
        "targets:\n"
        "  t: {small: [tiny], default: [full]}\n"
        "  u: [t]\n"
    )
    spec = load_pipeline(path)
    assert spec.order("t", "small") == ["tiny"]
    assert spec.order("t", "big") == spec.order("u", "mid") == ["full"]
    assert spec.order("u", "small") == ["tiny"]
    path.write_text(path.read_text().replace("small: [tiny]", "nope: [tiny]"))
    with pytest.raises(PipelineError, match="targets.t: unknown profile 'nope'"):
        load_pipeline(path)


def test_real_pipeline_keys(repo_root, store) -> None:
    p = Pipeline(load_pipeline(repo_root / "stages.yaml"), store, PROJECT)
    assert [n.node for n in p.plan("toy", "cpu")] == [
        "toy-dataset",
        "toy-fig6a",
        "toy-model",
        "toy-fig6b",
        *(f"toy-{algo}-s{seed}" for algo in ("domain", "combo") for seed in range(3)),
        "toy-fig6cd",
        # the first claim's node: DOMAIN's default (seeds 0-2 the runs above) vs ω uniform
        "toy-abl-domain-batch-kl-s3",
        "toy-abl-domain-batch-kl-s4",
        *(f"toy-abl-uniform-state-s{seed}" for seed in range(5)),
        "toy-omega",
    ]
    plan = p.plan("toy-fig6a", "cpu")
    assert [n.node for n in plan] == ["toy-dataset", "toy-fig6a"]
    assert plan[1].material["inputs"] == {"dataset": plan[0].key}
    # a stage command with no extra values shares the graph node's key (and so its cache)
    assert p.plan_stage("make-dataset-toy", "cpu", {}).key == plan[0].key
    assert p.plan_stage("make-dataset-toy", "cpu", {"transitions": 300}).key != plan[0].key
    bins = p.plan("toy-fig6a", "cpu", {"toy-fig6a": {"bins": "20"}})
    assert bins[0].key == plan[0].key and bins[1].key != plan[1].key
    data = p.plan("toy-fig6a", "cpu", {"toy-dataset": {"transitions": "500"}})
    assert data[0].key != plan[0].key and data[1].key != plan[1].key
    assert p.plan("toy-fig6a", "cpu") == plan  # deterministic
    assert {n.key for n in plan} <= p.reachable_keys()
