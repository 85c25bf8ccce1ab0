"""``ui.PlainProgress``: the plain progress lines written when stderr is a log file, not a TTY
(driven by a fake clock, so every rate and ETA is exact); ``ui.warn_emulated_bf16``."""

from __future__ import annotations

import re

from domain_pipe.cli import ui
from domain_pipe.cli.ui import PlainProgress


class Fake:
    """A PlainProgress on a clock the test sets: ``fake.at(t, description, completed, total)``."""

    def __init__(self, every_s: float, t0: float = 100.0):
        self.t = t0
        self.progress = PlainProgress(every_s, clock=lambda: self.t)

    def at(self, t: float, description: str, completed: float, total: float | None):
        self.t = t
        return self.progress.update(description, completed, total)


def eta_seconds(line: str) -> float:
    """The ETA at the end of a line, in seconds: ``ETA H:MM:SS`` (hours may pass 24),
    ``ETA D day(s), H:MM:SS`` or ``ETA Dd HH:MM:SS``."""
    m = re.search(r"ETA (?:(\d+)(?: days?,|d) )?(\d+):(\d\d):(\d\d)$", line)
    assert m, f"no ETA at the end of {line!r}"
    days, h, mi, s = (int(g or 0) for g in m.groups())
    return days * 86400 + h * 3600 + mi * 60 + s


def test_first_update_prints_without_rate_or_eta() -> None:
    p = Fake(10.0)
    assert p.at(100.0, "domain score 1.5", 0, 300) == "domain 0/300 (0%) score 1.5"


def test_first_update_of_a_resumed_run_prints_its_position() -> None:
    p = Fake(10.0)
    assert p.at(100.0, "domain score 2", 120, 300) == "domain 120/300 (40%) score 2"


def test_updates_within_every_s_are_suppressed() -> None:
    p = Fake(10.0)
    assert p.at(100.0, "fit-model mse 1", 1, 100) is not None
    assert p.at(100.0, "fit-model mse 1", 2, 100) is None  # same instant
    assert p.at(105.0, "fit-model mse 1", 3, 100) is None
    assert p.at(109.999, "fit-model mse 1", 4, 100) is None
    assert p.at(110.0, "fit-model mse 1", 5, 100) is not None
    # the window restarts at the last printed line, not at the last update
    assert p.at(115.0, "fit-model mse 1", 6, 100) is None
    assert p.at(119.9, "fit-model mse 1", 7, 100) is None
    assert p.at(120.0, "fit-model mse 1", 8, 100) is not None


def test_every_s_zero_prints_every_update() -> None:
    p = Fake(0.0)  # DOMAIN_PIPE_PROGRESS_EVERY=0
    assert all(p.at(100.0 + i, "domain x", i, 10) is not None for i in range(1, 11))


def test_tasks_are_throttled_independently() -> None:
    p = Fake(10.0)
    assert p.at(100.0, "collect-medium steps", 1, 10) is not None
    assert p.at(100.0, "collect-expert steps", 1, 10) is not None  # its own first line
    assert p.at(101.0, "collect-medium steps", 2, 10) is None
    assert p.at(101.0, "collect-expert steps", 2, 10) is None


def test_the_final_update_always_prints() -> None:
    p = Fake(30.0)
    assert p.at(100.0, "domain score 1", 0, 300) is not None
    assert p.at(101.0, "domain score 2", 200, 300) is None
    line = p.at(102.0, "domain score 3", 300, 300)  # within every_s, but the last one
    assert line is not None and line.startswith("domain 300/300 (100%) score 3 | ")


def test_rate_and_eta_of_linear_progress() -> None:
    """10 steps per second from t=100: after 10 s, 100 of 1000 done and 90 s left."""
    p = Fake(5.0)
    assert p.at(100.0, "domain score 0.5", 0, 1000) == "domain 0/1000 (0%) score 0.5"
    line = p.at(110.0, "domain score 0.7", 100, 1000)
    assert line == "domain 100/1000 (10%) score 0.7 | 10/s | ETA 00:01:30"
    assert eta_seconds(line) == 90
    line = p.at(155.0, "domain score 0.9", 550, 1000)
    assert line == "domain 550/1000 (55%) score 0.9 | 10/s | ETA 00:00:45"
    line = p.at(200.0, "domain score 1.0", 1000, 1000)
    assert line.startswith("domain 1000/1000 (100%) score 1.0 | 10/s")
    assert "ETA" not in line or eta_seconds(line) == 0  # nothing left


