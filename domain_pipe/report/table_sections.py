"""The report's table sections: Table 2, its rliable aggregates, Tables 5 and 44, the cost table.

Each computes its numbers once (``Section.numbers``, the rounded values it prints) and one
``Table`` from them, which ``tables.py`` prints as Markdown, LaTeX and JSON.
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
from domain_pipe.store.store import ArtifactRef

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


# -- the penalty readings ------------------------------------------------------------------
READINGS = ("state", "action", "batch", "factored")  # model_based_config.OMEGA_AT, in order
READING_METRICS = {  # final metric -> column
    "final_score": "score",
    "penalty_states_effective": "penalty states reached",
    "g_floor_share": "ĝ at its floor",
    "true_error_spearman": "Spearman(ℓ, true error)",
}


def readings_section(ctx: ReportContext) -> Section:
    """DOMAIN's four penalty readings on hopper-medium-replay (``readings-hopper``)."""
    return _readings_section(ctx, "readings-hopper", "readings", READINGS)


def halfcheetah_readings_section(ctx: ReportContext) -> Section:
    """The evidence's readings on halfcheetah-medium-replay (``readings-halfcheetah``: state and
    factored beside the batch default, Table 2's DOMAIN runs), for the default's choice
    (docs/design.md §6.4e)."""
    return _readings_section(
        ctx, "readings-halfcheetah", "readings-halfcheetah", ("state", "batch", "factored")
    )


BESIDE_BATCH = {"holds": "above batch", "does not hold": "below batch"}


def _readings_section(
    ctx: ReportContext, target: str, key: str, readings: tuple[str, ...]
) -> Section:
    """DOMAIN's penalty readings of one target: score and the diagnostics of where the penalty
    went (docs/design.md §6.4), mean ± sample std over seeds per reading, and each reading's
    score minus the batch default's with Welch's 95 % interval over seeds."""
    found = ctx.found.get(target, {})
    runs = [ref for ref in found.values() if ref.stage == "train-policy"]
    by_reading = {
        reading: [r for r in runs if (r.manifest.get("resolved") or {}).get("omega_at") == reading]
        for reading in readings
    }
    numbers: dict = {}
    rows = []
    for reading, chosen in by_reading.items():
        cells = numbers[reading] = {"seeds": len(chosen)}
        for metric in READING_METRICS:
            values = _metric(chosen, metric)
            cells[metric] = {
                "mean": rounded(values.mean(), 3) if len(values) else None,
                "std": rounded(values.std(ddof=1), 3) if len(values) > 1 else None,
            }
        beside = None if reading == "batch" else _beside_batch(chosen, by_reading.get("batch", []))
        cells["beside_batch"] = beside
        if reading == "batch":
            compared_cells = ["", "the default"]
        elif beside is None:
            compared_cells = ["", "needs 2 seeds a side"]
        else:
            supports = BESIDE_BATCH.get(beside["verdict"], "inconclusive")
            compared_cells = [_interval_text(beside), supports]
        rows.append(
            [reading, len(chosen), *(_spread(cells[m]) for m in READING_METRICS), *compared_cells]
        )
    compared = sum(cells["beside_batch"] is not None for cells in numbers.values())
    table = Table(
        key,
        ["reading", "seeds", *READING_METRICS.values(), "score − batch [95 %]", "supports"],
        rows,
        [
            "Mean ± sample std over seeds of each run's last evaluations. Penalty states "
            "reached: the model states the penalty's gradient on Q reaches per update (of the "
            "batch's model rows); ĝ at its floor: the share of pairs whose weight sits at the "
            "clip's floor; Spearman(ℓ, true error): ℓ against the simulator's true model error "
            "on fresh rollouts (agents/true_error_probe.py). Score − batch: the reading's mean "
            "score minus the batch default's, Welch's 95 % t interval over seeds (where both "
            f"have at least 2; {compared} comparisons, each at 95 %)."
        ],
        title=f"Penalty readings ({target})",
        digits=3,
    )
    datasets = sorted({"{env}-{level}".format(**r.manifest["dataset"]) for r in runs})
    md = [
        "DOMAIN (λ, H of the paper) with each reading of ω, "
        + (f"on {', '.join(datasets)}." if datasets else "no runs in the store yet."),
        "",
        to_markdown(table),
        readings_decision(numbers),
        ctx.missing_note(target),
        artifact_list(runs),
    ]
    extra = {"datasets": datasets, "keys": sorted(r.key for r in runs)}
    return Section(_READINGS_TITLES[target], "\n".join(md), [table], numbers, extra, bool(runs))


