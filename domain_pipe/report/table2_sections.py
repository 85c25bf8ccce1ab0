"""Table 2 (ours beside the paper's, the verdicts per dataset and against the behaviour
data) and its rliable aggregates.

Each section computes its numbers once (``Section.numbers``, the rounded values it prints) and
one ``Table`` from them, which ``tables.py`` prints as Markdown, LaTeX and JSON.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from domain_pipe.agents.model_based_config import ALGOS, METHOD_NAMES, METHODS, method_of
from domain_pipe.report import paper_numbers as paper
from domain_pipe.report.section import ReportContext, Section, artifact_list, policy_rows
from domain_pipe.report.stats import (
    difference_interval,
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
    verdicts = dataset_verdicts(runs)
    beyond = behaviour_verdicts(runs, numbers["behaviour"])
    table = _table2_table(numbers, _provenance(runs))
    md = [
        "Normalised scores: ours (mean ± std over seeds of the mean of each run's last 5 "
        "evaluations; never the best) beside the paper's published Table 2.",
        f"Our data: **{', '.join(sources)}**; budget: {', '.join(map(str, budgets))} gradient "
        f"steps per run; profile `{ctx.profile}`.",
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
                "What the runs support, per dataset (DOMAIN's mean minus each rival's, with "
                'Welch\'s 95 % t interval over seeds; "inconclusive" where it covers 0; '
                f"{sum(map(len, verdicts.values()))} comparisons, each at 95 % with no "
                "correction for their number):",
                "",
                *verdict_sentences(verdicts, numbers["behaviour"]),
                "",
            ]
            if verdicts
            else []
        ),
        *(
            [
                "Against the behaviour data (each method's mean minus the dataset's behaviour "
                "score, one-sample 95 % t interval over seeds, whose level holds for roughly "
                "symmetric seed scores and not for strongly skewed ones, docs/design.md §6.4f; "
                f"{sum(map(len, beyond.values()))} comparisons, each at 95 %):",
                "",
                *behaviour_sentences(beyond, numbers["behaviour"]),
                "",
            ]
            if beyond
            else []
        ),
        "Paper averages recomputed from its own cells: "
        + (compared or "every printed average matches (to the printed digit)."),
        "",
        paper_selection_note(),
        ctx.missing_note("table2"),
        artifact_list(found.values()),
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
        rows.append([d, provenance.get(d), behaviour, *ours, *published])
    rows.append(
        [
            "average (ours: over datasets; paper: as printed)",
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
            *[""] * len(OURS),
            *(fmt(t["paper_recomputed_average"][m], 2) for m in paper.TABLE2_METHODS),
        ]
    )
    header = [
        "dataset",
        "our data, budget",
        "behaviour (our data)",
        *(f"ours {OURS_LABELS.get(m, m)}" for m in OURS),
        *(f"paper {m}" for m in paper.TABLE2_METHODS),
    ]
    notes = [
        "Ours: mean ± sample std (n − 1) over seeds (the count in brackets; no std for one "
        "seed). The paper's DOMAIN column carries its printed ± std. Behaviour: the normalised "
        "score of our dataset's own episodes.",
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


def dataset_verdicts(runs: pd.DataFrame) -> dict[str, dict]:
    """dataset -> {rival: {difference, low, high, verdict, seeds}}: DOMAIN's mean score minus
    the rival's (COMBO and MOPO as published, DOMAIN with ω uniform where it ran), with Welch's 95 %
    t interval over seeds (``report/stats.py: difference_interval``), and DOMAIN's against the
    behaviour score; only where both sides have at least 2 seeds."""
    out: dict = {}
    for dataset in paper.DATASETS:
        rows = runs[runs.dataset == dataset].dropna(subset=["score"])
        ours = rows[rows.method == "domain"].score.to_numpy(float)
        for rival in RIVALS:
            theirs = rows[rows.method.map(METHOD_NAMES) == rival].score.to_numpy(float)
            if min(len(ours), len(theirs)) < 2:
                continue
            out.setdefault(dataset, {})[rival] = welch_comparison(ours, theirs)
    return out


def welch_comparison(ours: np.ndarray, theirs: np.ndarray) -> dict:
    """{difference, low, high, verdict, seeds}: mean(ours) − mean(theirs) with Welch's 95 % t
    interval (at least 2 values a side) and what it supports."""
    low, high = difference_interval(ours, theirs)
    return {
        "difference": rounded(ours.mean() - theirs.mean()),
        "low": rounded(low),
        "high": rounded(high),
        "verdict": verdict(low, high),
        "seeds": [len(ours), len(theirs)],
    }


def behaviour_verdicts(runs: pd.DataFrame, behaviour: dict[str, float | None]) -> dict:
    """dataset -> {method name: {difference, low, high, verdict, seeds}}: each method's mean
    score minus the behaviour data's score, with the one-sample 95 % t interval over seeds
    (``report/stats.py: mean_interval``); where the behaviour score is known and the method
    has at least 2 seeds."""
    out: dict = {}
    for dataset in paper.DATASETS:
        base = behaviour.get(dataset)
        rows = runs[runs.dataset == dataset].dropna(subset=["score"])
        if base is None or rows.empty:
            continue
        for method in METHOD_NAMES:
            scores = rows[rows.method == method].score.to_numpy(float) - base
            if len(scores) < 2:
                continue
            low, high = mean_interval(scores)
            out.setdefault(dataset, {})[METHOD_NAMES[method]] = {
                "difference": rounded(scores.mean()),
                "low": rounded(low),
                "high": rounded(high),
                "verdict": verdict(low, high),
                "seeds": len(scores),
            }
    return out


BEYOND = {
    "holds": "learns beyond the behaviour policy",
    "does not hold": "scores below the behaviour policy",
    "inconclusive": "inconclusive against the behaviour policy",
}


def behaviour_sentences(verdicts: dict, behaviour: dict[str, float | None]) -> list[str]:
    """One sentence per dataset: what each method's scores support against its data's."""
    lines = []
    for dataset, methods in verdicts.items():
        parts = [
            f"{name} {BEYOND[v['verdict']]} ({v['difference']:+.1f}, 95 % interval "
            f"[{v['low']:+.1f}, {v['high']:+.1f}], {v['seeds']} seeds)"
            for name, v in methods.items()
        ]
        lines.append(
            f"- **{dataset}** (behaviour {fmt(behaviour[dataset])}): " + "; ".join(parts) + "."
        )
    return lines


def verdict_sentences(verdicts: dict[str, dict], behaviour: dict[str, float | None]) -> list[str]:
    """One sentence per dataset: what DOMAIN's difference to each rival supports."""
    lines = []
    for dataset, rivals in verdicts.items():
        parts = []
        for rival, v in rivals.items():
            interval = f"{v['difference']:+.1f}, 95 % interval [{v['low']:+.1f}, {v['high']:+.1f}]"
            if v["verdict"] == "inconclusive":
                parts.append(f"against {rival} inconclusive ({interval} covers 0)")
            else:
                parts.append(f"DOMAIN scores {DIRECTION[v['verdict']]} {rival} ({interval})")
        seeds = next(iter(rivals.values()))["seeds"]
        base = behaviour.get(dataset)
        where = f" (behaviour {fmt(base)})" if base is not None else ""
        lines.append(
            f"- **{dataset}**{where}, {seeds[0]} DOMAIN seeds: " + "; ".join(parts) + ". "
            "This is evidence on our generated data at this budget, not on D4RL's."
        )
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
    table = Table(
        "rliable", ["method", "IQM", "95% interval"], rows, title=title, breaks=[len(iqm)]
    )
    md = [
        f"Over {len(tasks)} dataset(s) ({', '.join(tasks)}) × {matrices['DOMAIN'].shape[0]} "
        f"seed(s); stratified bootstrap with {ctx.reps} resamples (rliable). With few seeds the "
        "intervals are wide; they are shown anyway.",
        "",
        to_markdown(table),
        ctx.missing_note("table2"),
    ]
    return Section(title, "\n".join(md), [table], numbers, {"tasks": tasks})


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
