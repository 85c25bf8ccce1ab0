"""Printing plans and results (stdout; one JSON object with --json)."""

from __future__ import annotations

from domain_pipe import ui
from domain_pipe.store.pipeline import NodeStatus, Outcome, PlannedNode


def print_status(
    target: str, profile: str, statuses: list[NodeStatus], json_out: bool, why: bool
) -> None:
    """One line per planned node: state, node, stage/key (and why it is stale)."""
    if json_out:
        ui.emit_json({"target": target, "profile": profile, "stages": [vars(s) for s in statuses]})
        return
    for s in statuses:
        reason = f"  ({s.why})" if why and s.why else ""
        print(f"{s.state:<8} {s.node:<24} {s.stage}/{s.key}{reason}")


def final_outputs(plan: list[PlannedNode], outcomes: list[Outcome]) -> list[tuple[str, str]]:
    """(node: output name, path) of the nodes no other node of the plan consumes: a target's
    figures and tables."""
    consumed = {up for planned in plan for up in planned.inputs.values()}
    return [
        (f"{o.node}: {name}", str(o.ref.file(name)))
        for o in outcomes
        if o.node not in consumed
        for name in o.ref.manifest.get("outputs", {})
    ]


def toy_claims(outcomes: list[Outcome]) -> list[str]:
    """Whether the paper's two toy claims held, from the toy-q-analysis metrics of a run."""
    lines = []
    for o in outcomes:
        if o.ref.stage != "toy-q-analysis":
            continue
        m = o.ref.manifest.get("metrics", {})
        domain, combo = m["domain"], m["combo"]
        held = "held" if m["domain_less_conservative"] else "did NOT hold"
        lines.append(
            f"claim 1, DOMAIN less conservative than COMBO on accurate in-distribution actions: "
            f"{held} (mean Q {domain['mean_q_accurate_in_distribution_mean']:.2f} vs "
            f"{combo['mean_q_accurate_in_distribution_mean']:.2f})"
        )
        inside, outside = m["model_data_error_inside_mean"], m["model_data_error_outside_mean"]
        held = "held" if inside < outside else "did NOT hold"
        lines.append(
            f"claim 2, model error lower inside the behaviour region: {held} "
            f"({inside:.3g} inside vs {outside:.3g} outside)"
        )
    return lines
