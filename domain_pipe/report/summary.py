"""The report's summary: one sentence per section that has something built, each with its
data, budget and seeds, computed from the numbers the section printed (``Section.numbers`` and
``extra``) and the artifacts it read; the sections with nothing built in one line.

``SUMMARIES`` maps a section's name (``paper_report.SECTIONS``) to its sentence; a section
without one gets "see below".
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping

from domain_pipe.report import paper_numbers as paper
from domain_pipe.report.figure_sections import budget_of
from domain_pipe.report.flattening import early_learning
from domain_pipe.report.mechanism_sections import VARIANTS
from domain_pipe.report.section import ReportContext, Section, policy_rows
from domain_pipe.report.table2_sections import rliable_caveat
from domain_pipe.report.tables import fmt


def _policies(ctx: ReportContext, target: str) -> list:
    return [r for r in ctx.found.get(target, {}).values() if r.stage == "train-policy"]


def _budget(ctx: ReportContext, target: str) -> str:
    """``profile cpu · 16000 steps · seeds 0,1,2`` of a target's train-policy runs."""
    return budget_of(_policies(ctx, target), ctx.profile).rpartition(" · ")[0]


def _interval(v: Mapping) -> str:
    return f"{v['difference']:+.1f} [{v['low']:+.1f}, {v['high']:+.1f}]"


def _alone(v: Mapping) -> str:
    """ " (above 0 alone, not under Holm)" where the family's verdict is inconclusive but the
    comparison's own interval excludes 0; else ""."""
    alone = v.get("verdict_alone", v["verdict"])
    if v["verdict"] != "inconclusive" or alone == "inconclusive":
        return ""
    return f" ({'above' if alone == 'holds' else 'below'} 0 alone, not under Holm)"


def table2(ctx: ReportContext, s: Section) -> str:
    runs = policy_rows(ctx.found.get("table2", {})).dropna(subset=["score"])
    datasets = [d for d in paper.DATASETS if d in set(runs.dataset)]
    ours = s.numbers["ours"]
    domain = ", ".join(f"{fmt(ours[d]['DOMAIN']['mean'])} on {d}" for d in datasets)
    verdicts = [
        (d, rival, v["verdict"]) for d, rs in s.extra["verdicts"].items() for rival, v in rs.items()
    ]
    alone = [
        f"{rival} on {d} {_alone(v).strip(' ()')}"
        for d, rs in s.extra["verdicts"].items()
        for rival, v in rs.items()
        if _alone(v)
    ]
    above = [f"{r} on {d}" for d, r, v in verdicts if v == "holds"]
    below = [f"{r} on {d}" for d, r, v in verdicts if v == "does not hold"]
    inconclusive = sum(v == "inconclusive" for _, _, v in verdicts)
    tested = (
        f"; of {len(verdicts)} comparisons with its rivals (Welch 95 % intervals, verdicts by "
        f"Holm over the section's {s.extra['family']} comparisons at a family-wise 5 %) DOMAIN "
        "is above in "
        f"{len(above)}{' (' + ', '.join(above) + ')' if above else ''}, below in "
        f"{len(below)}{' (' + ', '.join(below) + ')' if below else ''}, inconclusive in "
        f"{inconclusive}{' (' + ', '.join(alone) + ')' if alone else ''}"
        if verdicts
        else "; too few seeds to compare"
    )
    data = "/".join(s.extra["sources"])
    flat = s.extra.get("flattening") or {"datasets": {}}
    early = [flat["datasets"][d]["step"] for d in datasets if d in early_learning(flat)]
    head = f"early learning at {max(early)} steps (no flattening by §7.2's rule); " if early else ""
    return (
        f"{head}{len(datasets)} of the paper's {len(paper.DATASETS)} datasets ({data} data, "
        f"{_budget(ctx, 'table2')}): DOMAIN scores {domain}{tested}."
    )


def rliable(ctx: ReportContext, s: Section) -> str:
    iqm = s.numbers["iqm"]
    methods = ", ".join(
        f"{m} {fmt(v['iqm'])} [{fmt(v['low'])}, {fmt(v['high'])}]" for m, v in iqm.items()
    )
    p = s.numbers.get("p_domain_over_combo")
    poi = (
        f"; P(DOMAIN > COMBO) {fmt(p['p'], 2)} [{fmt(p['low'], 2)}, {fmt(p['high'], 2)}]"
        if p
        else ""
    )
    caveat = rliable_caveat(s.extra["seeds"]).split(". ")[0]  # descriptive: no verdict word
    return (
        f"IQM over {len(s.extra['tasks'])} dataset(s) ({_budget(ctx, 'table2')}), 95 % "
        f"bootstrap intervals ({caveat[0].lower()}{caveat[1:]}): {methods}{poi}."
    )


