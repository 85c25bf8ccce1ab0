"""Aggregates the field trusts (Agarwal et al., 2021), computed by the ``rliable`` package:
the interquartile mean (IQM) with a stratified-bootstrap 95% interval per method, and the
probability of improvement P(X > Y) with its interval; and, for one comparison on one task,
Welch's t interval of a difference of means with its verdict.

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


def difference_interval(a: np.ndarray, b: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """Welch's t interval of mean(a) − mean(b) at ``level`` (two-sided), from each group's
    sample variance (ddof 1) and the Welch–Satterthwaite degrees of freedom.

    Chosen over a percentile bootstrap because its coverage holds at 2–5 seeds: with both groups
    from one distribution, a bootstrap interval of 2, 3 or 5 seeds a side excluded 0 in 33 %, 20 %
    and 13 % of draws at a nominal 5 % (docs/design.md §6.4); Welch's stays at or below 5 %
    (``tests/report/test_stats.py`` draws it). Needs at least 2 values a side, else ValueError.
    Where both groups are constant the interval is the point difference itself.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    if min(len(a), len(b)) < 2:
        raise ValueError(f"difference_interval needs >= 2 values a side, got {len(a)} and {len(b)}")
    from scipy import stats  # heavy: imported when used

    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)  # squared standard errors
    difference = float(a.mean() - b.mean())
    se = float(np.sqrt(va + vb))
    if se == 0.0:
        return difference, difference
    dof = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    half = float(stats.t.ppf(0.5 + level / 2, dof)) * se
    return difference - half, difference + half


def mean_interval(a: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """The one-sample t interval of mean(a) at ``level`` (two-sided; sample variance, ddof 1,
    n − 1 degrees of freedom): e.g. of a method's scores minus the behaviour data's score.
    Needs at least 2 values, else ValueError; constant values give the point itself."""
    a = np.asarray(a, float)
    if len(a) < 2:
        raise ValueError(f"mean_interval needs >= 2 values, got {len(a)}")
    from scipy import stats  # heavy: imported when used

    mean, se = float(a.mean()), float(np.sqrt(a.var(ddof=1) / len(a)))
    if se == 0.0:
        return mean, mean
    half = float(stats.t.ppf(0.5 + level / 2, len(a) - 1)) * se
    return mean - half, mean + half


def verdict(low: float, high: float) -> str:
    """ "holds" (interval above 0), "does not hold" (below), else "inconclusive"."""
    return "holds" if low > 0 else "does not hold" if high < 0 else "inconclusive"


def difference_p_value(a: np.ndarray, b: np.ndarray) -> float:
    """The two-sided p-value of mean(a) − mean(b) = 0 by the test behind ``difference_interval``
    (Welch's t), or by ``mean_interval``'s one-sample t where ``b`` holds one value (a known
    reference, e.g. the data's mean score). Constant groups: 0 where the means differ, else 1."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 2 or len(b) < 1:
        raise ValueError(
            f"difference_p_value needs >= 2 values in a and >= 1 in b, got {len(a)}, {len(b)}"
        )
    from scipy import stats  # heavy: imported when used

    difference = float(a.mean() - b.mean())
    va = a.var(ddof=1) / len(a)
    vb = b.var(ddof=1) / len(b) if len(b) > 1 else 0.0
    se = float(np.sqrt(va + vb))
    if se == 0.0:
        return 0.0 if difference != 0.0 else 1.0
    if len(b) > 1:
        dof = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1)) if va + vb else 1.0
    else:
        dof = len(a) - 1
    return float(2 * stats.t.sf(abs(difference) / se, dof))


def family_verdicts(pairs: list[tuple[np.ndarray, np.ndarray]], level: float = 0.95) -> list[str]:
    """One verdict per (a, b) pair, the pairs read as one family: Holm's step-down rule on
    ``difference_p_value`` at a family-wise error of 1 − ``level``. The pairs' p-values in
    ascending order are compared with (1 − level) / k, / (k − 1), …; each below its bound
    says "holds" (mean(a) above mean(b)) or "does not hold" (below), as ``verdict`` does, until
    the first that is not; it and the rest say "inconclusive". Holm's rule holds the family's
    level under any dependence between the pairs (they may share a group), so at most
    1 − ``level`` of families with no real difference say anything but "inconclusive"
    (``tests/report/test_stats.py`` draws it at 3 and 5 seeds). A pair whose b holds one value
    compares a with that known reference (one-sample t)."""
    alpha = 1.0 - level
    p_values = [difference_p_value(a, b) for a, b in pairs]
    out = ["inconclusive"] * len(pairs)
    for rank, index in enumerate(np.argsort(p_values, kind="stable")):
        if p_values[index] >= alpha / (len(pairs) - rank):
            break
        a, b = (np.asarray(x, float) for x in pairs[index])
        out[index] = "holds" if a.mean() > b.mean() else "does not hold"
    return out


def equivalent(a: np.ndarray, b: np.ndarray, margin: float, level: float = 0.95) -> bool:
    """TOST: mean(a) − mean(b) lies within ±``margin`` (declared before the runs) by both
    one-sided Welch tests at 1 − ``level``, i.e. Welch's (2·level − 1) interval inside the
    margin. False is "not shown equal", not "different"."""
    low, high = difference_interval(a, b, level=2 * level - 1)
    return -margin < low and high < margin
