"""The paper's tables and figures from store artifacts, beside the paper's own numbers.

``build_report`` takes the artifacts each report target reached (``Found``: target -> node ->
artifact) and the nodes still missing, and writes into a directory: ``README.md`` (every table
and figure, each with the artifact keys it came from), one PNG and SVG per figure, LaTeX
``booktabs`` tables (``tables/*.tex``) and ``results.json`` (every number shown). Numbers in
``results.json["tables"]`` are the rounded values the tables print, so each appears identically
in the Markdown and the LaTeX. Nothing is invented: a cell without artifacts says ``missing``
and the section names the ``repro`` command that builds it.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from domain_pipe.report import paper_numbers as paper
from domain_pipe.report.figures import save_png_svg
from domain_pipe.report.stats import iqm_intervals, probability_of_improvement
from domain_pipe.store.store import ArtifactRef

Found = Mapping[str, Mapping[str, ArtifactRef]]  # target -> node -> artifact
ALGOS = ("domain", "combo", "mopo")
ALGO_NAMES = {"domain": "DOMAIN", "combo": "COMBO", "mopo": "MOPO"}
MISSING = "missing"


def fmt(x: float | None, digits: int = 1) -> str:
    return MISSING if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def rounded(x: float | None, digits: int = 1) -> float | None:
    return None if x is None or not np.isfinite(x) else round(float(x), digits)


@dataclass
class Section:
    """One part of the report: its Markdown, LaTeX tables and numbers."""

    title: str
    markdown: str
    latex: dict[str, str] = field(default_factory=dict)  # file stem -> booktabs table
    tables: dict = field(default_factory=dict)  # every number the tables print
    extra: dict = field(default_factory=dict)  # other numbers (per-seed values, keys)


@dataclass
class ReportContext:
    profile: str
    out: Path
    found: Found
    missing: Mapping[str, list[str]]  # target -> nodes not in the store
    reps: int  # rliable's bootstrap resamples
    seed: int

    def missing_note(self, target: str) -> str:
        nodes = self.missing.get(target, [])
        if not nodes:
            return ""
        return (
            f"\n*{len(nodes)} of this section's artifacts are missing; build them with "
            f"`domain-pipe repro {target} --profile {self.profile}`.*\n"
        )


# -- Table 2 --------------------------------------------------------------------------------
def policy_rows(artifacts: Mapping[str, ArtifactRef]) -> pd.DataFrame:
    """One row per train-policy artifact: dataset, algo, seed, score, source, steps, wall."""
    rows = []
    for node, ref in artifacts.items():
        if ref.stage != "train-policy":
            continue
        m, data = ref.manifest, ref.manifest.get("dataset") or {}
        rows.append(
            {
                "node": node,
                "dataset": f"{data.get('env')}-{data.get('level')}",
                "algo": m["params"]["method"]["algo"],
                "seed": m["params"]["seed"],
                "score": m["metrics"].get("final_score"),
                "source": source_kind(data.get("source") or ""),
                "steps": m["metrics"].get("steps"),
                "wall_s": m.get("timing", {}).get("wall_s"),
                "model_key": m["inputs"]["model"]["key"],
                "key": ref.key,
            }
        )
    columns = [
        "node",
        "dataset",
        "algo",
        "seed",
        "score",
        "source",
        "steps",
        "wall_s",
        "model_key",
        "key",
    ]
    return pd.DataFrame(rows, columns=columns)


def source_kind(source: str) -> str:
    """generated | D4RL | Minari, from a dataset manifest's ``source``."""
    if source.startswith("generated"):
        return "generated"
    return "Minari" if "minari" in source.lower() else "D4RL" if source else "unknown"


