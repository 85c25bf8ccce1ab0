"""The report's one table model: a Table prints as a Markdown pipe table with one rule line, as
a booktabs tabular with LaTeX's specials escaped, and as JSON that reads back to the same
Table."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from domain_pipe.report.tables import (
    MISSING,
    Table,
    from_json,
    latex_escape,
    to_json,
    to_latex,
    to_markdown,
)


def _table() -> Table:
    return Table(
        key="demo",
        header=["method", "score", "runs", "note"],
        rows=[
            ["DOMAIN", 12.346, 5, "a & b"],
            ["COMBO_v2", None, 3, "100% #1"],
            ["P(A > B)", 0.5, 0, "7.10 ± 0.30"],
        ],
        notes=["Scores: mean over seeds.", "λ is the penalty's weight."],
        title="Demo table",
        digits=2,
        breaks=[2],
    )


def test_markdown_has_one_rule_line_and_the_notes_after_the_table():
    text = to_markdown(_table())
    lines = text.splitlines()
    assert lines[0] == "| method | score | runs | note |"
    assert [line for line in lines if re.fullmatch(r"\|(-+\|)+", line)] == ["|---|---|---|---|"]
    assert lines[2] == "| DOMAIN | 12.35 | 5 | a & b |"
    assert lines[3] == f"| COMBO_v2 | {MISSING} | 3 | 100% #1 |"  # None reads as missing
    assert text.endswith("\n\nScores: mean over seeds.\n\nλ is the penalty's weight.")


def test_markdown_escapes_a_pipe_in_a_cell():
    table = Table("pipe", ["a", "b"], [["x|y", "z"]])
    assert "| x\\|y | z |" in to_markdown(table)


def test_latex_is_booktabs_with_its_specials_escaped():
    text = to_latex(_table())
    lines = text.splitlines()
    assert lines[0] == "% Demo table"
    assert lines[1] == r"\begin{tabular}{lccc}"
    assert [text.count(rule) for rule in (r"\toprule", r"\midrule", r"\bottomrule")] == [1, 2, 1]
    assert lines.index(r"\toprule") < lines.index(r"\bottomrule")
    assert r"DOMAIN & 12.35 & 5 & a \& b \\" in lines
    assert rf"COMBO\_v2 & {MISSING} & 3 & 100\% \#1 \\" in lines
    # the break: a \midrule above row 2, which has its > and ± in math mode
    assert lines[lines.index(r"P(A $>$ B) & 0.50 & 0 & 7.10 $\pm$ 0.30 \\") - 1] == r"\midrule"
    assert lines[-3:] == [
        r"\end{tabular}",
        "% Scores: mean over seeds.",
        "% λ is the penalty's weight.",
    ]
    assert text.endswith("\n")


@pytest.mark.parametrize(
    ("raw", "escaped"),
    [
        ("a & b", r"a \& b"),
        ("50%", r"50\%"),
        ("a_b", r"a\_b"),
        ("#1", r"\#1"),
        ("$5", r"\$5"),
        ("{x}", r"\{x\}"),
        ("λ=0.5", r"$\lambda$=0.5"),
        ("1 ± 2", r"1 $\pm$ 2"),
        ("3 × 4", r"3 $\times$ 4"),
        (r"a\b", r"a\textbackslash{}b"),
    ],
)
def test_latex_escape(raw, escaped):
    assert latex_escape(raw) == escaped


def test_every_cell_type_prints_identically_in_both_formats():
    table = Table(
        "types", ["a", "b", "c", "d", "e"], [["x", 3, 1.24, np.float64(2.0), None]], digits=1
    )
    row = "| x | 3 | 1.2 | 2.0 | missing |"
    assert row in to_markdown(table)
    assert r"x & 3 & 1.2 & 2.0 & missing \\" in to_latex(table)


def test_json_round_trip(tmp_path: Path):
    table = _table()
    data = to_json(table)
    assert data["rows"][0] == ["DOMAIN", 12.35, 5, "a & b"]  # rounded as printed
    assert data["rows"][1][1] is None
    path = tmp_path / "t.json"
    path.write_text(json.dumps(data))
    back = from_json(json.loads(path.read_text()))
    assert to_markdown(back) == to_markdown(table) and to_latex(back) == to_latex(table)
    assert to_json(back) == data
    rounded_cells = Table(**{**vars(table), "rows": data["rows"]})
    assert back == rounded_cells


def test_json_turns_numpy_and_non_finite_numbers_into_plain_values():
    table = Table("np", ["a", "b", "c"], [[np.int64(4), np.float64(1.26), float("nan")]])
    data = to_json(table)
    assert data["rows"] == [[4, 1.3, None]] and type(data["rows"][0][0]) is int
    json.dumps(data, allow_nan=False)
    assert "| 4 | 1.3 | missing |" in to_markdown(table)


def test_a_row_of_the_wrong_width_or_a_bad_break_is_refused():
    with pytest.raises(ValueError, match="row 1 has 1 cells, header 2"):
        Table("bad", ["a", "b"], [["x", "y"], ["z"]])
    with pytest.raises(ValueError, match="breaks"):
        Table("bad", ["a"], [["x"]], breaks=[1])
    with pytest.raises(TypeError, match="bool"):
        to_markdown(Table("bad", ["a"], [[True]]))
