"""Aggregates the field trusts (Agarwal et al., 2021), computed by the ``rliable`` package:
the interquartile mean (IQM) with a stratified-bootstrap 95% interval per method, and the
probability of improvement P(X > Y) with its interval; and, for one comparison on one task,
the bootstrap interval of a difference of means with its verdict.

Scores are matrices of shape (runs, tasks): one row per seed, one column per dataset. The
bootstrap resamples runs within each task (rliable's stratified bootstrap) with
``np.random.RandomState(seed)``, so a report is reproducible.
"""

from __future__ import annotations

import warnings

import numpy as np


def _rliable():
    from rliable import library, metrics  # heavy (scipy, arch): imported when used

    return library, metrics


def _estimates(scores: dict, aggregate, reps: int, seed: int):
    """rliable's interval estimates, reproducible.

    rliable 1.2's stratified bootstraps draw their indices from numpy's *global* RNG
    (``np.random.choice`` in ``update_indices``), ignoring the ``random_state`` they hand to
    arch; so the global state is seeded for the call and restored after it, and nothing else
    sees it. arch's notice that ``random_state`` is deprecated is silenced.
    """
    library, _ = _rliable()
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", "random_state is deprecated", FutureWarning)
            return library.get_interval_estimates(
                scores, aggregate, reps=reps, random_state=np.random.RandomState(seed)
            )
    finally:
        np.random.set_state(saved)


def iqm_intervals(
    scores: dict[str, np.ndarray], reps: int, seed: int
) -> dict[str, dict[str, float]]:
    """{method: {"iqm", "low", "high"}} for each (runs, tasks) matrix of ``scores``."""
    _, metrics = _rliable()
    point, interval = _estimates(scores, lambda x: np.array([metrics.aggregate_iqm(x)]), reps, seed)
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
    _, metrics = _rliable()
    point, interval = _estimates({"pair": (x, y)}, metrics.probability_of_improvement, reps, seed)
    return {
        "p": float(np.asarray(point["pair"]).ravel()[0]),
        "low": float(np.asarray(interval["pair"])[0].ravel()[0]),
        "high": float(np.asarray(interval["pair"])[1].ravel()[0]),
    }


def bootstrap_difference(
    a: np.ndarray, b: np.ndarray, resamples: int, rng: np.random.Generator
) -> tuple[float, float]:
    """95% percentile interval of mean(a) − mean(b), resampling each group's seeds."""
    da = rng.choice(a, (resamples, len(a))).mean(axis=1)
    db = rng.choice(b, (resamples, len(b))).mean(axis=1)
    low, high = np.percentile(da - db, [2.5, 97.5])
    return float(low), float(high)


def verdict(low: float, high: float) -> str:
    """ "holds" (interval above 0), "does not hold" (below), else "inconclusive"."""
    return "holds" if low > 0 else "does not hold" if high < 0 else "inconclusive"
