"""``precision: auto`` on the command line (issue 42): the cpu profile's policies train at bf16
only where the hardware multiplies it natively; a plan (``--dry-run``, ``status``) says which
precision will run and why, the artifact's manifest and ``show`` say which one ran, forced values
win, and ``--precision``'s help names the real default. The CPU is faked by pointing
``core/host.py`` at a cpuinfo file (no GPU in sight with ``--device cpu``). Commands run in
process (``run_cli``)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from domain_pipe.core import host

ZEN5 = "processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f avx512_bf16\n"
ZEN3 = "processor\t: 0\nflags\t\t: fpu sse2 avx avx2 fma\n"
NODE = "t2-mopo-hopper-medium-replay-s0"
CPU = ("--device", "cpu")
BF16_LINE = "precision bf16 (auto: this CPU has avx512_bf16)"
FP32_LINE = (
    "precision fp32 (auto: this CPU has no bf16 units — amx_bf16/avx512_bf16 — bf16 would be "
    "emulated, 16–24× slower)"
)


@pytest.fixture
def cpu(tmp_path, monkeypatch):
    """cpu("ZEN5" flags text): the CPU every command of the test sees."""

    def use(flags: str) -> None:
        path = tmp_path / f"cpuinfo-{abs(hash(flags))}"
        path.write_text(flags)
        monkeypatch.setattr(host, "CPUINFO", path)

    return use


def _plan(run_cli, *args) -> dict:
    res = run_cli(*args, "--dry-run", "--json", *CPU)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def test_dry_run_says_which_precision_auto_chose_and_why(run_cli, cpu, tmp_path) -> None:
    store = ("--store", str(tmp_path / "store"))
    cpu(ZEN5)
    res = run_cli("repro", NODE, "--dry-run", *CPU, *store)
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines()[-2] == f"{BF16_LINE}, 1 node(s)"  # then the cost line
    bf16 = _plan(run_cli, "repro", NODE, *store)
    assert bf16["chosen"] == {"precision": BF16_LINE.removeprefix("precision ")}
    cpu(ZEN3)
    res = run_cli("repro", NODE, "--dry-run", *CPU, *store)
    assert res.stdout.splitlines()[-2] == f"{FP32_LINE}, 1 node(s)"
    fp32 = _plan(run_cli, "repro", NODE, *store)
    assert fp32["chosen"] == {"precision": FP32_LINE.removeprefix("precision ")}
    assert fp32["stages"][-1]["key"] != bf16["stages"][-1]["key"]
    assert fp32["stages"][:-1] == bf16["stages"][:-1]  # the upstream has nothing at auto
    # a forced value wins the host's, and is the key auto chose where it chose the same
    forced = _plan(run_cli, "repro", NODE, *store, "--set", f"{NODE}.precision=bf16")
    assert forced["stages"][-1]["key"] == bf16["stages"][-1]["key"] and forced["chosen"] == {}
    res = run_cli("repro", NODE, "--dry-run", *CPU, *store, "--set", f"{NODE}.precision=fp32")
    assert "precision" not in res.stdout  # nothing at auto: no line


def test_a_plan_with_nothing_at_auto_prints_no_precision_line(run_cli, cpu, tmp_path) -> None:
    cpu(ZEN5)
    res = run_cli("repro", "toy", "--dry-run", *CPU, "--store", str(tmp_path / "s"))
    assert res.returncode == 0 and "precision" not in res.stdout and "auto" not in res.stdout
    assert _plan(run_cli, "repro", "toy", "--store", str(tmp_path / "s"))["chosen"] == {}


def test_a_stage_command_at_auto_plans_the_forced_values_keys(run_cli, cpu, tmp_path) -> None:
    """train-policy --precision auto: the host's value, with the key of that value forced."""
    store = ("--store", str(tmp_path / "store"))
    toy = ("train-policy", "--env", "toy", *store)
    for flags, value in ((ZEN5, "bf16"), (ZEN3, "fp32")):
        cpu(flags)
        auto = _plan(run_cli, *toy, "--precision", "auto")
        assert auto["chosen"]["precision"].startswith(f"{value} (auto: this CPU has ")
        forced = _plan(run_cli, *toy, "--precision", value)
        assert forced["chosen"] == {} and forced["stages"] == auto["stages"]
    res = run_cli(*toy, "--precision", "auto", "--dry-run", *CPU)
    assert res.stdout.splitlines()[-1] == f"{FP32_LINE}, 1 node(s)"


def test_an_auto_run_records_the_precision_and_show_prints_it(run_cli, cpu, tmp_path) -> None:
    cpu(ZEN3)
    store = ("--store", str(tmp_path / "s"))
    smoke = ("--env", "toy", "--algo", "combo", "--profile", "smoke", *CPU, "--steps", "20")
    res = run_cli("train-policy", *smoke, "--precision", "auto", "--json", *store)
    assert res.returncode == 0, res.stderr
    line = next(x for x in res.stderr.splitlines() if x.startswith("train-policy: COMBO"))
    assert f" steps=20 {FP32_LINE.removeprefix('precision ')} seed=0 on toy " in line, line
    built = json.loads(res.stdout)
    manifest = json.loads((Path(built["path"]) / "manifest.json").read_text())
    assert manifest["params"]["precision"] == "fp32"
    assert manifest["chosen"] == {"precision": FP32_LINE.removeprefix("precision ")}
    shown = run_cli("show", built["key"], *store)
    assert shown.returncode == 0, shown.stderr
    assert any(x.split() == FP32_LINE.split() for x in shown.stdout.splitlines()), shown.stdout
    info = json.loads(run_cli("show", built["key"], *store, "--json").stdout)
    assert info["chosen"] == manifest["chosen"]
    # its upstream, forced or not at auto: show still names the precision it ran
    model = manifest["inputs"]["model"]["key"]
    shown = run_cli("show", model, *store)
    assert any(x.split() == ["precision", "fp32"] for x in shown.stdout.splitlines())


def test_precision_help_names_the_profiles_auto(run_cli) -> None:
    for command in ("train-policy", "sweep"):
        res = run_cli(command, "--help", env={"COLUMNS": "400"})
        assert res.returncode == 0
        text = " ".join(res.stdout.split())
        assert "auto | fp32 | bf16" in text
        assert "[default: smoke fp32, cpu auto, paper fp32]" in text, text
        assert "amx_bf16 or avx512_bf16" in text
    res = run_cli("fit-model", "--help", env={"COLUMNS": "400"})
    assert "[default: smoke fp32, cpu fp32, paper fp32]" in " ".join(res.stdout.split())


def test_every_command_short_help_is_a_whole_sentence() -> None:
    """``domain-pipe --help`` cuts each docstring at its first word that ends in a period, so
    an abbreviation there ("Fig. 8") left a one-word line."""
    import typer

    from domain_pipe.cli import app

    def commands(group, prefix=""):
        for name, cmd in group.commands.items():
            yield prefix + name, cmd
            if hasattr(cmd, "commands"):
                yield from commands(cmd, f"{prefix}{name} ")

    for name, cmd in commands(typer.main.get_command(app)):
        short = cmd.get_short_help_str(limit=10_000)
        last = short.split()[-1]
        assert len(short.split()) >= 5, (name, short)
        assert last.endswith((".", "...")), (name, short)
        assert last.rstrip(".").lower() not in {"fig", "figs", "eq", "eqs", "e.g", "i.e", "vs"}, (
            name,
            short,
        )