def readings_decision(numbers: dict) -> str:
    """What the comparisons with batch say for the default (docs/design.md §6.4e's rule): the
    readings above batch, or that none is; empty before any comparison."""
    compared = {r: c["beside_batch"] for r, c in numbers.items() if c.get("beside_batch")}
    if not compared:
        return ""
    above = [r for r, v in compared.items() if v["verdict"] == "holds"]
    if above:
        return (
            f"\n{' and '.join(above)} above batch at these seeds: by docs/design.md §6.4e's "
            "rule the default should become the cheapest of them (the code's default is batch)."
        )
    return (
        "\nNo reading is above batch at these seeds, so the default stays batch "
        "(docs/design.md §6.4e: the decision, its numbers and what would overturn it)."
    )


_READINGS_TITLES = {
    "readings-hopper": "Penalty readings (the default's choice, docs/design.md §6.4)",
    "readings-halfcheetah": "Penalty readings on halfcheetah-medium-replay (the evidence's, "
    "docs/design.md §6.4e)",
}


def _metric(runs: list[ArtifactRef], metric: str) -> np.ndarray:
    """(seeds,) the runs' final values of ``metric``, those that did not record it left out."""
    values = np.array([r.manifest["metrics"].get(metric) for r in runs], dtype=float)
    return values[np.isfinite(values)]


def _beside_batch(runs: list[ArtifactRef], batch: list[ArtifactRef]) -> dict | None:
    """The reading's mean score minus the batch reading's with Welch's 95 % interval, or None
    (fewer than 2 seeds a side)."""
    ours, theirs = _metric(runs, "final_score"), _metric(batch, "final_score")
    if min(len(ours), len(theirs)) < 2:
        return None
    return welch_comparison(ours, theirs)


def _interval_text(v: dict) -> str:
    """ "+1.2 [-0.3, +2.7]"."""
    return f"{v['difference']:+.1f} [{v['low']:+.1f}, {v['high']:+.1f}]"


def _spread(cell: dict) -> str | None:
    """ "mean ± std", the mean alone for one seed, None for none."""
    if cell["mean"] is None:
        return None
    return f"{cell['mean']:.3f}" + (f" ± {cell['std']:.3f}" if cell["std"] is not None else "")


# -- Tables 5 and 44 ------------------------------------------------------------------------
def sweep_cells(ctx: ReportContext, target: str) -> pd.DataFrame:
    """The cells.csv of the target's sweep-table artifact (empty when it is missing)."""
    tables = [r for r in ctx.found.get(target, {}).values() if r.stage == "sweep-table"]
    if not tables:
        return pd.DataFrame(
            columns=["dataset", "cql_lambda", "rollout_length", "final_score", "key"]
        )
    return pd.read_csv(tables[0].file("cells_csv")).drop_duplicates("key")


def _mean_score(cells: pd.DataFrame, dataset: str, lam: float, h: int) -> float | None:
    """The rounded mean final score of the dataset's (λ, H) cell, or None without runs."""
    sel = cells[cells.dataset == dataset]
    sel = sel[np.isclose(sel.cql_lambda.astype(float), lam)]
    scores = sel[sel.rollout_length.astype(int) == h].final_score.dropna().to_numpy(float)
    return rounded(scores.mean()) if len(scores) else None


