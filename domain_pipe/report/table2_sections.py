"""Table 2 (ours beside the paper's, the verdicts per dataset and against the behaviour
data) and its rliable aggregates.

Each section computes its numbers once (``Section.numbers``, the rounded values it prints) and
one ``Table`` from them, which ``tables.py`` prints as Markdown, LaTeX and JSON.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from domain_pipe.agents.model_based_config import ALGOS, METHOD_NAMES, METHODS, method_of
from domain_pipe.report import flattening
from domain_pipe.report import paper_numbers as paper
from domain_pipe.report.section import ReportContext, Section, artifact_list, policy_rows
from domain_pipe.report.stats import (
    difference_interval,
    family_verdicts,
    iqm_intervals,
    mean_interval,
    probability_of_improvement,
    verdict,
)
from domain_pipe.report.tables import MISSING, Table, fmt, rounded, to_markdown

OURS = [METHOD_NAMES[m] for m in METHODS]  # the "ours" columns, in METHODS order
# Table 2's two COMBO columns, each named for what it is (docs/design.md §5.3)
OURS_LABELS = {
    "COMBO": "COMBO, as published",
    "DOMAIN, ω uniform": "DOMAIN, ω uniform (COMBO's penalty on DOMAIN's engine)",
}


# -- Table 2 --------------------------------------------------------------------------------
def table2_section(ctx: ReportContext) -> Section:
    """Our scores per dataset and method beside the paper's Table 2, with both averages."""
    found = ctx.found.get("table2", {})
    runs = policy_rows(found)
    numbers = _table2_numbers(runs)
    recomputed = numbers["paper_recomputed_average"]
    differences = {
        m: {"printed": paper.TABLE2_PRINTED_AVERAGE[m], "recomputed": recomputed[m]}
        for m in paper.TABLE2_METHODS
        if round(recomputed[m], 1) != paper.TABLE2_PRINTED_AVERAGE[m]
    }
    sources = sorted(set(runs.source)) or [MISSING]
    budgets = sorted({int(s) for s in runs.steps.dropna()}) or [MISSING]
    refs = ctx.found.get("references", {})
    bc = bc_rows(refs)
    medium = medium_policies(ctx.found)
    numbers["references"] = reference_numbers(bc, medium)
    verdicts, beyond, against = table2_verdicts(runs, numbers["behaviour"], bc, medium)
    family = (
        sum(map(len, verdicts.values()))
        + sum(map(len, beyond.values()))
        + sum(len(v) for methods in against.values() for v in methods.values())
    )
    table = _table2_table(numbers, _provenance(runs))
    flat = flattening.measure(
        [
            {"dataset": r.dataset, "group": METHOD_NAMES.get(r.method, r.method), "seed": r.seed,
             "curve": flattening.read_curve(found[r.node])}
            for r in runs.itertuples()
        ]
    )  # fmt: skip
    md = [
        "Normalised scores: ours (mean ± std over seeds of the mean of each run's last 5 "
        "evaluations; never the best) beside the paper's published Table 2.",
        f"Our data: **{', '.join(sources)}**; budget: {', '.join(map(str, budgets))} gradient "
        f"steps per run; profile `{ctx.profile}`.",
        *([flattening.sentence(flat)] if flat["datasets"] else []),
        sizes_sentence(found.values(), ctx.found),
    ]
    if "generated" in sources:
        md.append(
            "**Generated data is not D4RL data**: our rows come from this project's own "
            "generated datasets and are not comparable with the paper's D4RL numbers."
        )
    compared = "; ".join(
        f"{m}: printed {v['printed']}, recomputed {v['recomputed']:.2f}"
        for m, v in differences.items()
    )
    md += [
        "",
        to_markdown(table),
        "",
        *(
            [
                "How the verdicts are read: DOMAIN against each rival and each method against "
                "its data's mean episode score"
                + (" and against the policy references (BC, the medium policy)" if against else "")
                + " are the section's comparisons, "
                + ("every list" if against else "both lists")
                + f" together; {family_sentence(family)}. A comparison whose own interval excludes "
                "0 but whose p-value misses its Holm bound is inconclusive, and says so "
                "(`verdict_alone` in results.json is its reading alone).",
                "",
            ]
            if family
            else []
        ),
        *(
            [
                "What the runs support, per dataset (DOMAIN's mean minus each rival's, with "
                'Welch\'s 95 % t interval over seeds; "inconclusive" where it covers 0 or '
                "Holm's rule does not clear it):",
                "",
                *verdict_sentences(verdicts, numbers["behaviour"]),
                "",
            ]
            if verdicts
            else []
        ),
        *(
            [
                "Against the data's mean episode score (each method's mean minus the mean "
                "normalised score over every episode in its dataset's file, one-sample 95 % t "
                "interval over seeds, whose level holds for roughly symmetric seed scores and "
                "not for strongly skewed ones, docs/design.md §6.4f):",
                "",
                *behaviour_sentences(beyond, numbers["behaviour"]),
                "",
            ]
            if beyond
            else []
        ),
        *(
            [
                "Against the policy-level references (each method's mean minus BC's, trained on "
                "the same data for the same steps and evaluated as the methods are, Welch's 95 % "
                "interval over seeds; minus the medium policy's score, the policy the dataset's "
                "SAC run stopped at, one evaluation, a known value as the data's mean is, "
                "one-sample 95 % t interval; docs/design.md §5.6):",
                "",
                *reference_sentences(against, numbers["references"]),
                "",
            ]
            if against
            else []
        ),
        "Paper averages recomputed from its own cells: "
        + (compared or "every printed average matches (to the printed digit)."),
        "",
        paper_selection_note(),
        ctx.missing_note("table2"),
        ctx.missing_note("references"),
        artifact_list([*found.values(), *(r for r in refs.values() if r.stage == BC_STAGE)]),
    ]
    per_seed = {
        f"{r.dataset}/{r.method}/s{r.seed}": {"score": r.score, "key": r.key, "node": r.node}
        for r in runs.itertuples()
    }
    extra = {
        "average_differences": differences,
        "runs": per_seed,
        "sources": sources,
        "verdicts": verdicts,
        "behaviour_verdicts": beyond,
        "reference_verdicts": against,
        "bc_runs": {
            f"{r.dataset}/s{r.seed}": {"score": r.score, "key": r.key, "node": r.node}
            for r in bc.itertuples()
        },
        "family": family,
        "flattening": flat,  # §7.2's rule over these runs (not a number the tables show)
    }
    return Section(table.title, "\n".join(md), [table], numbers, extra, built=not runs.empty)


