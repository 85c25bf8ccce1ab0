"""The cost table (wall time of model training and policy learning per method and env, from
the manifests) and the evidence build's core time against its budget."""

from __future__ import annotations

import numpy as np

from domain_pipe.agents.model_based_config import ALGOS, METHOD_NAMES
from domain_pipe.report import paper_numbers as paper
from domain_pipe.report.section import ReportContext, Section, artifact_list, policy_rows
from domain_pipe.report.tables import Table, fmt, rounded, to_markdown
from domain_pipe.store.store import ArtifactRef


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
