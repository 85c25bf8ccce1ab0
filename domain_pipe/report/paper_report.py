"""The paper's tables and figures from store artifacts, beside the paper's own numbers.

``build_report`` takes the artifacts each report target reached (``Found``: target -> node ->
artifact) and the nodes still missing, and writes into a directory: ``README.md`` (every table
and figure, each with the artifact keys it came from), one PNG and SVG per figure, LaTeX
``booktabs`` tables (``tables/*.tex``) and ``results.json`` (every number shown). Each section
builds its tables once (``tables.Table``) and ``tables.py`` prints each as Markdown, LaTeX and
JSON, so a number in ``results.json["tables"]`` reads identically in the Markdown and the
LaTeX. Nothing is invented: a cell without artifacts says ``missing`` and the section names the
``repro`` command that builds it.
"""

from __future__ import annotations

import json

import numpy as np

from domain_pipe.report.figure_sections import (
    fig4_section,
    fig6_section,
    fig7_section,
    fig8_section,
    toy_ablation_section,
)
from domain_pipe.report.section import Found, ReportContext, Section
from domain_pipe.report.table_sections import (
    cost_section,
    halfcheetah_readings_section,
    readings_section,
    rliable_section,
    table2_section,
    table5_section,
    table44_section,
)
from domain_pipe.report.tables import to_json, to_latex

__all__ = ["Found", "ReportContext", "SECTIONS", "build_report"]

SECTIONS = (  # (name in results.json, builder), in the README's order
    ("table2", table2_section),
    ("rliable", rliable_section),
    ("readings-halfcheetah", halfcheetah_readings_section),
    ("readings", readings_section),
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

    Returns: results.json's content: ``tables`` (section -> the numbers its tables print),
    ``printed`` (table key -> the table as ``tables.to_json`` prints it), ``extra``, ``missing``.
    """
    (ctx.out / "tables").mkdir(parents=True, exist_ok=True)
    sections: dict[str, Section] = {name: make(ctx) for name, make in SECTIONS}
    (ctx.out / "README.md").write_text(_readme(ctx, sections.values()))
    for section in sections.values():
        for table in section.tables:
            if table.tex:
                (ctx.out / "tables" / f"{table.key}.tex").write_text(to_latex(table))
    results = {
        "profile": ctx.profile,
        "missing": {t: list(n) for t, n in ctx.missing.items()},
        "tables": {name: s.numbers for name, s in sections.items() if s.numbers},
        "printed": {t.key: to_json(t) for s in sections.values() for t in s.tables},
        "extra": {name: s.extra for name, s in sections.items() if s.extra},
        "source": "Liu et al., DOMAIN (arXiv:2309.08925), Tables 2, 5, 44 and the cost table",
    }
    (ctx.out / "results.json").write_text(json.dumps(results, indent=2, default=_plain))
    return results


def _readme(ctx: ReportContext, sections) -> str:
    """The README: the profile, what is missing, then each section under its heading."""
    body = [f"# Report ({ctx.profile} profile)", ""]
    missing = {t: len(n) for t, n in ctx.missing.items() if n}
    if missing:
        body.append(
            "Missing artifacts (build each with `domain-pipe repro TARGET --profile "
            f"{ctx.profile}`): " + ", ".join(f"{t} {n}" for t, n in missing.items()) + "."
        )
        body.append("")
    for section in sections:
        body += [f"## {section.title}", "", section.markdown, ""]
    return "\n".join(body)


def _plain(value):
    """numpy scalars as JSON numbers (json.dumps' ``default``)."""
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    raise TypeError(f"not JSON: {type(value).__name__}")