def _readings(target: str) -> Callable[[ReportContext, Section], str]:
    def sentence(ctx: ReportContext, s: Section) -> str:
        built = {r: c for r, c in s.numbers.items() if c["seeds"]}
        compared = {r: c["beside_batch"] for r, c in built.items() if c.get("beside_batch")}
        absent = [r for r, c in s.numbers.items() if not c["seeds"]]
        where = f"on {', '.join(s.extra['datasets'])} ({_budget(ctx, target)})"
        if not compared:
            return f"{where}: only {', '.join(built)} built, no reading compared with batch yet" + (
                f" ({', '.join(absent)} not built)." if absent else "."
            )
        parts = ", ".join(f"{r} {_interval(v)}{_alone(v)}" for r, v in compared.items())
        decision = f"the dataset picks {s.extra['pick']['text']} (§6.4e's rule)"
        if "default" in s.extra:
            decision += f"; the default: {s.extra['default']['text']}"
        rest = f"; {', '.join(absent)} not built" if absent else ""
        rule = f"Welch 95 % intervals, verdicts by Holm over the {len(compared)}"
        return f"{where}: score minus batch ({rule}) {parts}; {decision}{rest}."

    return sentence


def _sweep(key: str) -> Callable[[ReportContext, Section], str]:
    def sentence(ctx: ReportContext, s: Section) -> str:
        cells = [
            value
            for group, by_dataset in s.numbers.items()
            if group.startswith("ours")
            for row in by_dataset.values()
            for value in row.values()
        ]
        ran = sum(v is not None for v in cells)
        return f"{ran} of its {len(cells)} cells of ours have runs ({key}; each: ours / paper's)."

    return sentence


def cost(ctx: ReportContext, s: Section) -> str:
    r = s.numbers["ratio_domain_combo"]
    ratio = (
        f"DOMAIN / COMBO wall time {fmt(r['ours'], 2)} over {', '.join(r['ours_envs'])}, "
        f"the paper's {fmt(r['paper_printed'], 2)}"
        if r["ours"] is not None
        else "no env has runs of both DOMAIN and COMBO yet"
    )
    build = s.extra.get("evidence_build")
    evidence = (
        f"; the evidence build {fmt(build['total_h'], 2)} core-hours against its "
        f"{build['budget_h']:g}"
        + (f" ({build['missing']} artifacts not built, not counted)" if build["missing"] else "")
        if build
        else ""
    )
    return f"{ratio} ({_budget(ctx, 'cost')}){evidence}."


def fig4(ctx: ReportContext, s: Section) -> str:
    datasets = list(s.extra["mean"])
    return f"model error over H for {len(datasets)} dataset(s): {', '.join(datasets)}."


def fig6(ctx: ReportContext, s: Section) -> str:
    n = s.numbers
    if "domain" not in n:
        return f"{len(s.extra['files'])} of its 4 panels built, no claims measured yet."
    seeds = "/".join(str(v) for v in sorted(set(s.extra["seeds"].values()))) or "?"
    held = "holds" if n["domain_less_conservative"] else "does not hold"
    inside = "holds" if n["model_error_inside"] < n["model_error_outside"] else "does not hold"
    return (
        f"{seeds} seeds a method (means, no interval): DOMAIN's Q on accurate actions above "
        f"COMBO's ({fmt(n['domain']['q_accurate_mean'], 2)} vs "
        f"{fmt(n['combo']['q_accurate_mean'], 2)}): {held}; the model more accurate inside the "
        f"behaviour region: {inside}."
    )


ABLATION_CLAIMS = {  # a claim of toy-ablation's claims.json, in a few words
    "q_accurate": "less conservative than COMBO on accurate actions",
    "selective": "more selective than COMBO",
    "argmax_a": "argmax inside the behaviour region",
}


