"""The report's one table model and its one renderer: Markdown, booktabs LaTeX and JSON.

A section builds each table once as a ``Table``; ``to_markdown``, ``to_latex`` and ``to_json``
print that same object, so a number reads identically in ``README.md``, ``tables/*.tex`` and
``results.json``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from numbers import Integral, Real

Cell = str | int | float | None
MISSING = "missing"  # how a cell without artifacts reads

_LATEX = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "<": r"$<$",
    ">": r"$>$",
    "±": r"$\pm$",
    "×": r"$\times$",
    "λ": r"$\lambda$",
    "≈": r"$\approx$",
}


def fmt(x: float | None, digits: int = 1) -> str:
    """``x`` with ``digits`` decimals, or ``missing`` for None and non-finite values."""
    return MISSING if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def rounded(x: float | None, digits: int = 1) -> float | None:
    """``x`` rounded as ``fmt`` prints it (a float), or None."""
    return None if x is None or not math.isfinite(x) else round(float(x), digits)


@dataclass
class Table:
    """One table, as every format prints it.

    ``rows``: one list of ``len(header)`` cells per row; a str prints as is, an int as an
    integer, a float with ``digits`` decimals, None as ``missing``. ``breaks``: the row indices
    LaTeX draws a mid rule above. ``notes`` follow the table. ``tex``: whether the report
    writes ``tables/<key>.tex``.
    """

    key: str
    header: list[str]
    rows: list[list[Cell]]
    notes: list[str] = field(default_factory=list)
    title: str = ""
    digits: int = 1
    breaks: list[int] = field(default_factory=list)
    tex: bool = True

    def __post_init__(self) -> None:
        for i, row in enumerate(self.rows):
            if len(row) != len(self.header):
                raise ValueError(
                    f"table {self.key}: row {i} has {len(row)} cells, header {len(self.header)}"
                )
        if any(not 0 < b < len(self.rows) for b in self.breaks):
            raise ValueError(f"table {self.key}: breaks {self.breaks} outside 1..{len(self.rows)}")

    def text(self, cell: Cell) -> str:
        """A cell as plain text."""
        if cell is None or isinstance(cell, str):
            return MISSING if cell is None else cell
        if isinstance(cell, bool):
            raise TypeError(f"table {self.key}: a bool cell ({cell}) is not a number")
        if isinstance(cell, Integral):
            return str(int(cell))
        return fmt(float(cell), self.digits)


def latex_escape(text: str) -> str:
    """``text`` with LaTeX's specials escaped and ±, ×, λ, <, > in math mode."""
    return "".join(_LATEX.get(c, c) for c in text)


def to_markdown(table: Table) -> str:
    """A pipe table (one rule line under the header), then each note as a paragraph."""

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.replace("|", r"\|").replace("\n", " ") for c in cells) + " |"

    lines = [line(table.header), "|" + "---|" * len(table.header)]
    lines += [line([table.text(c) for c in row]) for row in table.rows]
    return "\n\n".join(["\n".join(lines), *table.notes])


def to_latex(table: Table) -> str:
    """A booktabs ``tabular`` (first column left, the rest centred), the title and notes as
    ``%`` comments around it."""

    def line(cells: list[str]) -> str:
        return " & ".join(latex_escape(c) for c in cells) + r" \\"

    lines = [f"% {table.title}"] if table.title else []
    lines += [
        r"\begin{tabular}{l" + "c" * (len(table.header) - 1) + "}",
        r"\toprule",
        line(table.header),
        r"\midrule",
    ]
    for i, row in enumerate(table.rows):
        if i in table.breaks:
            lines.append(r"\midrule")
        lines.append(line([table.text(c) for c in row]))
    lines += [r"\bottomrule", r"\end{tabular}"]
    lines += [f"% {part}" for note in table.notes for part in note.splitlines()]
    return "\n".join(lines) + "\n"


def to_json(table: Table) -> dict:
    """The table as JSON values: each float rounded as printed, None (and non-finite) as null."""

    def value(cell: Cell) -> Cell:
        if cell is None or isinstance(cell, str):
            return cell
        if isinstance(cell, bool):
            raise TypeError(f"table {table.key}: a bool cell ({cell}) is not a number")
        if isinstance(cell, Integral):
            return int(cell)
        if isinstance(cell, Real):
            return rounded(float(cell), table.digits)
        raise TypeError(f"table {table.key}: cell {cell!r} is not str, number or None")

    return {
        "key": table.key,
        "title": table.title,
        "header": list(table.header),
        "rows": [[value(c) for c in row] for row in table.rows],
        "notes": list(table.notes),
        "digits": table.digits,
        "breaks": list(table.breaks),
        "tex": table.tex,
    }


def from_json(data: dict) -> Table:
    """The ``Table`` that ``to_json`` printed."""
    return Table(
        key=data["key"],
        header=list(data["header"]),
        rows=[list(row) for row in data["rows"]],
        notes=list(data.get("notes", [])),
        title=data.get("title", ""),
        digits=data.get("digits", 1),
        breaks=list(data.get("breaks", [])),
        tex=data.get("tex", True),
    )
