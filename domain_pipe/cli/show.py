"""Printing plans and results (stdout; one JSON object with --json)."""

from __future__ import annotations

from domain_pipe.cli import ui
from domain_pipe.store.pipeline import NodeStatus, Outcome, PlannedNode


def print_status(
    target: str,
    profile: str,
    statuses: list[NodeStatus],
    json_out: bool,
    why: bool,
    plan: list[PlannedNode] = (),
) -> None:
    """One line per planned node: state, node, stage/key (and why it is stale); then a line
    per param the host chose for nodes of ``plan`` left at ``auto`` (``precision bf16 (auto:
    this CPU has avx512_bf16), 30 node(s)``), none when nothing was at auto. ``--json``: the
    same as ``chosen`` ({field: "bf16 (auto: ...)"}, empty when nothing was)."""
    chosen = host_choices(plan)
    if json_out:
        ui.emit_json(
            {
                "target": target,
                "profile": profile,
                "stages": [vars(s) for s in statuses],
                "chosen": {name: text for name, (text, _) in chosen.items()},
            }
        )
        return
    for s in statuses:
        reason = f"  ({s.why})" if why and s.why else ""
        print(f"{s.state:<8} {s.node:<24} {s.stage}/{s.key}{reason}")
    for name, (text, count) in chosen.items():
        print(f"{name} {text}, {count} node(s)")


def host_choices(plan: list[PlannedNode]) -> dict[str, tuple[str, int]]:
    """field -> (what the host chose for it, ``bf16 (auto: ...)``; how many nodes of ``plan``
    took it), in field order."""
    found: dict[str, dict[str, int]] = {}
    for planned in plan:
        for name, choice in getattr(planned, "chosen", {}).items():
            texts = found.setdefault(name, {})
            texts[str(choice)] = texts.get(str(choice), 0) + 1
    return {name: ("; ".join(texts), sum(texts.values())) for name, texts in sorted(found.items())}


def precision_text(planned: PlannedNode) -> str:
    """A planned run's precision, with the host's reason where ``auto`` chose it."""
    choice = getattr(planned, "chosen", {}).get("precision")
    return str(choice) if choice is not None else str(planned.params.precision)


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
    """The paper's toy claims as a run measured them: toy-q-analysis (3 seeds, means only) and
    toy-ablation (5 seeds per variant, Welch t intervals, a verdict per claim)."""
    lines = []
    for o in outcomes:
        metrics = o.ref.manifest.get("metrics", {})
        if o.ref.stage == "toy-q-analysis":
            lines += _q_analysis_claims(metrics)
        elif o.ref.stage == "toy-ablation":
            lines += _ablation_claims(metrics)
    return lines


def _q_analysis_claims(m: dict) -> list[str]:
    domain, combo = m["domain"], m["combo"]
    higher = "higher" if m["domain_less_conservative"] else "NOT higher"
    inside, outside = m["model_data_error_inside_mean"], m["model_data_error_outside_mean"]
    return [
        f"claim 1 (means of {len(domain['argmax_a'])} seeds, no interval; `repro toy-ablation` "
        f"tests it): DOMAIN's mean Q on accurate in-distribution actions is {higher} than "
        f"COMBO's ({domain['mean_q_accurate_in_distribution_mean']:.2f} vs "
        f"{combo['mean_q_accurate_in_distribution_mean']:.2f})",
        f"claim 2, model error lower inside the behaviour region: "
        f"{'held' if inside < outside else 'did NOT hold'} ({inside:.3g} vs {outside:.3g})",
    ]


def _ablation_claims(m: dict) -> list[str]:
    model = m["model"]
    lines = [
        f"model more accurate inside the behaviour region: {model['verdict']} "
        f"({model['error_inside']:.3g} vs {model['error_outside']:.3g})"
    ]
    for variant, found in m["variants"].items():
        parts = []
        for k in ("q_accurate", "selective"):  # "ci95": a percentile bootstrap, before issue 33
            low, high = found[k].get("interval") or found[k]["ci95"]
            level = f"{found[k]['level']:.0%}" if "level" in found[k] else "95%"
            parts.append(
                f"{found[k]['verdict']} ({found[k]['difference']:+.2f}, {level} "
                f"[{low:+.2f}, {high:+.2f}])"
            )
        lines.append(
            f"{variant} vs {found['baseline']}: less conservative on accurate actions "
            f"{parts[0]}; more selective {parts[1]}; argmax inside {found['argmax_a']['verdict']}"
        )
    return lines


def headline(metrics: dict) -> float | None:
    """A cell's one number: its normalised score, else its return (train-policy's final
    ones, eval-robustness's means)."""
    for name in ("final_score", "final_return", "score_mean", "return_mean"):
        if metrics.get(name) is not None:
            return metrics[name]
    return None