def test_fractional_rate_and_rounding() -> None:
    """2.5 steps per second; ETA rounds down to whole seconds."""
    p = Fake(1.0)
    p.at(100.0, "fit-model mse 1", 0, 100)
    line = p.at(104.0, "fit-model mse 1", 10, 100)
    assert line == "fit-model 10/100 (10%) mse 1 | 2.5/s | ETA 00:00:36"


def test_rate_counts_from_the_first_update_of_a_resumed_run() -> None:
    """A run resumed at step 500: the rate is that of this process (10/s), not 600/10 s."""
    p = Fake(1.0)
    p.at(100.0, "domain score 1", 500, 1000)
    line = p.at(110.0, "domain score 1", 600, 1000)
    assert line == "domain 600/1000 (60%) score 1 | 10/s | ETA 00:00:40"


def test_eta_beyond_a_day_does_not_wrap() -> None:
    """1 step/s with 100000 steps left is 27 h 46 min 40 s, not 03:46:40 (a paper-profile run
    of 1M steps on a slow machine)."""
    p = Fake(1.0)
    p.at(100.0, "domain score 1", 0, 110_000)
    line = p.at(10_100.0, "domain score 1", 10_000, 110_000)
    assert " | 1/s | ETA " in line
    assert eta_seconds(line) == 100_000, line


def test_unknown_total_prints_the_count_and_rate_but_no_eta() -> None:
    p = Fake(1.0)
    assert p.at(100.0, "scan files", 3, None) == "scan 3 files"
    assert p.at(110.0, "scan files", 13, None) == "scan 13 files | 1/s"


def test_reset_starts_over() -> None:
    p = Fake(10.0)
    p.at(100.0, "domain score 1", 0, 100)
    assert p.at(110.0, "domain score 1", 50, 100).endswith(" | 5/s | ETA 00:00:10")
    assert p.at(111.0, "domain score 1", 51, 100) is None
    p.progress.reset()
    # the next update is a first one again: printed at once, with no rate carried over
    assert p.at(111.0, "domain score 2", 51, 100) == "domain 51/100 (51%) score 2"
    assert p.at(113.0, "domain score 2", 52, 100) is None  # and throttled from there
    # the rate counts from the reset: (61 - 51) / (121 - 111) = 1/s
    assert (
        p.at(121.0, "domain score 2", 61, 100) == "domain 61/100 (61%) score 2 | 1/s | ETA 00:00:39"
    )


def test_cpu_has_bf16_units_reads_the_flags_and_says_none_without_cpuinfo(tmp_path) -> None:
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nflags\t\t: fpu avx2 avx512f avx512_bf16\n")
    assert ui.cpu_has_bf16_units(cpuinfo) is True
    cpuinfo.write_text("processor\t: 0\nflags\t\t: fpu avx2 avx512f avx512_bf16x\n")
    assert ui.cpu_has_bf16_units(cpuinfo) is False
    assert ui.cpu_has_bf16_units(tmp_path / "absent") is None


def test_warn_emulated_bf16_names_the_bf16_runs_to_build_on_a_cpu_without_units(
    monkeypatch, capsys
) -> None:
    from types import SimpleNamespace as NS

    def planned(node: str, precision: str | None, stored: bool = False):
        params = NS(precision=precision) if precision else NS()
        return NS(node=node, params=params, stage=NS(name="train-policy"), key=node, stored=stored)

    plan = [planned("a", "fp32"), planned("b", "bf16", stored=True), planned("c", "bf16"),
            planned("d", None), planned("e", "bf16")]  # fmt: skip
    stored = {p.key for p in plan if p.stored}
    pipeline = NS(store=NS(get=lambda stage, key: key if key in stored else None))
    monkeypatch.setattr(ui, "cpu_has_bf16_units", lambda: False)
    capsys.readouterr()
    ui.warn_emulated_bf16(pipeline, plan, "cpu")
    err = capsys.readouterr().err
    assert err.startswith("warning: 2 run(s) (c, ...) train at bf16") and err.count("\n") == 1
    assert "16–24× slower than fp32 (measured on an AVX2 Zen 3)" in " ".join(err.split())
    ui.warn_emulated_bf16(pipeline, plan, "cuda")  # a GPU has its own bf16 units
    ui.warn_emulated_bf16(pipeline, plan[:2], "cpu")  # nothing at bf16 left to build
    monkeypatch.setattr(ui, "cpu_has_bf16_units", lambda: True)
    ui.warn_emulated_bf16(pipeline, plan, "cpu")
    monkeypatch.setattr(ui, "cpu_has_bf16_units", lambda: None)  # cannot tell: no guess
    ui.warn_emulated_bf16(pipeline, plan, "cpu")
    assert capsys.readouterr().err == ""