def toy_ablation(ctx: ReportContext, s: Section) -> str:
    claims = json.loads((ctx.out / "ablation" / "claims.json").read_text())
    variants = claims.get("variants") or {}
    counts: dict[str, list[str]] = {}
    for variant in variants.values():
        for name, claim in variant.items():
            if isinstance(claim, dict) and "verdict" in claim:
                counts.setdefault(name, []).append(claim["verdict"])
    if not variants:
        return "its table below (its claims.json records no variant)."
    seeds = "/".join(str(v) for v in sorted(set(s.extra["seeds"].values()))) or "?"
    parts = "; ".join(
        f"{ABLATION_CLAIMS.get(name, name)} holds for {v.count('holds')} of {len(v)}"
        for name, v in counts.items()
    )
    model = (claims.get("model") or {}).get("verdict")
    return (
        f"{len(variants)} variants × {seeds} seeds on the toy MDP, each against its baseline "
        f"(Welch 95 %): {parts}" + (f"; the model more accurate inside: {model}." if model else ".")
    )


def fig7(ctx: ReportContext, s: Section) -> str:
    ran = s.extra["datasets"]
    return (
        f"learning curves of {len(ran)} of the {len(paper.DATASETS)} datasets "
        f"({', '.join(ran)}; {_budget(ctx, 'fig7')})."
    )


def mechanism(ctx: ReportContext, s: Section) -> str:
    oracle = s.numbers["oracle"]
    primary = next(
        (c for c in oracle["comparisons"] if (c["a"], c["b"]) == ("oracle", "ω uniform")), None
    )
    said = (
        f"oracle − ω uniform {_interval(primary)} on halfcheetah-medium-replay "
        f"({primary['seeds'][0]} and {primary['seeds'][1]} seeds, {_budget(ctx, 'mechanism')}; "
        f"{primary['verdict']}, Holm over {oracle['family']}); "
        if primary
        else ""
    )
    measured = [
        f"{v.short}: {VARIANT_WORDS[out['decision']]}"
        for v in VARIANTS
        if (out := s.numbers.get(v.numbers_key)) and out["decision"] in VARIANT_WORDS
    ]
    then = (
        f"; rule 1's settings measured with DOMAIN (§6.4c's rule): {'; '.join(measured)}"
        if measured
        else ""
    )
    return f"{said}conclusion: {s.numbers['conclusion']['text']}{then}."


VARIANT_WORDS = {  # variant_decision's decisions, as the summary says them
    "adopt": "the new default (ℓ sees the error in the runs, not worse)",
    "keep: sees": "not adopted (ℓ sees the error in the runs; not shown not worse)",
    "keep: blind": "not adopted (ℓ does not see the error in the runs)",
}

LABELS = {  # a section's name in the summary (its heading is below)
    "table2": "Table 2",
    "rliable": "Aggregates (rliable)",
    "readings-halfcheetah": "Penalty readings, halfcheetah",
    "mechanism": "Does ℓ see the model's error?",
    "readings": "Penalty readings, hopper",
    "table5": "Table 5",
    "table44": "Table 44",
    "cost": "Cost",
    "fig4": "Fig. 4",
    "fig6": "Fig. 6, the toy MDP",
    "toy-ablation": "The toy claims tested",
    "fig7": "Fig. 7",
    "fig8": "Fig. 8",
}

SUMMARIES: dict[str, Callable[[ReportContext, Section], str]] = {
    "table2": table2,
    "rliable": rliable,
    "readings-halfcheetah": _readings("readings-halfcheetah"),
    "mechanism": mechanism,
    "readings": _readings("readings-hopper"),
    "table5": _sweep("λ × H"),
    "table44": _sweep("λ at H, H at λ"),
    "cost": cost,
    "fig4": fig4,
    "fig6": fig6,
    "toy-ablation": toy_ablation,
    "fig7": fig7,
}


def summary_lines(ctx: ReportContext, sections: Mapping[str, Section]) -> list[str]:
    """The summary's bullets: one per built section (its title, then its sentence), then one
    naming the sections with nothing built."""
    lines = []
    for name, section in sections.items():
        if not section.built:
            continue
        make = SUMMARIES.get(name)
        label = LABELS.get(name, section.title)
        lines.append(f"- **{label}**: {make(ctx, section) if make else 'see below.'}")
    empty = [LABELS.get(n, s.title) for n, s in sections.items() if not s.built]
    if empty:
        lines.append(
            f"- Not built here: {'; '.join(empty)} (the commands: "
            "[Not built here](#not-built-here))."
        )
    return lines
