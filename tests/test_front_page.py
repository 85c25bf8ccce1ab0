"""The front page holds: README.md is short, keeps the two fresh-machine intro lines, every
`domain-pipe SUBCOMMAND` it shows names a real subcommand whose --help runs, and every
relative link of it and of the user docs resolves to a file."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import typer

from domain_pipe.cli import app, main

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = [README, *(REPO / "docs" / name for name in ("usage.md", "status.md", "benchmarks.md"))]
MAX_LINES = 160
INTRO_LINES = (
    "Run the main job (the paper's toy MDP, the embedded default) on a fresh machine:",
    "Run the tests:",
)
GLOBAL_OPTIONS_WITH_VALUE = {"--graph"}


def code_blocks(text: str) -> list[str]:
    """The bodies of the fenced code blocks of a Markdown text."""
    return re.findall(r"^```[^\n]*\n(.*?)^```", text, flags=re.S | re.M)


def commands_in(text: str) -> list[list[str]]:
    """Each `domain-pipe ...` command line of the code blocks, as its words after the program
    name (continuation lines joined, comments dropped)."""
    found = []
    for block in code_blocks(text):
        for line in block.replace("\\\n", " ").splitlines():
            for match in re.finditer(r"(?:^|[\s/&;])domain-pipe\s+([^#&;|]*)", line):
                words = shlex.split(match.group(1))
                if words:
                    found.append(words)
    return found


def subcommand_path(words: list[str]) -> list[str]:
    """The subcommand path a command line names (``repro``, ``dataset info``), checked against
    the CLI's command tree; an unknown name raises ValueError."""
    while words and words[0] in GLOBAL_OPTIONS_WITH_VALUE:
        words = words[2:]
    group = typer.main.get_command(app)
    path: list[str] = []
    while words and hasattr(group, "commands"):
        name, words = words[0], words[1:]
        if name.startswith("-"):
            break
        if name not in group.commands:
            raise ValueError(f"domain-pipe {' '.join([*path, name])}: no such subcommand")
        path.append(name)
        group = group.commands[name]
    return path


def check_commands(text: str, capsys) -> list[str]:
    """What is wrong with the commands a Markdown text shows: an unknown subcommand, or one
    whose --help does not run in-process."""
    problems, seen = [], set()
    for words in commands_in(text):
        try:
            path = tuple(subcommand_path(words))
        except ValueError as e:
            problems.append(str(e))
            continue
        if not path or path in seen:
            continue
        seen.add(path)
        with pytest.raises(SystemExit) as done:
            main([*path, "--help"])
        out = capsys.readouterr().out
        if done.value.code != 0 or "Usage: domain-pipe " + " ".join(path) not in out:
            problems.append(f"domain-pipe {' '.join(path)} --help: exit {done.value.code}")
    return problems


def test_readme_is_a_front_page() -> None:
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= MAX_LINES
    lines = text.splitlines()
    for intro in INTRO_LINES:
        assert intro in lines, intro
        after = text.split(intro, 1)[1].lstrip("\n")
        assert after.startswith("```bash\n"), f"no command block right after {intro!r}"


def test_every_readme_command_names_a_subcommand_whose_help_runs(capsys) -> None:
    text = README.read_text(encoding="utf-8")
    paths = {tuple(subcommand_path(w)) for w in commands_in(text) if not w[0].startswith("-")}
    assert {("repro",), ("report",)} <= paths
    assert check_commands(text, capsys) == []


def test_an_unknown_subcommand_fails_the_check(capsys) -> None:
    text = "```bash\ndomain-pipe reproduce toy\n.venv/bin/domain-pipe dataset infos X\n```\n"
    commands = commands_in(text)
    assert commands == [["reproduce", "toy"], ["dataset", "infos", "X"]]
    assert check_commands(text, capsys) == [
        "domain-pipe reproduce: no such subcommand",
        "domain-pipe dataset infos: no such subcommand",
    ]
    with pytest.raises(SystemExit) as done:  # the CLI itself refuses it too
        main(["reproduce", "--help"])
    assert done.value.code == 2
    assert subcommand_path(["--graph", "g.yaml", "dataset", "info", "X"]) == ["dataset", "info"]


def relative_links(text: str) -> list[str]:
    """The targets of the Markdown links and images that are not URLs or anchors."""
    targets = re.findall(r"\]\(([^)\s]+)\)", text)
    return [t.split("#", 1)[0] for t in targets if not re.match(r"[a-z]+:|#", t)]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_resolves(doc: Path) -> None:
    links = relative_links(doc.read_text(encoding="utf-8"))
    missing = [link for link in links if not (doc.parent / link).exists()]
    assert not missing, f"{doc.relative_to(REPO)}: links to nothing: {missing}"
