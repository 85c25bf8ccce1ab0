"""Aggregates the field trusts (Agarwal et al., 2021), computed by the ``rliable`` package:
the interquartile mean (IQM) with a stratified-bootstrap 95% interval per method, and the
probability of improvement P(X > Y) with its interval.

Scores are matrices of shape (runs, tasks): one row per seed, one column per dataset. The
bootstrap resamples runs within each task (rliable's stratified bootstrap) with
``np.random.RandomState(seed)``, so a report is reproducible.
"""

from __future__ import annotations

import numpy as np


def _rliable():
    from rliable import library, metrics  # heavy (scipy, arch): imported when used

    return library, metrics


def iqm_intervals(
    scores: dict[str, np.ndarray], reps: int, seed: int
) -> dict[str, dict[str, float]]:
    """{method: {"iqm", "low", "high"}} for each (runs, tasks) matrix of ``scores``."""
    library, metrics = _rliable()
    point, interval = library.get_interval_estimates(
        scores,
        lambda x: np.array([metrics.aggregate_iqm(x)]),
        reps=reps,
        random_state=np.random.RandomState(seed),
    )
    return {
        m: {
            "iqm": float(point[m][0]),
            "low": float(interval[m][0, 0]),
            "high": float(interval[m][1, 0]),
        }
        for m in scores
    }


def probability_of_improvement(
    x: np.ndarray, y: np.ndarray, reps: int, seed: int
) -> dict[str, float]:
    """P(X > Y) over tasks (Mann-Whitney per task, averaged) with its 95% interval:
    {"p", "low", "high"}; ``x`` and ``y`` are (runs, tasks) with the same tasks."""
    library, metrics = _rliable()
    point, interval = library.get_interval_estimates(
        {"pair": (x, y)},
        metrics.probability_of_improvement,
        reps=reps,
        random_state=np.random.RandomState(seed),
    )
    return {
        "p": float(np.asarray(point["pair"]).ravel()[0]),
        "low": float(np.asarray(interval["pair"])[0].ravel()[0]),
        "high": float(np.asarray(interval["pair"])[1].ravel()[0]),
    }
