"""Progress reporting shared by the training stages: the trainers call back after every step,
the stage forwards one update every ``every`` steps (and the last) to ``RunContext.progress``."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the trainers' scaffold imports torch
    from domain_pipe.agents.trainer import ProgressCallback


def throttled_progress(
    report: Callable[[str, float, float | None], None], describe: Callable[[dict], str], every: int
) -> ProgressCallback:
    """A trainer progress callback that reports ``describe(info)`` at most every ``every`` steps.

    Args:
        report: the stage's ``ctx.progress(description, completed, total)``.
        describe: the bar's text from the trainer's latest info dict.
        every: steps between two reports (the final step is always reported).
    """
    last = [0]

    def progress(step: int, total: int, info: dict) -> None:
        if step - last[0] >= every or step == total:
            last[0] = step
            report(describe(info), step, total)

    return progress