def table2_selected_on_table5() -> list[str]:
    """The datasets whose DOMAIN cell in the paper's Table 2 equals, to its printed digit, the
    best (λ, H) cell of that dataset's Table 5 row."""
    return [
        d
        for d, row in paper.TABLE5.items()
        if round(max(row.values()), 1) == paper.TABLE2[d]["DOMAIN"]
    ]


def paper_selection_note() -> str:
    """What Table 2's DOMAIN column is, read against Table 5 (computed from the paper's cells)."""
    selected = table2_selected_on_table5()
    return (
        f"Read the paper's DOMAIN column with care: in {len(selected)} of "
        f"{len(paper.TABLE5)} datasets its Table 2 cell equals the best of the four (λ, H) "
        "cells of that dataset's Table 5 row, so H and λ were chosen on the same evaluation "
        "results that Table 2 reports (a per-dataset selection the baselines' columns may not "
        "have had). Our rows run the paper's (λ, H) per dataset: that selection carried over, "
        "not one made on our own runs."
    )


def _table2_numbers(runs: pd.DataFrame) -> dict:
    """ours (dataset -> method -> mean, std, seeds), ours_average, and the paper's cells with
    its printed and recomputed averages."""
    ours: dict = {}
    for dataset in paper.DATASETS:
        for method in METHODS:
            cell = runs[(runs.dataset == dataset) & (runs.method == method)]
            scores = cell.dropna(subset=["score"]).score.to_numpy(float)
            ours.setdefault(dataset, {})[METHOD_NAMES[method]] = {
                "mean": rounded(scores.mean()) if len(scores) else None,
                "std": rounded(scores.std(ddof=1)) if len(scores) > 1 else None,  # sample std
                "seeds": len(scores),
            }
    ours_average = {}
    for name in OURS:
        means = [ours[d][name]["mean"] for d in paper.DATASETS]
        ours_average[name] = rounded(np.mean(means)) if None not in means else None
    return {
        "ours": ours,
        "ours_average": ours_average,
        "behaviour": behaviour_scores(runs),
        "paper": {d: dict(paper.TABLE2[d]) for d in paper.DATASETS},
        "paper_domain_std": dict(paper.TABLE2_DOMAIN_STD),
        "paper_printed_average": dict(paper.TABLE2_PRINTED_AVERAGE),
        "paper_recomputed_average": {
            m: rounded(np.mean([paper.TABLE2[d][m] for d in paper.DATASETS]), 2)
            for m in paper.TABLE2_METHODS
        },
    }