def table5_section(ctx: ReportContext) -> Section:
    """DOMAIN's score over λ × H per dataset, ours / the paper's."""
    cells = sweep_cells(ctx, "table5")
    numbers: dict = {"ours": {}, "paper": {}}
    rows = []
    for d in paper.DATASETS:
        row: list = [d]
        for lam, h in paper.TABLE5_CELLS:
            mean, published = _mean_score(cells, d, lam, h), paper.TABLE5[d][(lam, h)]
            numbers["ours"].setdefault(d, {})[f"{lam:g},{h}"] = mean
            numbers["paper"].setdefault(d, {})[f"{lam:g},{h}"] = published
            row.append(f"{fmt(mean)} / {fmt(published, 2)}")
        rows.append(row)
    header = ["dataset", *(f"λ={lam:g} H={h}" for lam, h in paper.TABLE5_CELLS)]
    note = "Each cell: ours (mean over seeds) / the paper's (printed with two decimals)."
    table = Table("table5", header, rows, [note], title="Table 5: λ × H")
    md = (
        to_markdown(table)
        + "\n"
        + ctx.missing_note("table5")
        + artifact_list(ctx.found.get("table5", {}).values())
    )
    keys = sorted(cells.key) if len(cells) else []
    return Section(table.title, md, [table], numbers, {"keys": keys}, built=bool(len(cells)))


def table44_section(ctx: ReportContext) -> Section:
    """λ at the dataset's H and H at the dataset's λ, ours / the paper's."""
    cells = sweep_cells(ctx, "table44")
    numbers: dict = {"ours_lambda": {}, "ours_horizon": {}, "paper_lambda": {}, "paper_horizon": {}}
    rows = [_table44_row(cells, d, numbers) for d in paper.DATASETS]
    header = [
        "dataset",
        "H",
        *(f"λ={x:g}" for x in paper.TABLE44_LAMBDAS),
        "λ",
        *(f"H={h}" for h in paper.TABLE44_HORIZONS),
    ]
    note = "Each cell: ours (mean over seeds) / the paper's."
    table = Table("table44", header, rows, [note], title="Table 44: λ and H analyses")
    md = (
        "λ at the dataset's H, and H at the dataset's λ (paper §5.1).\n\n"
        + to_markdown(table)
        + "\n"
        + ctx.missing_note("table44")
        + artifact_list(ctx.found.get("table44", {}).values())
    )
    return Section(table.title, md, [table], numbers, built=bool(len(cells)))


def _table44_row(cells: pd.DataFrame, d: str, numbers: dict) -> list:
    """The dataset's row: its H, "ours / paper" over λ, its λ, "ours / paper" over H; fills
    ``numbers`` (ours_lambda, paper_lambda, ours_horizon, paper_horizon) on the way."""
    h_fixed, by_lam = paper.TABLE44_LAMBDA[d]
    lam_fixed, by_h = paper.TABLE44_HORIZON[d]
    row: list = [d, h_fixed]
    for lam in paper.TABLE44_LAMBDAS:
        mean = _mean_score(cells, d, lam, h_fixed)
        numbers["ours_lambda"].setdefault(d, {})[f"{lam:g}"] = mean
        numbers["paper_lambda"].setdefault(d, {})[f"{lam:g}"] = by_lam[lam]
        row.append(f"{fmt(mean)} / {fmt(by_lam[lam])}")
    row.append(f"{lam_fixed:g}")
    for h in paper.TABLE44_HORIZONS:
        mean = _mean_score(cells, d, lam_fixed, h)
        numbers["ours_horizon"].setdefault(d, {})[str(h)] = mean
        numbers["paper_horizon"].setdefault(d, {})[str(h)] = by_h[h]
        row.append(f"{fmt(mean)} / {fmt(by_h[h])}")
    return row