def table2_section(ctx: ReportContext) -> Section:
    runs = policy_rows(ctx.found.get("table2", {}))
    ours: dict = {}
    provenance = {}  # dataset -> "generated, 300 steps" for the rows we have
    for dataset in paper.DATASETS:
        rows = runs[runs.dataset == dataset]
        if len(rows):
            steps = "/".join(str(int(s)) for s in sorted(set(rows.steps.dropna())))
            provenance[dataset] = f"{'/'.join(sorted(set(rows.source)))}, {steps} steps"
        for algo in ALGOS:
            cell = runs[(runs.dataset == dataset) & (runs.algo == algo)].dropna(subset=["score"])
            scores = cell.score.to_numpy(float)
            ours.setdefault(dataset, {})[ALGO_NAMES[algo]] = {
                "mean": rounded(scores.mean()) if len(scores) else None,
                "std": rounded(scores.std()) if len(scores) else None,
                "seeds": len(scores),
            }
    recomputed = {
        m: rounded(np.mean([paper.TABLE2[d][m] for d in paper.DATASETS]), 2)
        for m in paper.TABLE2_METHODS
    }
    ours_avg = {}
    for name in ALGO_NAMES.values():
        means = [ours[d][name]["mean"] for d in paper.DATASETS]
        ours_avg[name] = rounded(np.mean(means)) if None not in means else None
    tables = {
        "ours": ours,
        "ours_average": ours_avg,
        "paper": {d: dict(paper.TABLE2[d]) for d in paper.DATASETS},
        "paper_domain_std": dict(paper.TABLE2_DOMAIN_STD),
        "paper_printed_average": dict(paper.TABLE2_PRINTED_AVERAGE),
        "paper_recomputed_average": recomputed,
    }
    differences = {
        m: {"printed": paper.TABLE2_PRINTED_AVERAGE[m], "recomputed": recomputed[m]}
        for m in paper.TABLE2_METHODS
        if round(recomputed[m], 1) != paper.TABLE2_PRINTED_AVERAGE[m]
    }
    sources = sorted(set(runs.source)) or [MISSING]
    budgets = sorted({int(s) for s in runs.steps.dropna()}) or [MISSING]
    md = [
        "Normalised scores: ours (mean ± std over seeds of the mean of each run's last 5 "
        "evaluations; never the best) beside the paper's published Table 2.",
        f"Our data: **{', '.join(sources)}**; budget: {', '.join(map(str, budgets))} gradient "
        f"steps per run; profile `{ctx.profile}`.",
    ]
    if "generated" in sources:
        md.append(
            "**Generated data is not D4RL data**: our rows come from this project's own "
            "generated datasets and are not comparable with the paper's D4RL numbers."
        )
    md += ["", _table2_markdown(tables, provenance), ""]
    md.append(
        "Paper averages recomputed from its own cells: "
        + (
            "; ".join(
                f"{m}: printed {v['printed']}, recomputed {v['recomputed']:.2f}"
                for m, v in differences.items()
            )
            if differences
            else "every printed average matches (to the printed digit)."
        )
    )
    md.append(ctx.missing_note("table2"))
    md.append(artifact_list(ctx.found.get("table2", {}).values()))
    per_seed = {
        f"{r.dataset}/{r.algo}/s{r.seed}": {"score": r.score, "key": r.key, "node": r.node}
        for r in runs.itertuples()
    }
    return Section(
        "Table 2: D4RL-style scores",
        "\n".join(md),
        {"table2": _table2_latex(tables)},
        tables,
        {"average_differences": differences, "runs": per_seed, "sources": sources},
    )


def _ours_cell(cell: dict) -> str:
    if cell["mean"] is None:
        return MISSING
    return f"{fmt(cell['mean'])} ± {fmt(cell['std'])} ({cell['seeds']})"


