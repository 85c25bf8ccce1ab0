"""The report's figure sections: Figs. 4, 6, 7 and 8 and the toy ablation.

Figs. 4 and 7 are drawn here from artifact tables; Figs. 6 and 8 and the ablation's files are
copied from the artifacts that drew them.
"""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from domain_pipe.agents.model_based_config import ALGO_NAMES, METHOD_NAMES, METHODS
from domain_pipe.report import paper_numbers as paper
from domain_pipe.report.figures import save_png_svg
from domain_pipe.report.flattening import read_curve
from domain_pipe.report.section import ReportContext, Section, policy_rows
from domain_pipe.report.tables import MISSING, Table, fmt, rounded, to_markdown
from domain_pipe.store.store import ArtifactRef


def fig4_section(ctx: ReportContext) -> Section:
    """Cumulative model error over H per env, one line per data level; ``extra["mean"]`` is
    ``{env-level: {H: mean error}}``."""
    title = "Fig. 4: cumulative model error"
    found = {n: r for n, r in ctx.found.get("fig4", {}).items() if r.stage == "eval-model-error"}
    if not found:
        return Section(title, MISSING + ctx.missing_note("fig4"), built=False)
    fig = Figure(figsize=(12, 3.4))
    axes = fig.subplots(1, 3)
    means = {}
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
            means[f"{env}-{data.get('level')}"] = {
                str(int(h)): rounded(m, 4) for h, m in zip(rows.horizon, rows["mean"])
            }
        ax.set(
            xlabel="rollout length H", ylabel="cumulative state error (L2)", yscale="log", title=env
        )
        ax.set_xticks([1, 3, 5, 7])
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, title="± std over starts", title_fontsize=6)
        else:
            ax.text(0.5, 0.5, "missing", ha="center", va="center", transform=ax.transAxes,
                    color="0.5", fontsize=12)  # fmt: skip
    starts = sorted({str((r.manifest.get("params") or {}).get("starts")) for r in found.values()})
    fig.suptitle(
        f"model error of each level's ensemble; profile {ctx.profile} · {'/'.join(starts)} "
        "start states per point (n of each error bar)",
        fontsize=9,
    )
    fig.tight_layout()
    files = save_png_svg(fig, ctx.out / "fig4")
    keys = ", ".join(f"`{r.key}`" for r in found.values())
    md = f"![Fig. 4](fig4.png)\n\nFrom eval-model-error artifacts {keys}.\n" + ctx.missing_note(
        "fig4"
    )
    return Section(title, md, extra={"files": files, "mean": means})


FIG6_PANELS = (  # (stage, output, copied as)
    ("plot-toy-data", "figure", "fig6a.png"),
    ("plot-toy-model", "figure", "fig6b.png"),
    ("toy-q-analysis", "fig6c", "fig6c.png"),
    ("toy-q-analysis", "fig6d", "fig6d.png"),
)


def fig6_section(ctx: ReportContext) -> Section:
    """The toy MDP's four panels (copied), and the toy claims as toy-q-analysis measured them."""
    by_stage = {r.stage: r for r in ctx.found.get("fig6", {}).values()}
    parts, copied = [], []
    for stage, output, name in FIG6_PANELS:
        ref = by_stage.get(stage)
        if ref is None:
            parts.append(f"- {name}: {MISSING}")
            continue
        shutil.copyfile(ref.file(output), ctx.out / name)
        copied.append(name)
        parts.append(f"![{name}]({name}) (from `{ref.stage}/{ref.key}`)")
    md, tables, numbers = "\n\n".join(parts), [], {}
    analysis = by_stage.get("toy-q-analysis")
    if analysis is not None:
        text, table, numbers = _toy_claims(json.loads(analysis.file("claims").read_text()))
        md += text
        tables.append(table)
    md += "\n" + ctx.missing_note("fig6")
    built = bool(copied) or analysis is not None
    extra = {"files": copied, "seeds": _toy_seeds(analysis)}
    return Section("Fig. 6: the toy MDP", md, tables, numbers, extra, built=built)


def _toy_seeds(ref: ArtifactRef | None) -> dict[str, int]:
    """variant -> how many seeds' policies an artifact read (its inputs ``policy_VARIANT_sN``
    or ``run_VARIANT-sN``); {} for None."""
    seeds: dict[str, int] = {}
    for name in (ref.manifest.get("inputs") or {}) if ref is not None else ():
        match = re.fullmatch(r"(?:policy|run)_(.+)[-_]s\d+", name)
        if match:
            seeds[match[1]] = seeds.get(match[1], 0) + 1
    return seeds