# -- cost -----------------------------------------------------------------------------------
def cost_section(ctx: ReportContext) -> Section:
    """Wall time of model training and of policy learning per method and env, from the
    manifests (the last build segment of each artifact)."""
    found = ctx.found.get("cost", {})
    numbers = _cost_numbers(found)
    table = _cost_table(numbers)
    printed, recomputed = paper.COST_PRINTED_AVERAGE, numbers["paper_recomputed_average"]
    differs = [m for m in paper.COST if recomputed[m] != printed[m]]
    md = [
        "Seconds per run: model training (fit-model) + policy learning (train-policy), mean "
        "over the env's datasets and seeds, from each artifact's manifest (this machine and "
        "its load, one thread per run unless the manifests say otherwise; a resumed run "
        "counts only its last segment). The paper's numbers are from its own hardware. For "
        "ours, 'average' is the mean over envs (missing unless every env has runs); our ratio "
        "row divides DOMAIN's mean by COMBO's over the envs where both have runs, named in "
        "its cell; the paper's divides its averages.",
        "",
        to_markdown(table),
        "",
    ]
    if differs:
        md.append(
            "The paper's printed averages differ from the means of its cells for "
            + ", ".join(f"{m} (printed {printed[m]}, recomputed {recomputed[m]})" for m in differs)
            + "."
        )
    build, build_table = stage_times(found), None
    if build:
        build_table = _build_time_table(build)
        md += [
            "",
            "Build time by stage kind, every artifact of the section's targets (data, models, "
            "policies; seconds of each artifact's last build segment, summed: core time, not "
            "the wall time of a parallel build):",
            "",
            to_markdown(build_table),
        ]
    md += [ctx.missing_note("cost"), artifact_list(found.values())]
    tables = [table, build_table] if build_table else [table]
    evidence, evidence_table, evidence_md = evidence_build(ctx)
    if evidence_table:
        tables.append(evidence_table)
        md += evidence_md
    extra = {"build_time": build, "evidence_build": evidence}
    built = bool(found) or evidence is not None
    return Section(table.title, "\n".join(md), tables, numbers, extra, built=built)


EVIDENCE_BUDGET_H = 12.0  # issue 33: the evidence target from a clean store, data and models in


def evidence_build(ctx: ReportContext) -> tuple[dict | None, Table | None, list[str]]:
    """What the evidence target (docs/design.md §7.2) has cost so far, per stage kind, against
    its budget: ({stages, built, missing, total_h, budget_h}, its table, its Markdown), or
    (None, None, []) where none of it is built."""
    found = ctx.found.get("evidence", {})
    stages = stage_times(found)
    if not stages:
        return None, None, []
    missing = len(ctx.missing.get("evidence", []))
    built = len({ref.key for ref in found.values()})
    total_h = stages["all"]["total_s"] / 3600
    numbers = {
        "stages": stages,
        "built": built,
        "missing": missing,
        "total_h": rounded(total_h, 2),
        "budget_h": EVIDENCE_BUDGET_H,
    }
    status = (
        "all of it built"
        if not missing
        else f"{built} of its {built + missing} artifacts built, the {missing} missing not counted"
    )
    table = _build_time_table(stages, "evidence_build_time")
    md = [
        "",
        "The evidence build (`domain-pipe repro evidence`, docs/design.md §7.2: both "
        "medium-replay datasets from their SAC runs, a model per seed, the four methods × 3 "
        "seeds and halfcheetah's two other readings), core time per stage kind as above: "
        f"{status}; **{total_h:.2f} core-hours** against a budget of {EVIDENCE_BUDGET_H:g} "
        "(the artifacts' own CPUs, named in the header; one thread per run, two runs side by "
        "side).",
        "",
        to_markdown(table),
        ctx.missing_note("evidence"),
    ]
    return numbers, table, md


def stage_times(found: dict[str, ArtifactRef]) -> dict[str, dict]:
    """stage -> {artifacts, total_s, mean_s} over the distinct artifacts with a recorded wall
    time, in the order the stages first appear, then "all"."""
    walls: dict[str, dict[str, float]] = {}
    for ref in found.values():
        wall = ref.manifest.get("timing", {}).get("wall_s")
        if wall is not None:
            walls.setdefault(ref.stage, {})[ref.key] = float(wall)
    out = {
        stage: {
            "artifacts": len(by_key),
            "total_s": rounded(sum(by_key.values())),
            "mean_s": rounded(sum(by_key.values()) / len(by_key)),
        }
        for stage, by_key in walls.items()
    }
    if out:
        total = sum(v for by_key in walls.values() for v in by_key.values())
        count = sum(len(by_key) for by_key in walls.values())
        out["all"] = {"artifacts": count, "total_s": rounded(total), "mean_s": None}
    return out


