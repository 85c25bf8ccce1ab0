"""Printing plans and results (stdout; one JSON object with --json)."""

from __future__ import annotations

import re

from domain_pipe.cli import ui
from domain_pipe.store.pipeline import NodeStatus, Outcome, PlannedNode


def print_status(
    target: str,
    profile: str,
    statuses: list[NodeStatus],
    json_out: bool,
    why: bool,
    plan: list[PlannedNode] = (),
    extra: dict | None = None,
) -> None:
    """One line per planned node: state, node, stage/key (and why it is stale); then a line
    per param the host chose for nodes of ``plan`` left at ``auto`` (``precision bf16 (auto:
    this CPU has avx512_bf16), 30 node(s)``), none when nothing was at auto. ``--json``: the
    same as ``chosen`` ({field: "bf16 (auto: ...)"}, empty when nothing was), and ``extra``'s
    fields (repro --dry-run's cost ``estimate``)."""
    chosen = host_choices(plan)
    if json_out:
        ui.emit_json(
            {
                "target": target,
                "profile": profile,
                "stages": [vars(s) for s in statuses],
                "chosen": {name: text for name, (text, _) in chosen.items()},
                **(extra or {}),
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


# The toy ablation's variant of DOMAIN's default reading (ω from the discriminators, kl over the
# batch's pairs, Eq. 9): the node name between toy-abl- (or run_) and -s<seed> (stages.yaml)
DEFAULT_VARIANT = "domain-batch-kl"
NOT_BUILT = (
    "claim 1, ω alone: NOT BUILT in this run (DOMAIN against ω uniform on the same engine, "
    "5 seeds a side: run `domain-pipe repro toy`, which builds node toy-omega, or "
    "`domain-pipe repro toy-ablation`)"
)


def toy_claims(outcomes: list[Outcome]) -> list[str]:
    """The paper's toy claims as a run measured them. With toy-q-analysis (the ``toy``
    target): first what ω alone does, DOMAIN's default against ω uniform on the same engine (a
    toy-ablation artifact's claim: 5 seeds a side, Welch's interval; ``NOT_BUILT`` where the run
    has none), then DOMAIN against COMBO as published and the model-error claim (toy-q-analysis:
    3 seeds, means only). Then each toy-ablation artifact's lines (a model line, one per
    variant), but for one whose only comparison is the first line's (node toy-omega)."""
    analyses = [o for o in outcomes if o.ref.stage == "toy-q-analysis"]
    ablations = [o for o in outcomes if o.ref.stage == "toy-ablation"]
    lines = []
    if analyses:
        lines.append(_omega_claim(ablations))
        lines += _q_analysis_claims(analyses[0].ref.manifest.get("metrics", {}))
    for o in ablations:
        variants = o.ref.manifest.get("metrics", {}).get("variants", {})
        if analyses and set(variants) <= {DEFAULT_VARIANT}:
            continue  # toy-omega: its one comparison is the first line
        lines += _ablation_claims(o.ref.manifest.get("metrics", {}))
    return lines


def _omega_claim(ablations: list[Outcome]) -> str:
    """DOMAIN's default against ω uniform at state (COMBO's penalty on DOMAIN's engine, the
    ablation's baseline): the two claims' differences, Welch intervals and verdicts, as the
    first toy-ablation artifact holding that comparison recorded them."""
    for o in ablations:
        found = o.ref.manifest.get("metrics", {}).get("variants", {}).get(DEFAULT_VARIANT)
        if found is None:
            continue
        seeds = _seeds(o.ref.manifest)
        n, m = seeds.get(DEFAULT_VARIANT, 0), seeds.get(found["baseline"], 0)
        counted = f"{n} seeds a side" if n == m else f"{n} and {m} seeds"
        less, more = (_verdict_text(found[k]) for k in ("q_accurate", "selective"))
        return (
            f"claim 1, ω alone ({counted}, Welch's t interval): DOMAIN (ω kl over the batch's "
            f"pairs, the default) against ω uniform at state (COMBO's penalty on DOMAIN's "
            f"engine, {found['baseline']}): less conservative on accurate actions {less}; "
            f"more selective {more}"
        )
    return NOT_BUILT


def _seeds(manifest: dict) -> dict[str, int]:
    """variant -> how many ``run_<variant>-s<seed>`` inputs a toy-ablation artifact read."""
    seeds: dict[str, int] = {}
    for name in manifest.get("inputs") or {}:
        match = re.fullmatch(r"run_(.+)-s\d+", name)
        if match:
            seeds[match[1]] = seeds.get(match[1], 0) + 1
    return seeds


def _verdict_text(found: dict) -> str:
    """``holds (+2.71, 95% [+1.37, +4.06])``: a toy-ablation claim's verdict, difference and
    interval (``ci95``: a percentile bootstrap, before issue 33)."""
    low, high = found.get("interval") or found["ci95"]
    level = f"{found['level']:.0%}" if "level" in found else "95%"
    return f"{found['verdict']} ({found['difference']:+.2f}, {level} [{low:+.2f}, {high:+.2f}])"


def _q_analysis_claims(m: dict) -> list[str]:
    domain, combo = m["domain"], m["combo"]
    higher = "higher" if m["domain_less_conservative"] else "NOT higher"
    inside, outside = m["model_data_error_inside_mean"], m["model_data_error_outside_mean"]
    n, k = len(domain["argmax_a"]), len(combo["argmax_a"])
    counted = f"{n} seeds a side" if n == k else f"{n} and {k} seeds"
    return [
        f"claim 1 against COMBO as published ({counted}, means only, no interval): DOMAIN's "
        f"mean Q on accurate in-distribution actions is {higher} than COMBO's "
        f"({domain['mean_q_accurate_in_distribution_mean']:.2f} vs "
        f"{combo['mean_q_accurate_in_distribution_mean']:.2f}); not ω alone: COMBO also "
        f"differs in the backup (deterministic; DOMAIN's has the entropy term) and in the "
        f"penalty's states (every row's, real and model; DOMAIN's the model rows') and "
        f"actions (10 π(·|s′) more); `repro toy-ablation` runs the steps between them",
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
        parts = [_verdict_text(found[k]) for k in ("q_accurate", "selective")]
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