def _toy_claims(claims: dict) -> tuple[str, Table, dict]:
    """The claims' Markdown (the two verdicts, then the Q table), that table and its numbers."""
    numbers: dict = {}
    rows = []
    for algo in ("domain", "combo"):
        c = claims[algo]
        numbers[algo] = {
            "q_accurate_mean": rounded(c["mean_q_accurate_in_distribution_mean"], 2),
            "q_accurate_std": rounded(c["mean_q_accurate_in_distribution_std"], 2),
        }
        q = numbers[algo]
        rows.append(
            [ALGO_NAMES[algo], f"{fmt(q['q_accurate_mean'], 2)} ± {fmt(q['q_accurate_std'], 2)}"]
        )
    inside = claims["model_data_error_inside_mean"]
    outside = claims["model_data_error_outside_mean"]
    numbers["domain_less_conservative"] = bool(claims["domain_less_conservative"])
    numbers["model_error_inside"] = rounded(inside, 4)
    numbers["model_error_outside"] = rounded(outside, 4)
    held = "holds" if claims["domain_less_conservative"] else "does NOT hold"
    table = Table(
        "fig6_q", ["method", "Q accurate"], rows, title="Fig. 6: Q on accurate actions", tex=False
    )
    text = (
        f"\n\nThe paper's toy claims, as these runs measured them (means of seeds, no "
        f"interval; `domain-pipe repro toy-ablation` tests them with 5 seeds per variant):"
        f"\n\n- DOMAIN's Q on accurate in-distribution actions is higher than COMBO's: "
        f"{held};\n- the model is more accurate inside the behaviour region: "
        f"{'holds' if inside < outside else 'does NOT hold'} (mean error "
        f"{fmt(inside, 4)} inside, {fmt(outside, 4)} outside)."
        "\n\nMean Q(0, a) over the actions the model gets most right (seeds: mean ± std):"
        "\n\n" + to_markdown(table)
    )
    return text, table, numbers


def fig7_section(ctx: ReportContext) -> Section:
    """Learning curves of Table 2's train-policy runs (``fig7_figure``), as PNG and SVG."""
    title = "Fig. 7: learning curves"
    found = {n: r for n, r in ctx.found.get("fig7", {}).items() if r.stage == "train-policy"}
    ran = [d for d in paper.DATASETS if d in set(policy_rows(found).dataset)]
    if not ran:
        return Section(title, MISSING + ctx.missing_note("fig7"), built=False)
    files = save_png_svg(fig7_figure(found, ctx.profile), ctx.out / "fig7")
    files += save_png_svg(fig7_figure(found, ctx.profile, ran), ctx.out / "fig7-ran")
    empty = len(paper.DATASETS) - len(ran)
    md = (
        f"![Fig. 7, the datasets with runs](fig7-ran.png)\n\nThe {len(ran)} dataset(s) with "
        f"runs ({', '.join(ran)}), from the `eval.jsonl` of Table 2's train-policy artifacts "
        f"({budget_of(found.values(), ctx.profile)}); the shaded band is ± 1 sample std over "
        "seeds (drawn where n ≥ 2), the dashed line the behaviour data's score. The full "
        f"figure, the paper's {len(paper.DATASETS)} datasets: [fig7.png](fig7.png) ({empty} of "
        f"its {len(paper.DATASETS)} panels empty, no runs).\n" + ctx.missing_note("fig7")
    )
    return Section(title, md, extra={"files": files, "datasets": ran})


def fig7_figure(
    found: dict[str, ArtifactRef], profile: str, datasets: list[str] | None = None
) -> Figure:
    """Fig. 7: one panel per dataset, one line per method, the mean over seeds with a ±1
    sample-std band where n ≥ 2 (n in the legend), the behaviour data's score dashed where its
    manifest records it; every panel on the normalised 0–100 scale
    (widened to hold every value), a panel without runs labelled "missing", and the profile,
    budget, seeds and episodes in the title.

    Args:
        found: node -> train-policy artifact (its ``eval_log`` is read).
        datasets: the panels, in a row (default: the paper's nine, 3 × 3).
    """
    runs = policy_rows(found)
    if datasets is None:
        datasets, fig = paper.DATASETS, Figure(figsize=(12, 9.4))
        axes = fig.subplots(3, 3)
    else:
        fig = Figure(figsize=(4.6 * len(datasets), 3.8))
        axes = np.atleast_1d(fig.subplots(1, len(datasets)))
    colours = {m: f"C{i}" for i, m in enumerate(METHODS)}  # one colour per method, every panel
    for ax, dataset in zip(axes.ravel(), datasets):
        low, high, banded = 0.0, 100.0, False
        for method in METHODS:
            sel = runs[(runs.dataset == dataset) & (runs.method == method)]
            curves = [_curve(found[n]) for n in sel.node]
            curves = [c for c in curves if len(c)]
            if not curves:
                continue
            steps, mean, std = _mean_curve(curves)
            ax.plot(
                steps,
                mean,
                marker="o",
                markersize=2,
                color=colours[method],
                label=f"{METHOD_NAMES[method]} (n={len(curves)})",
            )
            if len(curves) > 1:
                ax.fill_between(
                    steps, mean - std, mean + std, color=colours[method], alpha=0.2, linewidth=0
                )
                banded = True
            band = np.concatenate([mean - np.nan_to_num(std), mean + np.nan_to_num(std)])
            low, high = min(low, float(band.min())), max(high, float(band.max()))
        behaviour = runs[runs.dataset == dataset].behaviour_score.dropna()
        if ax.lines and len(behaviour):  # the data's own level, what "learns beyond" means
            ax.axhline(float(behaviour.iloc[0]), color="0.35", linestyle="--", linewidth=1,
                       label=f"behaviour data ({behaviour.iloc[0]:.1f})")  # fmt: skip
        ax.set_title(dataset, fontsize=9)
        ax.set(xlabel="gradient step", ylabel="normalised score", ylim=(low - 2, high + 2))
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
        if ax.get_legend_handles_labels()[0]:
            legend = "mean ± sample std (n seeds)" if banded else "mean over n seeds"
            ax.legend(fontsize=7, title=legend, title_fontsize=6)
        else:
            ax.text(0.5, 0.5, "missing", ha="center", va="center", transform=ax.transAxes,
                    color="0.5", fontsize=12)  # fmt: skip
    fig.suptitle(f"normalised score over training; {budget_of(found.values(), profile)}",
                 fontsize=10)  # fmt: skip
    fig.tight_layout()
    return fig


