"""A difference of means on one task: its bootstrap interval and verdict (report/stats.py)."""

from __future__ import annotations

import numpy as np

from domain_pipe.report.stats import bootstrap_difference, verdict


def test_verdicts_follow_the_interval() -> None:
    assert verdict(0.1, 0.5) == "holds"
    assert verdict(-0.5, -0.1) == "does not hold"
    assert verdict(-0.1, 0.5) == "inconclusive"


def test_bootstrap_interval_covers_the_difference_of_means() -> None:
    rng = np.random.default_rng(0)
    a, b = np.array([3.0, 3.2, 2.9, 3.1, 3.0]), np.array([1.0, 1.1, 0.9, 1.0, 1.2])
    low, high = bootstrap_difference(a, b, 5000, rng)
    assert low < a.mean() - b.mean() < high and low > 1.5
    low, high = bootstrap_difference(a, a + 0.01, 5000, rng)
    assert low < 0 < high  # no difference: the interval straddles 0
