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

from domain_pipe.report.cost_sections import cost_section
from domain_pipe.report.figure_sections import (
    fig4_section,
    fig6_section,
    fig7_section,
    fig8_section,
    toy_ablation_section,
)
from domain_pipe.report.mechanism_sections import mechanism_section
from domain_pipe.report.readings_sections import halfcheetah_readings_section, readings_section
from domain_pipe.report.section import Found, ReportContext, Section
from domain_pipe.report.summary import summary_lines
from domain_pipe.report.sweep_sections import table5_section, table44_section
from domain_pipe.report.table2_sections import rliable_section, table2_section
from domain_pipe.report.tables import to_json, to_latex

__all__ = ["Found", "ReportContext", "SECTIONS", "add_section", "build_report"]

SECTIONS = (  # (name in results.json, builder, the target that builds it), in the README's order
    ("table2", table2_section, "table2"),
    ("rliable", rliable_section, "table2"),
    ("readings-halfcheetah", halfcheetah_readings_section, "readings-halfcheetah"),
    ("mechanism", mechanism_section, "mechanism"),
    ("readings", readings_section, "readings-hopper"),
    ("table5", table5_section, "table5"),
    ("table44", table44_section, "table44"),
    ("cost", cost_section, "cost"),
    ("fig4", fig4_section, "fig4"),
    ("fig6", fig6_section, "fig6"),
    ("toy-ablation", toy_ablation_section, "toy-ablation"),
    ("fig7", fig7_section, "fig7"),
    ("fig8", fig8_section, "fig8"),
)
TARGETS = {name: target for name, _, target in SECTIONS}


def build_report(ctx: ReportContext) -> dict:
    """Write README.md, the figures, tables/*.tex and results.json into ``ctx.out``.

    Returns: results.json's content: ``tables`` (section -> the numbers its tables print),
    ``printed`` (table key -> the table as ``tables.to_json`` prints it), ``extra``, ``missing``.
    """
    (ctx.out / "tables").mkdir(parents=True, exist_ok=True)
    sections: dict[str, Section] = {name: make(ctx) for name, make, _ in SECTIONS}
    (ctx.out / "README.md").write_text(_readme(ctx, sections))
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


def _readme(ctx: ReportContext, sections: dict[str, Section]) -> str:
    """The README: a summary (a sentence per built section, ``summary.py``), each built section
    under its heading, then "Not built here": the sections with nothing built and the targets
    still missing artifacts, each with the command that builds it."""
    body = [f"# Report ({ctx.profile} profile)", "", "## Summary", ""]
    body += [*summary_lines(ctx, sections), ""]
    for section in sections.values():
        if section.built:
            body += [f"## {section.title}", "", section.markdown, ""]
    body += not_built(ctx, sections)
    return "\n".join(body)


def not_built(ctx: ReportContext, sections: dict[str, Section]) -> list[str]:
    """The "Not built here" section's lines ([] when everything is built)."""
    command = "`domain-pipe repro {} --profile " + ctx.profile + "`"
    empty = [(s.title, TARGETS[n]) for n, s in sections.items() if not s.built]
    shown = {TARGETS[n] for n, s in sections.items() if s.built}
    partial = {t: len(nodes) for t, nodes in ctx.missing.items() if nodes and t in shown}
    if not (empty or partial):
        return []
    lines = ["## Not built here", ""]
    for title, target in empty:
        count = len(ctx.missing.get(target, []))
        lines.append(
            f"- {title}: {command.format(target)}"
            + (f" ({count} artifact(s) to build)" if count else "")
        )
    if partial:
        lines += [
            "",
            "Still missing in the sections above (each section says which of its cells): "
            + "; ".join(f"{t} {n} artifact(s), {command.format(t)}" for t, n in partial.items())
            + ".",
        ]
    return [*lines, ""]


def add_section(readme: str, label: str, markdown: str, sentence: str) -> str:
    """``readme`` with one more section (``markdown``, starting at its ``## `` heading) before
    "Not built here" (else at the end) and its summary bullet (``label``: ``sentence``) before
    the summary's "Not built here" bullet (else after its last bullet)."""
    cut = readme.find("\n## Not built here\n")
    if cut < 0:
        readme = readme.rstrip("\n") + "\n\n\n" + markdown
    else:
        readme = readme[: cut + 1] + markdown.rstrip("\n") + "\n\n" + readme[cut + 1 :]
    lines = readme.split("\n")
    start = lines.index("## Summary") if "## Summary" in lines else None
    if start is None:
        return readme
    end = start + 2
    while end < len(lines) and lines[end].startswith("- "):
        end += 1
    at = end - 1 if lines[end - 1].startswith("- Not built here") else end
    lines.insert(at, f"- **{label}**: {sentence}")
    return "\n".join(lines)


def _plain(value):
    """numpy scalars as JSON numbers (json.dumps' ``default``)."""
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    raise TypeError(f"not JSON: {type(value).__name__}")