def budget_of(refs, profile: str) -> str:
    """``profile cpu · 20000 steps · seeds 0,1,2 · 5 episodes per evaluation`` of some runs
    (each value as the set the runs hold)."""
    methods = [(r.manifest.get("params") or {}).get("method") or {} for r in refs]
    seeds = sorted({(r.manifest.get("params") or {}).get("seed") for r in refs}, key=str)

    def values(name: str) -> str:
        return "/".join(sorted({str(m.get(name)) for m in methods}))

    return (
        f"profile {profile} · {values('total_steps')} steps · seeds "
        f"{','.join(map(str, seeds))} · {values('eval_episodes')} episodes per evaluation"
    )


def _curve(ref: ArtifactRef) -> pd.DataFrame:
    """The run's (step, normalized_score) evaluations (``flattening.read_curve``); empty when
    its log has none."""
    curve = read_curve(ref)
    return pd.DataFrame(curve, columns=["step", "normalized_score"]) if curve else pd.DataFrame()


def _mean_curve(curves: list[pd.DataFrame]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps, mean and sample std (NaN for one curve) over seeds at the steps every curve has
    (each of shape (steps,))."""
    steps = sorted(set.intersection(*(set(c.step) for c in curves)))
    values = np.array([[c.set_index("step").normalized_score[s] for s in steps] for c in curves])
    std = values.std(axis=0, ddof=1) if len(curves) > 1 else np.full(len(steps), np.nan)
    return np.array(steps, float), values.mean(axis=0), std


def fig8_section(ctx: ReportContext) -> Section:
    """The robustness artifact's figure (copied) and its Markdown table."""
    title = "Fig. 8: robustness"
    tables = [r for r in ctx.found.get("fig8", {}).values() if r.stage == "robustness"]
    if not tables:
        return Section(title, MISSING + ctx.missing_note("fig8"), built=False)
    ref = tables[0]
    for output, name in (("figure_png", "fig8.png"), ("figure_svg", "fig8.svg")):
        shutil.copyfile(ref.file(output), ctx.out / name)
    md = (
        f"![Fig. 8](fig8.png)\n\nFrom `robustness/{ref.key}` (normalised scores; each cell "
        f"its own eval-robustness artifact).\n\n"
        + ref.file("table").read_text()
        + ctx.missing_note("fig8")
    )
    return Section(title, md, extra={"files": ["fig8.png", "fig8.svg"]})


ABLATION_FILES = {  # toy-ablation output -> its name under ablation/
    "runs": "ablation_runs.csv",
    "summary": "ablation.csv",
    "claims": "claims.json",
    "table": "ablation.md",
}


def toy_ablation_section(ctx: ReportContext) -> Section:
    """The toy claims tested (5 seeds per variant, Welch t intervals, verdicts): the
    toy-ablation artifact's table, its files copied under ``ablation/``."""
    title = "The toy claims tested (ablation)"
    found = [r for r in ctx.found.get("toy-ablation", {}).values() if r.stage == "toy-ablation"]
    if not found:
        return Section(title, MISSING + ctx.missing_note("toy-ablation"), built=False)
    ref = found[0]
    (ctx.out / "ablation").mkdir(exist_ok=True)
    for output, name in ABLATION_FILES.items():
        shutil.copyfile(ref.file(output), ctx.out / "ablation" / name)
    md = (
        f"From `toy-ablation/{ref.key}` (files in `ablation/`; docs/design.md §6.4 says what "
        "each variant changes).\n\n" + ref.file("table").read_text()
    )
    extra = {
        "files": [f"ablation/{n}" for n in ABLATION_FILES.values()],
        "seeds": _toy_seeds(ref),
    }
    return Section(title, md, extra=extra)