def _build_time_table(build: dict[str, dict], key: str = "build_time") -> Table:
    """One row per stage kind (hours in all, minutes per artifact), then all of them."""
    rows = [
        [
            stage,
            t["artifacts"],
            fmt(t["total_s"] / 3600, 2),
            "" if t["mean_s"] is None else fmt(t["mean_s"] / 60),
        ]
        for stage, t in build.items()
    ]
    header = ["stage", "artifacts", "total (h)", "mean per artifact (min)"]
    return Table(key, header, rows, title="Build time", breaks=[len(rows) - 1], tex=False)


def _cost_numbers(found: dict[str, ArtifactRef]) -> dict:
    """ours (method -> env -> seconds, and average), the paper's cells with its printed and
    recomputed averages, and the DOMAIN / COMBO ratio: ours of the means over the envs where
    both have runs (``ours_envs``), the paper's of its averages."""
    runs = policy_rows(found)
    model_wall = {
        ref.key: ref.manifest.get("timing", {}).get("wall_s")
        for ref in found.values()
        if ref.stage == "fit-model"
    }
    runs["model_wall_s"] = runs.model_key.map(model_wall)
    runs["env"] = runs.dataset.str.split("-").str[0]
    ours = {}
    for algo in ALGOS:
        values = []
        for env in paper.COST_ENVS:
            sel = runs[(runs.method == algo) & (runs.env == env)].dropna(subset=["wall_s"])
            total = (sel.wall_s + sel.model_wall_s.fillna(0)).to_numpy(float)
            values.append(rounded(total.mean()) if len(total) else None)
        average = rounded(np.mean(values)) if None not in values else None
        ours[METHOD_NAMES[algo]] = {**dict(zip(paper.COST_ENVS, values)), "average": average}
    printed = paper.COST_PRINTED_AVERAGE
    recomputed = {m: rounded(np.mean(list(v.values())), 1) for m, v in paper.COST.items()}
    both = [e for e in paper.COST_ENVS if None not in (ours["DOMAIN"][e], ours["COMBO"][e])]
    ours_d = np.mean([ours["DOMAIN"][e] for e in both]) if both else None
    ours_c = np.mean([ours["COMBO"][e] for e in both]) if both else None
    return {
        "ours": ours,
        "paper": {m: dict(v) for m, v in paper.COST.items()},
        "paper_printed_average": dict(printed),
        "paper_recomputed_average": recomputed,
        "ratio_domain_combo": {
            "ours": rounded(ours_d / ours_c, 2) if ours_d and ours_c else None,
            "ours_envs": both,  # the envs where both methods have runs: what "ours" is over
            "paper_printed": rounded(printed["DOMAIN"] / printed["COMBO"], 2),
            "paper_recomputed": rounded(recomputed["DOMAIN"] / recomputed["COMBO"], 2),
        },
    }


def _cost_table(t: dict) -> Table:
    """Our rows, the paper's rows, then the DOMAIN / COMBO ratio of each."""
    blank = [""] * len(paper.COST_ENVS)
    rows: list[list] = [
        [
            name,
            *(t["ours"][name][e] for e in paper.COST_ENVS),
            t["ours"][name]["average"],
            "",
            "ours",
        ]
        for name in t["ours"]
    ]
    for method, by_env in t["paper"].items():
        average = t["paper_printed_average"][method]
        recomputed = t["paper_recomputed_average"][method]
        rows.append([method, *(by_env[e] for e in paper.COST_ENVS), average, recomputed, "paper"])
    r = t["ratio_domain_combo"]
    over = f" (over {', '.join(r['ours_envs'])})" if r["ours"] is not None else ""
    rows.append(["DOMAIN / COMBO", *blank, fmt(r["ours"], 2) + over, "", "ours"])
    rows.append(
        [
            "DOMAIN / COMBO",
            *blank,
            fmt(r["paper_printed"], 2),
            fmt(r["paper_recomputed"], 2),
            "paper",
        ]
    )
    header = ["method", *paper.COST_ENVS, "average", "paper: average of its cells", "source"]
    breaks = [len(t["ours"]), len(t["ours"]) + len(t["paper"])]
    return Table("cost", header, rows, title="Cost table: wall time", breaks=breaks)