def _table2_markdown(t: dict, provenance: dict[str, str]) -> str:
    ours_cols = list(ALGO_NAMES.values())
    head = [
        "dataset",
        "our data, budget",
        *(f"ours {m}" for m in ours_cols),
        *(f"paper {m}" for m in paper.TABLE2_METHODS),
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for d in paper.DATASETS:
        ours = [_ours_cell(t["ours"][d][m]) for m in ours_cols]
        published = [
            f"{fmt(t['paper'][d][m])} ± {fmt(t['paper_domain_std'][d])}"
            if m == "DOMAIN"
            else fmt(t["paper"][d][m])
            for m in paper.TABLE2_METHODS
        ]
        data = provenance.get(d, MISSING)
        lines.append("| " + " | ".join([d, data, *ours, *published]) + " |")
    avg_ours = [fmt(t["ours_average"][m]) for m in ours_cols]
    printed = [fmt(t["paper_printed_average"][m]) for m in paper.TABLE2_METHODS]
    recomputed = [fmt(t["paper_recomputed_average"][m], 2) for m in paper.TABLE2_METHODS]
    lines.append(
        "| average (ours: over datasets; paper: as printed) | | "
        + " | ".join([*avg_ours, *printed])
        + " |"
    )
    lines.append(
        "| paper: average of its printed cells | | " + " | ".join(["", "", "", *recomputed]) + " |"
    )
    lines.append("")
    lines.append("Ours: mean ± std (seeds). The paper's DOMAIN column carries its printed ± std.")
    return "\n".join(lines)


def _table2_latex(t: dict) -> str:
    ours_cols = list(ALGO_NAMES.values())
    cols = "l" + "c" * (len(ours_cols) + len(paper.TABLE2_METHODS))
    lines = [
        r"\begin{tabular}{" + cols + "}",
        r"\toprule",
        " & ".join(["dataset", *(f"ours {m}" for m in ours_cols), *paper.TABLE2_METHODS]) + r" \\",
        r"\midrule",
    ]
    for d in paper.DATASETS:
        ours = [_ours_cell(t["ours"][d][m]).replace("±", r"$\pm$") for m in ours_cols]
        published = [
            f"{fmt(t['paper'][d][m])} $\\pm$ {fmt(t['paper_domain_std'][d])}"
            if m == "DOMAIN"
            else fmt(t["paper"][d][m])
            for m in paper.TABLE2_METHODS
        ]
        lines.append(" & ".join([d, *ours, *published]) + r" \\")
    lines.append(r"\midrule")
    avg_ours = [fmt(t["ours_average"][m]) for m in ours_cols]
    lines.append(
        " & ".join(
            [
                "average (ours; paper as printed)",
                *avg_ours,
                *(fmt(t["paper_printed_average"][m]) for m in paper.TABLE2_METHODS),
            ]
        )
        + r" \\"
    )
    lines.append(
        " & ".join(
            [
                "paper: average of its cells",
                "",
                "",
                "",
                *(fmt(t["paper_recomputed_average"][m], 2) for m in paper.TABLE2_METHODS),
            ]
        )
        + r" \\"
    )
    lines += [r"\bottomrule", r"\end{tabular}", ""]
    return "\n".join(lines)


# -- rliable --------------------------------------------------------------------------------
def rliable_section(ctx: ReportContext) -> Section:
    """IQM with stratified-bootstrap 95% intervals per method, and P(DOMAIN > COMBO), over the
    datasets where every method has the same number of seeds (at least 1)."""
    runs = policy_rows(ctx.found.get("table2", {})).dropna(subset=["score"])
    matrices, tasks = score_matrices(runs)
    if not tasks:
        md = "No dataset has runs of every method yet." + ctx.missing_note("table2")
        return Section("Aggregates (rliable)", md)
    iqm = iqm_intervals(matrices, ctx.reps, ctx.seed)
    poi = probability_of_improvement(matrices["DOMAIN"], matrices["COMBO"], ctx.reps, ctx.seed)
    tables = {
        "iqm": {m: {k: rounded(v) for k, v in row.items()} for m, row in iqm.items()},
        "p_domain_over_combo": {k: rounded(v, 2) for k, v in poi.items()},
    }
    runs_per_task = matrices["DOMAIN"].shape[0]
    lines = [
        f"Over {len(tasks)} dataset(s) ({', '.join(tasks)}) × {runs_per_task} seed(s); "
        f"stratified bootstrap with {ctx.reps} resamples (rliable). With few seeds the "
        "intervals are wide; they are shown anyway.",
        "",
        "| method | IQM | 95% interval |",
        "|---|---|---|",
    ]
    for m, row in tables["iqm"].items():
        lines.append(f"| {m} | {fmt(row['iqm'])} | [{fmt(row['low'])}, {fmt(row['high'])}] |")
    p = tables["p_domain_over_combo"]
    lines += [
        "",
        f"P(DOMAIN > COMBO) = {fmt(p['p'], 2)}, 95% interval [{fmt(p['low'], 2)}, "
        f"{fmt(p['high'], 2)}].",
        ctx.missing_note("table2"),
    ]
    latex = [
        r"\begin{tabular}{lcc}",
        r"\toprule",
        r"method & IQM & 95\% interval \\",
        r"\midrule",
        *(
            f"{m} & {fmt(r['iqm'])} & [{fmt(r['low'])}, {fmt(r['high'])}] \\\\"
            for m, r in tables["iqm"].items()
        ),
        r"\midrule",
        f"P(DOMAIN > COMBO) & {fmt(p['p'], 2)} & [{fmt(p['low'], 2)}, {fmt(p['high'], 2)}] \\\\",
        r"\bottomrule",
        r"\end{tabular}",
        "",
    ]
    return Section(
        "Aggregates (rliable)",
        "\n".join(lines),
        {"rliable": "\n".join(latex)},
        tables,
        {"tasks": tasks},
    )


def score_matrices(runs: pd.DataFrame) -> tuple[dict[str, np.ndarray], list[str]]:
    """{method: (seeds, tasks)} over the datasets where every method has runs, each cut to the
    fewest seeds any method has there (in seed order)."""
    tasks, counts = [], []
    for d in paper.DATASETS:
        n = [len(runs[(runs.dataset == d) & (runs.algo == a)]) for a in ALGOS]
        if min(n) > 0:
            tasks.append(d)
            counts.append(min(n))
    if not tasks:
        return {}, []
    seeds = min(counts)
    matrices = {}
    for algo in ALGOS:
        columns = []
        for d in tasks:
            cell = runs[(runs.dataset == d) & (runs.algo == algo)].sort_values("seed")
            columns.append(cell.score.to_numpy(float)[:seeds])
        matrices[ALGO_NAMES[algo]] = np.stack(columns, axis=1)
    return matrices, tasks


# -- Tables 5 and 44 ------------------------------------------------------------------------
def sweep_cells(ctx: ReportContext, target: str) -> pd.DataFrame:
    """The cells.csv of the target's sweep-table artifact (empty when it is missing)."""
    tables = [r for r in ctx.found.get(target, {}).values() if r.stage == "sweep-table"]
    if not tables:
        return pd.DataFrame(
            columns=["dataset", "cql_lambda", "rollout_length", "final_score", "key"]
        )
    return pd.read_csv(tables[0].file("cells_csv")).drop_duplicates("key")


def _mean_score(cells: pd.DataFrame, dataset: str, lam: float | None, h: int | None):
    sel = cells[cells.dataset == dataset]
    if lam is not None:
        sel = sel[np.isclose(sel.cql_lambda.astype(float), lam)]
    if h is not None:
        sel = sel[sel.rollout_length.astype(int) == h]
    scores = sel.final_score.dropna().to_numpy(float)
    return (rounded(scores.mean()), len(scores)) if len(scores) else (None, 0)


def table5_section(ctx: ReportContext) -> Section:
    cells = sweep_cells(ctx, "table5")
    tables: dict = {"ours": {}, "paper": {}}
    head = ["dataset", *(f"λ={lam:g} H={h}" for lam, h in paper.TABLE5_CELLS)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    latex = [
        r"\begin{tabular}{l" + "c" * 4 + "}",
        r"\toprule",
        " & ".join(h.replace("λ", r"$\lambda$") for h in head) + r" \\",
        r"\midrule",
    ]
    for d in paper.DATASETS:
        row = []
        for lam, h in paper.TABLE5_CELLS:
            mean, n = _mean_score(cells, d, lam, h)
            tables["ours"].setdefault(d, {})[f"{lam:g},{h}"] = mean
            tables["paper"].setdefault(d, {})[f"{lam:g},{h}"] = paper.TABLE5[d][(lam, h)]
            row.append(f"{fmt(mean)} / {fmt(paper.TABLE5[d][(lam, h)], 2)}")
        lines.append("| " + " | ".join([d, *row]) + " |")
        latex.append(" & ".join([d, *row]) + r" \\")
    latex += [r"\bottomrule", r"\end{tabular}", ""]
    md = (
        "Each cell: ours (mean over seeds) / the paper's (printed with two decimals).\n\n"
        + "\n".join(lines)
        + "\n"
        + ctx.missing_note("table5")
        + artifact_list(ctx.found.get("table5", {}).values())
    )
    keys = sorted(cells.key) if len(cells) else []
    return Section("Table 5: λ × H", md, {"table5": "\n".join(latex)}, tables, {"keys": keys})


def table44_section(ctx: ReportContext) -> Section:
    cells = sweep_cells(ctx, "table44")
    tables: dict = {"ours_lambda": {}, "ours_horizon": {}, "paper_lambda": {}, "paper_horizon": {}}
    head = [
        "dataset",
        "H",
        *(f"λ={x:g}" for x in paper.TABLE44_LAMBDAS),
        "λ",
        *(f"H={h}" for h in paper.TABLE44_HORIZONS),
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    latex = [
        r"\begin{tabular}{l" + "c" * (len(head) - 1) + "}",
        r"\toprule",
        " & ".join(h.replace("λ", r"$\lambda$") for h in head) + r" \\",
        r"\midrule",
    ]
    for d in paper.DATASETS:
        h_fixed, by_lam = paper.TABLE44_LAMBDA[d]
        lam_fixed, by_h = paper.TABLE44_HORIZON[d]
        row = [d, str(h_fixed)]
        for lam in paper.TABLE44_LAMBDAS:
            mean, _ = _mean_score(cells, d, lam, h_fixed)
            tables["ours_lambda"].setdefault(d, {})[f"{lam:g}"] = mean
            tables["paper_lambda"].setdefault(d, {})[f"{lam:g}"] = by_lam[lam]
            row.append(f"{fmt(mean)} / {fmt(by_lam[lam])}")
        row.append(f"{lam_fixed:g}")
        for h in paper.TABLE44_HORIZONS:
            mean, _ = _mean_score(cells, d, lam_fixed, h)
            tables["ours_horizon"].setdefault(d, {})[str(h)] = mean
            tables["paper_horizon"].setdefault(d, {})[str(h)] = by_h[h]
            row.append(f"{fmt(mean)} / {fmt(by_h[h])}")
        lines.append("| " + " | ".join(row) + " |")
        latex.append(" & ".join(row) + r" \\")
    latex += [r"\bottomrule", r"\end{tabular}", ""]
    md = (
        "λ at the dataset's H, and H at the dataset's λ (paper §5.1). Each cell: ours (mean "
        "over seeds) / the paper's.\n\n"
        + "\n".join(lines)
        + "\n"
        + ctx.missing_note("table44")
        + artifact_list(ctx.found.get("table44", {}).values())
    )
    return Section("Table 44: λ and H analyses", md, {"table44": "\n".join(latex)}, tables)


# -- cost -----------------------------------------------------------------------------------
def cost_section(ctx: ReportContext) -> Section:
    """Wall time of model training and of policy learning per method and env, from the
    manifests (the last build segment of each artifact)."""
    found = ctx.found.get("cost", {})
    runs = policy_rows(found)
    model_wall = {
        ref.key: ref.manifest.get("timing", {}).get("wall_s")
        for ref in found.values()
        if ref.stage == "fit-model"
    }
    runs["model_wall_s"] = runs.model_key.map(model_wall)
    runs["env"] = runs.dataset.str.split("-").str[0]
    tables: dict = {"ours": {}, "paper": {m: dict(v) for m, v in paper.COST.items()}}
    recomputed = {m: rounded(np.mean(list(v.values())), 1) for m, v in paper.COST.items()}
    rows = []  # [method, walker2d, hopper, halfcheetah, average, average recomputed, source]
    for algo in ALGOS:
        values = []
        for env in paper.COST_ENVS:
            sel = runs[(runs.algo == algo) & (runs.env == env)].dropna(subset=["wall_s"])
            total = (sel.wall_s + sel.model_wall_s.fillna(0)).to_numpy(float)
            values.append(rounded(total.mean()) if len(total) else None)
        avg = rounded(np.mean(values)) if None not in values else None
        tables["ours"][ALGO_NAMES[algo]] = {**dict(zip(paper.COST_ENVS, values)), "average": avg}
        rows.append([ALGO_NAMES[algo], *map(fmt, values), fmt(avg), "", "ours"])
    for method, by_env in paper.COST.items():
        rows.append(
            [
                method,
                *(fmt(by_env[e]) for e in paper.COST_ENVS),
                fmt(paper.COST_PRINTED_AVERAGE[method]),
                fmt(recomputed[method]),
                "paper",
            ]
        )
    tables["paper_printed_average"] = dict(paper.COST_PRINTED_AVERAGE)
    tables["paper_recomputed_average"] = recomputed
    ours_d, ours_c = tables["ours"]["DOMAIN"]["average"], tables["ours"]["COMBO"]["average"]
    printed = paper.COST_PRINTED_AVERAGE
    tables["ratio_domain_combo"] = {
        "ours": rounded(ours_d / ours_c, 2) if ours_d and ours_c else None,
        "paper_printed": rounded(printed["DOMAIN"] / printed["COMBO"], 2),
        "paper_recomputed": rounded(recomputed["DOMAIN"] / recomputed["COMBO"], 2),
    }
    r = tables["ratio_domain_combo"]
    ratio = [fmt(r["ours"], 2), fmt(r["paper_printed"], 2), fmt(r["paper_recomputed"], 2)]
    rows.append(["DOMAIN / COMBO", "", "", "", ratio[0], "", "ours"])
    rows.append(["DOMAIN / COMBO", "", "", "", ratio[1], ratio[2], "paper"])
    head = ["method", *paper.COST_ENVS, "average", "paper: average of its cells", "source"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    differs = [m for m in paper.COST if recomputed[m] != printed[m]]
    md = [
        "Seconds per run: model training (fit-model) + policy learning (train-policy), mean "
        "over the env's datasets and seeds, from each artifact's manifest (this machine and "
        "its load, one thread per run unless the manifests say otherwise; a resumed run "
        "counts only its last segment). The paper's numbers are from its own hardware. For "
        "ours, 'average' is the mean over envs; the ratio row compares averages.",
        "",
        *lines,
        "",
    ]
    if differs:
        md.append(
            "The paper's printed averages differ from the means of its cells for "
            + ", ".join(f"{m} (printed {printed[m]}, recomputed {recomputed[m]})" for m in differs)
            + "."
        )
    md.append(ctx.missing_note("cost"))
    md.append(artifact_list(found.values()))
    latex = [
        r"\begin{tabular}{l" + "c" * (len(head) - 1) + "}",
        r"\toprule",
        " & ".join(head) + r" \\",
        r"\midrule",
        *(" & ".join(row) + r" \\" for row in rows),
        r"\bottomrule",
        r"\end{tabular}",
        "",
    ]
    return Section("Cost table: wall time", "\n".join(md), {"cost": "\n".join(latex)}, tables)


# -- figures --------------------------------------------------------------------------------
def fig4_section(ctx: ReportContext) -> Section:
    found = {n: r for n, r in ctx.found.get("fig4", {}).items() if r.stage == "eval-model-error"}
    if not found:
        return Section("Fig. 4: cumulative model error", MISSING + ctx.missing_note("fig4"))
    fig = Figure(figsize=(12, 3.4))
    axes = fig.subplots(1, 3)
    tables = {}
    for ax, env in zip(axes, paper.ENVS):
        for _, ref in sorted(found.items()):
            data = ref.manifest.get("dataset") or {}
            if data.get("env") != env:
                continue
            rows = pd.read_csv(ref.file("table"))
            ax.errorbar(
                rows.horizon,
                rows["mean"],
                yerr=rows["std"],
                marker="o",
                capsize=3,
                label=data.get("level"),
            )
            tables[f"{env}-{data.get('level')}"] = {
                str(int(h)): rounded(m, 4) for h, m in zip(rows.horizon, rows["mean"])
            }
        ax.set(
            xlabel="rollout length H", ylabel="cumulative state error (L2)", yscale="log", title=env
        )
        ax.set_xticks([1, 3, 5, 7])
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, title="± std over starts", title_fontsize=6)
    fig.tight_layout()
    files = save_png_svg(fig, ctx.out / "fig4")
    keys = ", ".join(f"`{r.key}`" for r in found.values())
    md = f"![Fig. 4](fig4.png)\n\nFrom eval-model-error artifacts {keys}.\n" + ctx.missing_note(
        "fig4"
    )
    return Section("Fig. 4: cumulative model error", md, {}, {}, {"files": files, "mean": tables})


def fig6_section(ctx: ReportContext) -> Section:
    found = ctx.found.get("fig6", {})
    by_stage = {r.stage: r for r in found.values()}
    parts, copied = [], []
    for stage, output, name in (
        ("plot-toy-data", "figure", "fig6a.png"),
        ("plot-toy-model", "figure", "fig6b.png"),
        ("toy-q-analysis", "fig6c", "fig6c.png"),
        ("toy-q-analysis", "fig6d", "fig6d.png"),
    ):
        ref = by_stage.get(stage)
        if ref is None:
            parts.append(f"- {name}: {MISSING}")
            continue
        shutil.copyfile(ref.file(output), ctx.out / name)
        copied.append(name)
        parts.append(f"![{name}]({name}) (from `{ref.stage}/{ref.key}`)")
    tables, lines = {}, []
    analysis = by_stage.get("toy-q-analysis")
    if analysis is not None:
        claims = json.loads(analysis.file("claims").read_text())
        for algo in ("domain", "combo"):
            c = claims[algo]
            tables[algo] = {
                "q_accurate_mean": rounded(c["mean_q_accurate_in_distribution_mean"], 2),
                "q_accurate_std": rounded(c["mean_q_accurate_in_distribution_std"], 2),
            }
            lines.append(
                f"| {ALGO_NAMES[algo]} | {fmt(tables[algo]['q_accurate_mean'], 2)} ± "
                f"{fmt(tables[algo]['q_accurate_std'], 2)} |"
            )
    md = "\n\n".join(parts)
    if analysis is not None:
        inside = claims["model_data_error_inside_mean"]
        outside = claims["model_data_error_outside_mean"]
        tables["domain_less_conservative"] = bool(claims["domain_less_conservative"])
        tables["model_error_inside"] = rounded(inside, 4)
        tables["model_error_outside"] = rounded(outside, 4)
        held = "holds" if claims["domain_less_conservative"] else "does NOT hold"
        md += (
            f"\n\nThe paper's toy claims, as these runs measured them (means of seeds, no "
            f"interval; `domain-pipe repro toy-ablation` tests them with 5 seeds per variant):"
            f"\n\n- DOMAIN's Q on accurate in-distribution actions is higher than COMBO's: "
            f"{held};\n- the model is more accurate inside the behaviour region: "
            f"{'holds' if inside < outside else 'does NOT hold'} (mean error "
            f"{fmt(inside, 4)} inside, {fmt(outside, 4)} outside)."
        )
    if lines:
        md += (
            "\n\nMean Q(0, a) over the actions the model gets most right (seeds: mean ± std):"
            "\n\n| method | Q accurate |\n|---|---|\n" + "\n".join(lines)
        )
    return Section(
        "Fig. 6: the toy MDP", md + "\n" + ctx.missing_note("fig6"), {}, tables, {"files": copied}
    )


def fig7_section(ctx: ReportContext) -> Section:
    """Learning curves: one panel per dataset, one line per method, mean ± std over seeds."""
    found = {n: r for n, r in ctx.found.get("fig7", {}).items() if r.stage == "train-policy"}
    runs = policy_rows(found)
    if runs.empty:
        return Section("Fig. 7: learning curves", MISSING + ctx.missing_note("fig7"))
    fig = Figure(figsize=(12, 9))
    axes = fig.subplots(3, 3)
    for ax, dataset in zip(axes.ravel(), paper.DATASETS):
        for algo in ALGOS:
            sel = runs[(runs.dataset == dataset) & (runs.algo == algo)]
            curves = [_curve(found[n]) for n in sel.node]
            curves = [c for c in curves if len(c)]
            if not curves:
                continue
            steps, mean, std = _mean_curve(curves)
            ax.plot(steps, mean, label=f"{ALGO_NAMES[algo]} ({len(curves)})")
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2, linewidth=0)
        ax.set_title(dataset, fontsize=9)
        ax.set(xlabel="gradient step", ylabel="normalised score")
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, title="mean ± std (seeds)", title_fontsize=6)
    fig.tight_layout()
    files = save_png_svg(fig, ctx.out / "fig7")
    md = (
        "![Fig. 7](fig7.png)\n\nFrom the `eval.jsonl` of Table 2's train-policy artifacts; "
        "the shaded band is ± std over seeds.\n" + ctx.missing_note("fig7")
    )
    return Section("Fig. 7: learning curves", md, {}, {}, {"files": files})


def _curve(ref: ArtifactRef) -> pd.DataFrame:
    records = [json.loads(line) for line in ref.file("eval_log").read_text().splitlines() if line]
    frame = pd.DataFrame(records)
    if frame.empty or "normalized_score" not in frame:
        return pd.DataFrame()
    return frame[["step", "normalized_score"]].dropna()


def _mean_curve(curves: list[pd.DataFrame]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over seeds at the steps every curve has."""
    steps = sorted(set.intersection(*(set(c.step) for c in curves)))
    values = np.array([[c.set_index("step").normalized_score[s] for s in steps] for c in curves])
    return np.array(steps, float), values.mean(axis=0), values.std(axis=0)


def fig8_section(ctx: ReportContext) -> Section:
    tables = [r for r in ctx.found.get("fig8", {}).values() if r.stage == "robustness"]
    if not tables:
        return Section("Fig. 8: robustness", MISSING + ctx.missing_note("fig8"))
    ref = tables[0]
    for output, name in (("figure_png", "fig8.png"), ("figure_svg", "fig8.svg")):
        shutil.copyfile(ref.file(output), ctx.out / name)
    md = (
        f"![Fig. 8](fig8.png)\n\nFrom `robustness/{ref.key}` (normalised scores; each cell "
        f"its own eval-robustness artifact).\n\n"
        + ref.file("table").read_text()
        + ctx.missing_note("fig8")
    )
    return Section("Fig. 8: robustness", md, {}, {}, {"files": ["fig8.png", "fig8.svg"]})


def artifact_list(refs) -> str:
    """A collapsed Markdown list of the artifacts a section came from."""
    refs = sorted({(r.stage, r.key) for r in refs})
    if not refs:
        return ""
    items = "\n".join(f"- `{stage}/{key}`" for stage, key in refs)
    return f"\n<details><summary>{len(refs)} artifact(s)</summary>\n\n{items}\n\n</details>\n"


def toy_ablation_section(ctx: ReportContext) -> Section:
    """The toy claims tested (5 seeds per variant, bootstrap intervals, verdicts): the
    toy-ablation artifact's table, its files copied under ``ablation/``."""
    tables = [r for r in ctx.found.get("toy-ablation", {}).values() if r.stage == "toy-ablation"]
    if not tables:
        return Section(
            "The toy claims tested (ablation)", MISSING + ctx.missing_note("toy-ablation")
        )
    ref = tables[0]
    (ctx.out / "ablation").mkdir(exist_ok=True)
    names = {
        "runs": "ablation_runs.csv",
        "summary": "ablation.csv",
        "claims": "claims.json",
        "table": "ablation.md",
    }
    for output, name in names.items():
        shutil.copyfile(ref.file(output), ctx.out / "ablation" / name)
    md = (
        f"From `toy-ablation/{ref.key}` (files in `ablation/`; docs/design.md §6.4 says what "
        "each variant changes).\n\n" + ref.file("table").read_text()
    )
    return Section(
        "The toy claims tested (ablation)",
        md,
        {},
        {},
        {"files": [f"ablation/{n}" for n in names.values()]},
    )


# -- the whole report -----------------------------------------------------------------------
SECTIONS = (
    ("table2", table2_section),
    ("rliable", rliable_section),
    ("table5", table5_section),
    ("table44", table44_section),
    ("cost", cost_section),
    ("fig4", fig4_section),
    ("fig6", fig6_section),
    ("toy-ablation", toy_ablation_section),
    ("fig7", fig7_section),
    ("fig8", fig8_section),
)


def build_report(ctx: ReportContext) -> dict:
    """Write README.md, the figures, tables/*.tex and results.json into ``ctx.out``.

    Returns: results.json's content.
    """
    (ctx.out / "tables").mkdir(parents=True, exist_ok=True)
    sections = {name: make(ctx) for name, make in SECTIONS}
    body = [f"# Report ({ctx.profile} profile)", ""]
    missing = {t: len(n) for t, n in ctx.missing.items() if n}
    if missing:
        body.append(
            "Missing artifacts (build each with `domain-pipe repro TARGET --profile "
            f"{ctx.profile}`): " + ", ".join(f"{t} {n}" for t, n in missing.items()) + "."
        )
        body.append("")
    for section in sections.values():
        body += [f"## {section.title}", "", section.markdown, ""]
        for stem, latex in section.latex.items():
            (ctx.out / "tables" / f"{stem}.tex").write_text(latex)
    (ctx.out / "README.md").write_text("\n".join(body))
    results = {
        "profile": ctx.profile,
        "missing": {t: list(n) for t, n in ctx.missing.items()},
        "tables": {name: s.tables for name, s in sections.items() if s.tables},
        "extra": {name: s.extra for name, s in sections.items() if s.extra},
        "source": "Liu et al., DOMAIN (arXiv:2309.08925), Tables 2, 5, 44 and the cost table",
    }
    (ctx.out / "results.json").write_text(json.dumps(results, indent=2, default=_plain))
    return results


def _plain(value):
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    raise TypeError(f"not JSON: {type(value).__name__}")