# the paper's sizes (its implementation details: SAC 2 × 256; N = 7 models of 4 × 200, the
# best 5 kept) and COMBO's as published (OfflineRL-Kit run_combo.py: 3 × 256)
PAPER_SIZES = "networks 2 × 256 (COMBO, as published, 3 × 256), ensemble 7 × (4 × 200), 5 elites"


def layers(hidden) -> str:
    """``"2 × 128"`` for [128, 128]; ``"256-128"`` where the widths differ."""
    hidden = list(hidden)
    if len(set(hidden)) == 1:
        return f"{len(hidden)} × {hidden[0]}"
    return "-".join(map(str, hidden))


def sizes_sentence(policies, found) -> str:
    """What sizes our runs had against the paper's: each method's actor and critic hidden
    layers (from its params), its models' ensembles (the fit-model records among ``found``,
    any target's, matched by the runs' model keys) and the runs' precision; "" without runs."""
    policies = [r for r in policies if r.stage == "train-policy"]
    if not policies:
        return ""
    models = {r.key: r for refs in found.values() for r in refs.values() if r.stage == "fit-model"}
    nets: dict[str, set[str]] = {}
    ensembles: set[str] = set()
    precisions = sorted({ref.manifest["params"].get("precision", "fp32") for ref in policies})
    for ref in policies:
        params = ref.manifest["params"]
        sac = params["method"]["sac"]
        shape = layers(sac["critic_hidden"])
        if list(sac["actor_hidden"]) != list(sac["critic_hidden"]):
            shape = f"actor {layers(sac['actor_hidden'])}, critics {shape}"
        nets.setdefault(METHOD_NAMES[method_of(params["method"])], set()).add(shape)
        model = models.get(ref.manifest["inputs"]["model"]["key"])
        if model is not None:
            e = model.manifest["params"]["ensemble"]
            members = f"{e['num_members']} × ({layers(e['hidden'])})"
            ensembles.add(f"{members}, {e['num_elites']} elites")
    per_method = ", ".join(f"{m} {' / '.join(sorted(v))}" for m, v in sorted(nets.items()))
    ensemble = " / ".join(sorted(ensembles)) or "not in these records"
    bf16 = " (bf16: the matmuls under autocast; weights, losses and optimiser state fp32)"
    return (
        f"Sizes: ours networks (hidden layers of the actor and of each critic) {per_method}; "
        f"ensemble {ensemble}; policies trained at {' / '.join(precisions)}"
        f"{bf16 if 'bf16' in precisions else ''}. The paper's: {PAPER_SIZES}."
    )


def behaviour_scores(runs: pd.DataFrame) -> dict[str, float | None]:
    """dataset -> the behaviour data's normalised score, as its dataset manifest records it
    (None where no run's manifest does)."""
    out = {}
    for dataset in paper.DATASETS:
        known = runs[runs.dataset == dataset].behaviour_score.dropna()
        out[dataset] = rounded(float(known.iloc[0])) if len(known) else None
    return out


def _provenance(runs: pd.DataFrame) -> dict[str, str]:
    """dataset -> "generated, 300 steps" for the datasets with runs."""
    provenance = {}
    for dataset in paper.DATASETS:
        rows = runs[runs.dataset == dataset]
        if len(rows):
            steps = "/".join(str(int(s)) for s in sorted(set(rows.steps.dropna())))
            provenance[dataset] = f"{'/'.join(sorted(set(rows.source)))}, {steps} steps"
    return provenance


