"""The cost a plan prints before it builds (orchestration/cost_estimate.py; issue 44 item 1):
like runs are the same stage, node family and params but the seed; this CPU's walls first;
nothing like is unknown, not guessed; cached nodes cost nothing."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from domain_pipe.orchestration import cost_estimate

HERE, OTHER = "AMD EPYC (family 26 model 2, AVX-512 bf16)", "AMD EPYC (family 25 model 1, AVX2)"
PARAMS = {"seed": 0, "precision": "bf16", "method": {"algo": "domain", "total_steps": 16000}}


def _planned(node: str, seed: int, **changed) -> SimpleNamespace:
    params = PARAMS | {"seed": seed} | changed
    return SimpleNamespace(node=node, stage=SimpleNamespace(name="train-policy"),
                           material={"params": params})  # fmt: skip


def _record(node: str, seed: int, wall: float, cpu: str = HERE, **changed) -> SimpleNamespace:
    manifest = {"node": node, "params": PARAMS | {"seed": seed} | changed,
                "timing": {"wall_s": wall}, "provenance": {"cpu": cpu}}  # fmt: skip
    return SimpleNamespace(stage="train-policy", key=f"k{node}{seed}{wall}", manifest=manifest)


def _state(state: str) -> SimpleNamespace:
    return SimpleNamespace(state=state)


def test_like_runs_are_the_same_family_and_params_but_the_seed() -> None:
    records = [
        _record("t2-domain-hopper-medium-replay-s0", 0, 600.0),
        _record("t2-domain-hopper-medium-replay-s1", 1, 700.0),
        _record("t2-domain-hopper-medium-replay-s2", 2, 2000.0),  # median of 3: 700
        _record("t2-domain-hopper-medium-replay-s0", 0, 9000.0, precision="fp32"),  # not like
        _record("t2-domain-halfcheetah-medium-replay-s0", 0, 9000.0),  # another family
    ]
    plan = [
        _planned("t2-domain-hopper-medium-replay-s3", 3),
        _planned("t2-domain-hopper-medium-replay-s4", 4),
        _planned("t2-domain-hopper-medium-replay-s0", 0),  # cached: costs nothing
        _planned("t2-mopo-hopper-medium-replay-s0", 0),  # nothing like it built
    ]
    states = [_state("missing"), _state("partial"), _state("cached"), _state("missing")]
    out = cost_estimate.estimate(plan, states, records, here=HERE)
    assert (out.to_build, out.measured, out.core_s) == (3, 2, pytest.approx(1400.0))
    assert out.unknown == ["t2-mopo-hopper-medium-replay-s0"] and out.cpus == {HERE: 2}
    line = out.line(2, HERE)
    assert "3 node(s) to build, about 0.39 core-hours for the 2 with like runs" in line
    assert "(this CPU)" in line and "at --jobs 2 at least 0.19 h wall" in line
    assert "1 with no like run, not counted (t2-mopo-hopper-medium-replay-s0" in line


def test_this_cpus_walls_come_first_and_another_cpus_are_named() -> None:
    plan = [_planned("toy-domain-s1", 1)]
    slow = [_record("toy-domain-s0", 0, 100.0, OTHER)]
    out = cost_estimate.estimate(plan, [_state("missing")], slow, here=HERE)
    assert out.core_s == pytest.approx(100.0) and "(not this CPU)" in out.line(1, HERE)
    both = slow + [_record("toy-domain-s2", 2, 10.0)]
    out = cost_estimate.estimate(plan, [_state("missing")], both, here=HERE)
    assert out.core_s == pytest.approx(10.0) and out.cpus == {HERE: 1}
    assert cost_estimate.estimate([], [], both).line(2, HERE) == "cost estimate: nothing to build"


def test_repro_dry_run_prints_the_estimate_from_the_committed_bundles(run_cli, tmp_path) -> None:
    """On an empty store the toy's nodes are estimated from reports/runs/toy's walls."""
    res = run_cli("repro", "toy", "--dry-run", "--store", str(tmp_path / "s"), "--jobs", "2")
    assert res.returncode == 0, res.stderr
    line = res.stdout.strip().splitlines()[-1]
    assert line.startswith("cost estimate: 19 node(s) to build, about ") and "--jobs 2" in line
    res = run_cli("repro", "toy", "--dry-run", "--json", "--store", str(tmp_path / "s"))
    import json

    estimate = json.loads(res.stdout)["estimate"]
    assert estimate["to_build"] == 19 and estimate["measured"] + len(estimate["unknown"]) == 19


def test_a_new_step_count_is_scaled_from_like_runs_at_another() -> None:
    """No run at 40k steps: the 16k runs' walls × 40/16, said as scaled; exact runs first."""
    at_16k = PARAMS["method"]
    records = [_record("t2-mopo-hopper-medium-replay-s0", 0, 100.0)]
    plan = [_planned("t2-mopo-hopper-medium-replay-s1", 1, method=at_16k | {"total_steps": 40000})]
    out = cost_estimate.estimate(plan, [_state("missing")], records, here=HERE)
    assert out.core_s == pytest.approx(250.0) and (out.measured, out.scaled) == (1, 1)
    assert "1 scaled by steps from like runs at another step count" in out.line(1, HERE)
    other = [_planned("t2-mopo-hopper-medium-replay-s1", 1, method=at_16k | {"lr": 1.0})]
    assert cost_estimate.estimate(other, [_state("missing")], records, here=HERE).unknown
