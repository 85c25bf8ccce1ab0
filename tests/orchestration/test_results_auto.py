"""A report or an export reads a node's record built where ``precision: auto`` chose otherwise
(issue 42): on a CPU without bf16 units the cpu profile plans fp32, the committed bundles hold
bf16 runs, and the report must still find them. Precedence: the plan's own key; then the same
node and params (other code); then the same node and params but the host-chosen ones."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from domain_pipe.core.graph_file import find_graph
from domain_pipe.core.project import PROJECT
from domain_pipe.orchestration.results import built_nodes, params_match
from domain_pipe.orchestration.workflows import report_inputs
from domain_pipe.store.pipeline import HostChoice, Pipeline, load_pipeline
from domain_pipe.store.store import ArtifactRef, Store

NODE = "t2-mopo-hopper-medium-replay-s0"


def _fixed(value: str):
    def choose(field: str) -> HostChoice | None:
        return (
            HostChoice(value, f"faked {value}", ("fp32", "bf16")) if field == "precision" else None
        )

    return choose


@pytest.fixture(scope="module")
def spec():
    return load_pipeline(find_graph(None))


def _pipeline(spec, tmp_path: Path, value: str) -> Pipeline:
    return Pipeline(spec, Store(tmp_path / f"store-{value}"), PROJECT, _fixed(value))


def _record(planned, key: str | None = None, finished: float = 1.0, **params) -> ArtifactRef:
    """A bundle's record of ``planned`` (its params, ``params`` changed), under ``key``; its
    inputs are the planned inputs' keys (``material``), as a build of that plan records them."""
    manifest = {
        "stage": planned.stage.name,
        "key": key or planned.key,
        "node": planned.node,
        "params": {**planned.material["params"], **params},
        "inputs": {name: {"key": k} for name, k in planned.material["inputs"].items()},
        "timing": {"finished": finished},
    }
    return ArtifactRef(planned.stage.name, manifest["key"], Path("/nowhere"), manifest)


def _missing(plan) -> list:
    return [SimpleNamespace(state="missing") for _ in plan]


def test_params_match_skips_only_the_host_chosen_fields(spec, tmp_path) -> None:
    planned = _pipeline(spec, tmp_path, "fp32").plan(NODE, "cpu")[-1]
    params = planned.material["params"]
    bf16 = _record(planned, "b" * 20, precision="bf16")
    assert not params_match(bf16, params)
    assert params_match(bf16, params, planned.chosen)
    reseeded = _record(planned, "c" * 20, precision="bf16", seed=7)
    assert not params_match(reseeded, params, planned.chosen)


def test_built_nodes_finds_a_bf16_record_for_a_plan_at_fp32(spec, tmp_path) -> None:
    """Planned on a CPU without bf16 units (auto -> fp32), the records made at bf16 are found."""
    at_bf16 = _pipeline(spec, tmp_path, "bf16").plan(NODE, "cpu")
    plan = _pipeline(spec, tmp_path, "fp32").plan(NODE, "cpu")
    assert plan[-1].params.precision == "fp32" and plan[-1].key != at_bf16[-1].key
    records = [_record(p) for p in at_bf16]  # every node of the chain, as a bf16 build made them
    found, unbuilt = built_nodes(plan, _missing(plan), records)
    assert unbuilt == 0 and [r.key for r in found] == [p.key for p in at_bf16]
    # a record with the plan's own params wins over the auto alternative, even an older one
    fp32 = _record(plan[-1], "f" * 20, finished=0.5)
    found, _ = built_nodes(plan, _missing(plan), [*records, fp32])
    assert found[-1].key == "f" * 20
    # a plan with nothing at auto takes no alternative
    forced = _pipeline(spec, tmp_path, "fp32").plan(NODE, "cpu", {NODE: {"precision": "fp32"}})
    found, unbuilt = built_nodes(forced, _missing(forced), records)
    assert unbuilt == 1 and forced[-1].key not in {r.key for r in found}


def test_the_report_reads_the_bf16_records_on_a_cpu_without_bf16_units(spec, tmp_path) -> None:
    bf16 = _pipeline(spec, tmp_path, "bf16")
    records = [_record(p) for p in bf16.plan("evidence", "cpu")]
    by_bf16, missing_bf16 = report_inputs(bf16, "cpu", records, use_store=False)
    fp32 = _pipeline(spec, tmp_path, "fp32")
    by_fp32, missing_fp32 = report_inputs(fp32, "cpu", records, use_store=False)
    assert {n: r.key for n, r in by_fp32.items()} == {n: r.key for n, r in by_bf16.items()}
    assert missing_fp32 == missing_bf16
    assert any(r.manifest["params"].get("precision") == "bf16" for r in by_fp32.values())


def test_a_record_made_by_other_code_is_found_through_its_inputs_whatever_its_node(
    spec, tmp_path
) -> None:
    """A build by other code (every key differs) is the plan's result: by node and params, and
    a stage command's run (node ``fit-model``) stands for the graph's model node where its
    stage, params and inputs agree; one whose input is another record is not taken."""
    plan = _pipeline(spec, tmp_path, "bf16").plan(NODE, "cpu")
    other = {p.node: f"{i:020d}" for i, p in enumerate(plan)}  # the old build's keys
    records = []
    for p in plan:
        ref = _record(p, other[p.node])
        ref.manifest["inputs"] = {n: {"key": other[up]} for n, up in p.inputs.items()}
        if p.stage.name == "fit-model":
            ref.manifest["node"] = "fit-model"  # built by `domain-pipe fit-model`
        records.append(ref)
    found, unbuilt = built_nodes(plan, _missing(plan), records)
    assert unbuilt == 0 and [r.key for r in found] == [other[p.node] for p in plan]
    # under another node name, a model made on another dataset is not the plan's model (a
    # record of the plan's own node name is taken by its params, as before: the run)
    model = next(r for r in records if r.stage == "fit-model")
    model.manifest["inputs"] = {n: {"key": "9" * 20} for n in model.manifest["inputs"]}
    found, unbuilt = built_nodes(plan, _missing(plan), records)
    assert unbuilt == 1 and "fit-model" not in {r.stage for r in found}


def test_a_record_built_before_a_field_existed_counts_it_at_its_default(spec, tmp_path) -> None:
    """A train-policy record without ``method.disc_layers`` (built before the field) is the plan
    of a node at the default (1), and not the plan of one that sets 2."""
    from domain_pipe.orchestration.results import field_defaults, find_record

    planned = _pipeline(spec, tmp_path, "bf16").plan(NODE, "cpu")[-1]
    method = {k: v for k, v in planned.material["params"]["method"].items() if k != "disc_layers"}
    old = _record(planned, "d" * 20, method=method)
    defaults = field_defaults(planned.stage.params_type)
    assert defaults["method"]["disc_layers"] == 1 and defaults["method"]["sac"]["tau"] == 0.005
    assert not params_match(old, planned.material["params"])
    assert params_match(old, planned.material["params"], defaults=defaults)
    assert find_record(planned, [old], {}) is old
    deeper = _pipeline(spec, tmp_path, "bf16").plan(NODE, "cpu", {NODE: {"method.disc_layers": 2}})
    assert find_record(deeper[-1], [old], {}) is None