def _table2_table(t: dict, provenance: dict[str, str]) -> Table:
    rows = []
    for d in paper.DATASETS:
        ours = [_ours_cell(t["ours"][d][m]) for m in OURS]
        published = [
            f"{fmt(t['paper'][d][m])} ± {fmt(t['paper_domain_std'][d])}"
            if m == "DOMAIN"
            else t["paper"][d][m]
            for m in paper.TABLE2_METHODS
        ]
        behaviour = t["behaviour"][d]
        ref = t["references"][d]
        references = [_ours_cell(ref[BC]), _medium_cell(ref[MEDIUM])]
        rows.append([d, provenance.get(d), behaviour, *references, *ours, *published])
    rows.append(
        [
            "average (ours: over datasets; paper: as printed)",
            "",
            "",
            "",
            "",
            *(t["ours_average"][m] for m in OURS),
            *(t["paper_printed_average"][m] for m in paper.TABLE2_METHODS),
        ]
    )
    rows.append(
        [
            "paper: average of its printed cells",
            "",
            "",
            "",
            "",
            *[""] * len(OURS),
            *(fmt(t["paper_recomputed_average"][m], 2) for m in paper.TABLE2_METHODS),
        ]
    )
    header = [
        "dataset",
        "our data, budget",
        "the data's mean episode score",
        "BC (ours, same data and steps)",
        "medium policy (its SAC run's evaluation)",
        *(f"ours {OURS_LABELS.get(m, m)}" for m in OURS),
        *(f"paper {m}" for m in paper.TABLE2_METHODS),
    ]
    notes = [
        "Ours: mean ± sample std (n − 1) over seeds (the count in brackets; no std for one "
        "seed). The paper's DOMAIN column carries its printed ± std. The data's mean episode "
        "score: the mean normalised score over every episode in our dataset's file (a buffer's "
        "mean, not one policy's). BC: behaviour cloning on the same data for the same steps, "
        "evaluated as ours are, mean ± std over its seeds. Medium policy: the SAC policy the "
        "dataset's run stopped at (the medium level), its one evaluation's mean score over the "
        "episodes in brackets, as the dataset's manifest records it (a reference of one value, "
        "not seeds).",
        "Ours COMBO is COMBO as published (every row's state in its penalty, 10 uniform + 10 "
        "π(·|s) + 10 π(·|s′) actions, deterministic backup, one hidden layer more than the "
        "other methods' networks, its per-dataset "
        "β and H); ours MOPO is MOPO as published (5 % real data, max ‖σ‖ over all members, "
        "lr 3e-4, its per-dataset c and H). DOMAIN, ω uniform is COMBO's penalty on DOMAIN's "
        "engine (model states, 10 + 10 actions, entropy backup): DOMAIN minus its ω.",
    ]
    return Table(
        "table2",
        header,
        rows,
        notes,
        title="Table 2: D4RL-style scores",
        breaks=[len(paper.DATASETS)],
    )


def _ours_cell(cell: dict) -> str | None:
    """ "mean ± std (seeds)", "mean (1)" for one seed, or None when the cell has no runs."""
    if cell["mean"] is None:
        return None
    spread = f" ± {fmt(cell['std'])}" if cell["std"] is not None else ""
    return f"{fmt(cell['mean'])}{spread} ({cell['seeds']})"


DIRECTION = {"holds": "above", "does not hold": "below"}
FAMILY_LEVEL = 0.95  # Holm's family-wise error is 1 − this; each interval is at this level alone


def comparison(a: np.ndarray, b: np.ndarray) -> dict:
    """{difference, low, high, verdict, seeds}: mean(a) − mean(b) with its own 95 % t interval
    and the verdict that interval alone supports: Welch's (``difference_interval``; seeds
    [len(a), len(b)]) where b has at least 2 values, else the one-sample t of a − b[0]
    (``mean_interval``; seeds len(a)) against a known reference of one value."""
    if len(b) > 1:
        return welch_comparison(a, b)
    low, high = mean_interval(a - b[0])
    return {
        "difference": rounded((a - b[0]).mean()),
        "low": rounded(low),
        "high": rounded(high),
        "verdict": verdict(low, high),
        "seeds": len(a),
    }


def read_as_family(compared: list[tuple[dict, np.ndarray, np.ndarray]]) -> int:
    """Read comparisons as one family (docs/design.md §6.4f): each (dict, a, b) of ``compared``
    keeps its own 95 % interval, its verdict read alone moves to ``verdict_alone`` and
    ``verdict`` becomes Holm's over the family at a family-wise 5 % (``report/stats.py:
    family_verdicts``); returns the family's size."""
    said = family_verdicts([(a, b) for _, a, b in compared], level=FAMILY_LEVEL)
    for (entry, _, _), v in zip(compared, said):
        entry["verdict_alone"] = entry.pop("verdict")
        entry["verdict"] = v
    return len(compared)


def family_sentence(count: int) -> str:
    """The rule the section's verdicts are read by, with the family's size."""
    return (
        f"{count} comparison{'s' if count != 1 else ''} read as one family: Holm's rule at a "
        f"family-wise {100 * (1 - FAMILY_LEVEL):.0f} %; each interval is its own "
        f"{100 * FAMILY_LEVEL:.0f} %"
    )


def _rival_pairs(runs: pd.DataFrame) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """(dataset, rival, DOMAIN's scores, the rival's) where both sides have at least 2 seeds."""
    pairs = []
    for dataset in paper.DATASETS:
        rows = runs[runs.dataset == dataset].dropna(subset=["score"])
        ours = rows[rows.method == "domain"].score.to_numpy(float)
        for rival in RIVALS:
            theirs = rows[rows.method.map(METHOD_NAMES) == rival].score.to_numpy(float)
            if min(len(ours), len(theirs)) >= 2:
                pairs.append((dataset, rival, ours, theirs))
    return pairs


def _behaviour_pairs(
    runs: pd.DataFrame, behaviour: dict[str, float | None]
) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """(dataset, method name, its scores, [the data's mean episode score]) where that score is
    known and the method has at least 2 seeds."""
    pairs = []
    for dataset in paper.DATASETS:
        base = behaviour.get(dataset)
        rows = runs[runs.dataset == dataset].dropna(subset=["score"])
        if base is None or rows.empty:
            continue
        for method in METHOD_NAMES:
            scores = rows[rows.method == method].score.to_numpy(float)
            if len(scores) >= 2:
                pairs.append((dataset, METHOD_NAMES[method], scores, np.array([float(base)])))
    return pairs


def table2_verdicts(
    runs: pd.DataFrame,
    behaviour: dict[str, float | None],
    bc: pd.DataFrame | None = None,
    medium: dict[str, dict] | None = None,
) -> tuple[dict[str, dict], dict[str, dict], dict[str, dict]]:
    """Table 2's comparisons, both lists read as ONE family (Holm, ``read_as_family``):
    (dataset -> {rival: comparison}: DOMAIN's mean score minus each rival's, COMBO and MOPO as
    published and DOMAIN with ω uniform where it ran, Welch's 95 % interval; dataset ->
    {method name: comparison}: each method's mean minus the data's mean episode score, the
    one-sample 95 % t interval). Each comparison: {difference, low, high, seeds, verdict_alone
    (its own interval's), verdict (the family's)}; only where both sides have the seeds.

    Third, in the same family: dataset -> {method name: {reference: comparison}} against the
    policy references (``_reference_pairs``): BC's runs (``bc``, ``bc_rows``; Welch) and the
    medium policy's score (``medium``, ``medium_policies``; a known value, b of length 1)."""
    rivals, beyond, against, compared = {}, {}, {}, []
    for out, pairs in ((rivals, _rival_pairs(runs)), (beyond, _behaviour_pairs(runs, behaviour))):
        for dataset, name, a, b in pairs:
            entry = out.setdefault(dataset, {})[name] = comparison(a, b)
            compared.append((entry, a, b))
    for dataset, name, ref, a, b in _reference_pairs(runs, bc, medium or {}):
        entry = against.setdefault(dataset, {}).setdefault(name, {})[ref] = comparison(a, b)
        compared.append((entry, a, b))
    read_as_family(compared)
    return rivals, beyond, against


def dataset_verdicts(runs: pd.DataFrame) -> dict[str, dict]:
    """The rival comparisons of ``table2_verdicts`` read as a family of their own (no behaviour
    score known): dataset -> {rival: comparison}."""
    return table2_verdicts(runs, {})[0]  # no references either


def behaviour_verdicts(runs: pd.DataFrame, behaviour: dict[str, float | None]) -> dict:
    """The comparisons against the data's mean episode score of ``table2_verdicts`` read as a
    family of their own: dataset -> {method name: comparison}."""
    compared = []
    out: dict = {}
    for dataset, name, a, b in _behaviour_pairs(runs, behaviour):
        entry = out.setdefault(dataset, {})[name] = comparison(a, b)
        compared.append((entry, a, b))
    read_as_family(compared)
    return out


def welch_comparison(ours: np.ndarray, theirs: np.ndarray) -> dict:
    """{difference, low, high, verdict, seeds}: mean(ours) − mean(theirs) with Welch's 95 % t
    interval (at least 2 values a side) and what it supports read alone."""
    low, high = difference_interval(ours, theirs)
    return {
        "difference": rounded(ours.mean() - theirs.mean()),
        "low": rounded(low),
        "high": rounded(high),
        "verdict": verdict(low, high),
        "seeds": [len(ours), len(theirs)],
    }


def _not_under_holm(v: dict) -> str:
    """ ": above 0 alone, not under Holm" where the family's verdict is inconclusive and the
    interval's alone is not; else ""."""
    alone = v.get("verdict_alone", v["verdict"])
    if v["verdict"] != "inconclusive" or alone == "inconclusive":
        return ""
    return f"; {DIRECTION[alone]} 0 alone, not under Holm"


BEYOND = {  # the data's behaviour score is the mean over every episode in its file
    "holds": "scores above the data's mean episode score",
    "does not hold": "scores below the data's mean",
    "inconclusive": "inconclusive against the data's mean",
}


def behaviour_sentences(verdicts: dict, behaviour: dict[str, float | None]) -> list[str]:
    """One sentence per dataset: what each method's scores support against its data's mean
    episode score (the family's verdict beside each comparison's own 95 % interval)."""
    lines = []
    for dataset, methods in verdicts.items():
        parts = [
            f"{name} {BEYOND[v['verdict']]} ({v['difference']:+.1f}, 95 % interval "
            f"[{v['low']:+.1f}, {v['high']:+.1f}], {v['seeds']} seeds{_not_under_holm(v)})"
            for name, v in methods.items()
        ]
        lines.append(
            f"- **{dataset}** (data's mean {fmt(behaviour[dataset])}): " + "; ".join(parts) + "."
        )
    return lines


def verdict_sentences(verdicts: dict[str, dict], behaviour: dict[str, float | None]) -> list[str]:
    """One sentence per dataset: what DOMAIN's difference to each rival supports (the family's
    verdict beside each comparison's own 95 % interval)."""
    lines = []
    for dataset, rivals in verdicts.items():
        parts = []
        for rival, v in rivals.items():
            interval = f"{v['difference']:+.1f}, 95 % interval [{v['low']:+.1f}, {v['high']:+.1f}]"
            if v["verdict"] == "inconclusive":
                why = _not_under_holm(v) or " covers 0"
                parts.append(f"against {rival} inconclusive ({interval}{why})")
            else:
                parts.append(f"DOMAIN scores {DIRECTION[v['verdict']]} {rival} ({interval})")
        seeds = next(iter(rivals.values()))["seeds"]
        base = behaviour.get(dataset)
        where = f" (data's mean {fmt(base)})" if base is not None else ""
        lines.append(
            f"- **{dataset}**{where}, {seeds[0]} DOMAIN seeds: " + "; ".join(parts) + ". "
            "This is evidence on our generated data at this budget, not on D4RL's."
        )
    return lines


# -- policy-level references (issue 44 item 2, docs/design.md §5.6) -------------------------
BC_STAGE = "train-bc"
BC = "BC"  # behaviour cloning on the same data for the same steps, seeds
MEDIUM = "medium policy"  # the SAC policy the dataset's run stopped at, one evaluation
REFERENCE_NAMES = {BC: "BC", MEDIUM: "the medium policy"}  # in sentences


def bc_rows(artifacts) -> pd.DataFrame:
    """One row per train-bc artifact: node, dataset (``env-level``), seed, score (the manifest's
    ``final_score``), key."""
    rows = []
    for node, ref in artifacts.items():
        if ref.stage != BC_STAGE:
            continue
        data = ref.manifest.get("dataset") or {}
        rows.append(
            {
                "node": node,
                "dataset": f"{data.get('env')}-{data.get('level')}",
                "seed": ref.manifest["params"]["seed"],
                "score": ref.manifest["metrics"].get("final_score"),
                "key": ref.key,
            }
        )
    return pd.DataFrame(rows, columns=["node", "dataset", "seed", "score", "key"])


def medium_policies(found) -> dict[str, dict]:
    """dataset -> {score, episodes, sac}: the medium policy's normalised score as any found
    artifact's dataset manifest records it (``behaviour.medium_eval_score``), and the episodes
    of that evaluation (the SAC run's ``online.eval_episodes``, where a found train-sac-online
    record has the run's key; None where none does)."""
    refs = [r for target in found.values() for r in target.values()]
    sac = {r.key: r for r in refs if r.stage == "train-sac-online"}
    out: dict[str, dict] = {}
    for ref in refs:
        data = ref.manifest.get("dataset") or {}
        behaviour = data.get("behaviour") or {}
        score = behaviour.get("medium_eval_score")
        dataset = f"{data.get('env')}-{data.get('level')}"
        if score is None or dataset in out:
            continue
        run = sac.get(behaviour.get("sac"))
        online = ((run.manifest.get("params") or {}).get("online") or {}) if run else {}
        out[dataset] = {
            "score": float(score),
            "episodes": online.get("eval_episodes"),
            "sac": behaviour.get("sac"),
        }
    return out


def reference_numbers(bc: pd.DataFrame, medium: dict[str, dict]) -> dict:
    """dataset -> {BC: {mean, std, seeds}, medium policy: {score, episodes}} (None where not
    built or not recorded)."""
    out = {}
    for dataset in paper.DATASETS:
        scores = bc[bc.dataset == dataset].dropna(subset=["score"]).score.to_numpy(float)
        m = medium.get(dataset)
        out[dataset] = {
            BC: {
                "mean": rounded(scores.mean()) if len(scores) else None,
                "std": rounded(scores.std(ddof=1)) if len(scores) > 1 else None,
                "seeds": len(scores),
            },
            MEDIUM: {"score": rounded(m["score"]), "episodes": m["episodes"]} if m else None,
        }
    return out


def _medium_cell(cell: dict | None) -> str | None:
    """ "81.3 (5 episodes)", the score alone where the episodes are not recorded, or None."""
    if cell is None:
        return None
    episodes = f" ({cell['episodes']} episodes)" if cell["episodes"] else ""
    return f"{fmt(cell['score'])}{episodes}"


def _reference_pairs(
    runs: pd.DataFrame, bc: pd.DataFrame | None, medium: dict[str, dict]
) -> list[tuple[str, str, str, np.ndarray, np.ndarray]]:
    """(dataset, method name, reference, its scores, the reference's): each method with at
    least 2 seeds against BC's scores (at least 2 seeds) and the medium policy's score (one
    known value)."""
    pairs = []
    for dataset in paper.DATASETS:
        rows = runs[runs.dataset == dataset].dropna(subset=["score"])
        theirs = np.array([])
        if bc is not None and not bc.empty:
            theirs = bc[bc.dataset == dataset].dropna(subset=["score"]).score.to_numpy(float)
        known = medium.get(dataset)
        for method in METHOD_NAMES:
            scores = rows[rows.method == method].score.to_numpy(float)
            if len(scores) < 2:
                continue
            if len(theirs) >= 2:
                pairs.append((dataset, METHOD_NAMES[method], BC, scores, theirs))
            if known is not None:
                base = np.array([known["score"]])
                pairs.append((dataset, METHOD_NAMES[method], MEDIUM, scores, base))
    return pairs


def reference_sentences(verdicts: dict, references: dict) -> list[str]:
    """One sentence per dataset: what each method's scores support against BC and against the
    medium policy, each by name (the family's verdict beside the comparison's own interval)."""
    words = {
        "holds": "scores above {}",
        "does not hold": "scores below {}",
        "inconclusive": "inconclusive against {}",
    }
    lines = []
    for dataset, methods in verdicts.items():
        ref = references[dataset]
        known = []
        if ref[BC]["mean"] is not None:
            spread = f" ± {fmt(ref[BC]['std'])}" if ref[BC]["std"] is not None else ""
            known.append(f"BC {fmt(ref[BC]['mean'])}{spread} over {ref[BC]['seeds']} seeds")
        if ref[MEDIUM] is not None:
            episodes = ref[MEDIUM]["episodes"]
            of = f"one evaluation of {episodes} episodes" if episodes else "one evaluation"
            known.append(f"medium policy {fmt(ref[MEDIUM]['score'])}, {of}")
        parts = []
        for name, against in methods.items():
            for reference, v in against.items():
                seeds = v["seeds"] if isinstance(v["seeds"], int) else v["seeds"][0]
                parts.append(
                    f"{name} {words[v['verdict']].format(REFERENCE_NAMES[reference])} "
                    f"({v['difference']:+.1f}, 95 % interval [{v['low']:+.1f}, "
                    f"{v['high']:+.1f}], {seeds} seeds{_not_under_holm(v)})"
                )
        lines.append(f"- **{dataset}** ({'; '.join(known)}): " + "; ".join(parts) + ".")
    return lines


# -- rliable --------------------------------------------------------------------------------
# DOMAIN against each COMBO column (as published; its penalty on DOMAIN's engine), by number key
RIVALS = {
    "COMBO": "p_domain_over_combo",
    "MOPO": "p_domain_over_mopo",
    "DOMAIN, ω uniform": "p_domain_over_omega_uniform",
}


def rliable_section(ctx: ReportContext) -> Section:
    """IQM with stratified-bootstrap 95% intervals per method, and P(DOMAIN > X) for X in COMBO,
    MOPO (and DOMAIN, ω uniform where that ablation ran), over the datasets where every method
    has the same number of seeds (at least 1)."""
    title = "Aggregates (rliable)"
    runs = policy_rows(ctx.found.get("table2", {})).dropna(subset=["score"])
    matrices, tasks = score_matrices(runs)
    if not tasks:
        return Section(
            title,
            "No dataset has runs of every method yet." + ctx.missing_note("table2"),
            built=False,
        )
    iqm = iqm_intervals(matrices, ctx.reps, ctx.seed)
    numbers = {"iqm": {m: {k: rounded(v) for k, v in row.items()} for m, row in iqm.items()}}
    rows: list[list] = [
        [m, r["iqm"], f"[{fmt(r['low'])}, {fmt(r['high'])}]"] for m, r in numbers["iqm"].items()
    ]
    for rival, key in RIVALS.items():
        if rival not in matrices:
            continue
        poi = probability_of_improvement(matrices["DOMAIN"], matrices[rival], ctx.reps, ctx.seed)
        p = numbers[key] = {k: rounded(v, 2) for k, v in poi.items()}
        rows.append(
            [f"P(DOMAIN > {rival})", fmt(p["p"], 2), f"[{fmt(p['low'], 2)}, {fmt(p['high'], 2)}]"]
        )
    seeds = matrices["DOMAIN"].shape[0]
    table = Table(
        "rliable",
        ["method", "IQM", "95% interval (descriptive)"],
        rows,
        [rliable_caveat(seeds)],
        title=title,
        breaks=[len(iqm)],
    )
    md = [
        f"Over {len(tasks)} dataset(s) ({', '.join(tasks)}) × {seeds} seed(s); stratified "
        f"bootstrap with {ctx.reps} resamples (rliable), pooled over datasets on different "
        "scales. The intervals are descriptive and wide; they are shown anyway.",
        "",
        to_markdown(table),
        ctx.missing_note("table2"),
    ]
    return Section(title, "\n".join(md), [table], numbers, {"tasks": tasks, "seeds": seeds})


def rliable_caveat(seeds: int) -> str:
    """What the aggregates' intervals are: descriptive, no verdict read from them (their
    coverage at these seed counts is untested, unlike the Welch and one-sample t intervals of
    docs/design.md §6.4f)."""
    return (
        f"Descriptive: a percentile bootstrap at {seeds} seed{'s' if seeds != 1 else ''}, "
        "coverage not tested; no verdict rests on it. The verdicts are Table 2's (Holm over its "
        "Welch and one-sample t comparisons)."
    )


def score_matrices(runs: pd.DataFrame) -> tuple[dict[str, np.ndarray], list[str]]:
    """{method: (seeds, tasks)} over the datasets where every method has runs, each cut to the
    fewest seeds any method has there (in seed order). DOMAIN, COMBO and MOPO always count; the
    same-engine ablation (DOMAIN, ω uniform) only where it has runs at all."""
    methods = [m for m in METHODS if m in ALGOS or (runs.method == m).any()]
    tasks, counts = [], []
    for d in paper.DATASETS:
        n = [len(runs[(runs.dataset == d) & (runs.method == m)]) for m in methods]
        if min(n) > 0:
            tasks.append(d)
            counts.append(min(n))
    if not tasks:
        return {}, []
    seeds = min(counts)
    matrices = {}
    for method in methods:
        columns = []
        for d in tasks:
            cell = runs[(runs.dataset == d) & (runs.method == method)].sort_values("seed")
            columns.append(cell.score.to_numpy(float)[:seeds])
        matrices[METHOD_NAMES[method]] = np.stack(columns, axis=1)
    return matrices, tasks
