"""A difference of means on one task: its interval and verdict (report/stats.py)."""

from __future__ import annotations

import numpy as np
import pytest

from domain_pipe.report.stats import difference_interval, mean_interval, verdict

DRAWS = 2000  # simulated pairs of groups per (distribution, n)
MAX_FALSE_VERDICTS = 0.07  # nominal 5 %; 2000 draws give a standard error of 0.5 %


def test_verdicts_follow_the_interval() -> None:
    assert verdict(0.1, 0.5) == "holds"
    assert verdict(-0.5, -0.1) == "does not hold"
    assert verdict(-0.1, 0.5) == "inconclusive"


def test_interval_is_welchs_t_interval() -> None:
    """Known values: equal sizes and variances reduce Welch to the pooled t interval; here
    a = (1, 2, 3), b = (0, 1, 2): difference 1, standard error sqrt(1/3 + 1/3), 4 degrees of
    freedom, t_0.975(4) = 2.776445."""
    low, high = difference_interval(np.array([1.0, 2.0, 3.0]), np.array([0.0, 1.0, 2.0]))
    half = 2.776445 * np.sqrt(2 / 3)
    assert low == pytest.approx(1 - half, rel=1e-5) and high == pytest.approx(1 + half, rel=1e-5)
    wide = difference_interval(np.array([1.0, 2.0, 3.0]), np.array([0.0, 1.0, 2.0]), level=0.99)
    assert wide[0] < low and wide[1] > high


def test_interval_covers_a_clear_difference_and_straddles_none() -> None:
    a, b = np.array([3.0, 3.2, 2.9, 3.1, 3.0]), np.array([1.0, 1.1, 0.9, 1.0, 1.2])
    low, high = difference_interval(a, b)
    assert low < a.mean() - b.mean() < high and low > 1.5
    low, high = difference_interval(a, a + 0.01)
    assert low < 0 < high


def test_fewer_than_two_values_a_side_is_refused() -> None:
    with pytest.raises(ValueError, match=">= 2 values"):
        difference_interval(np.array([1.0]), np.array([1.0, 2.0]))


def _false_verdict_rate(interval, sampler, n: int, rng: np.random.Generator) -> float:
    """Share of ``DRAWS`` pairs of n-seed groups from one distribution whose verdict is not
    "inconclusive" (a claim made where there is no difference)."""
    false = 0
    for _ in range(DRAWS):
        low, high = interval(sampler(rng, n), sampler(rng, n))
        false += verdict(low, high) != "inconclusive"
    return false / DRAWS


SAMPLERS = {
    "normal": lambda rng, n: rng.normal(10.0, 3.0, n),
    "lognormal": lambda rng, n: rng.lognormal(0.0, 1.0, n),  # skewed, like scores near a floor
}


@pytest.mark.parametrize("n", [2, 3, 5])
@pytest.mark.parametrize("distribution", sorted(SAMPLERS))
def test_verdicts_hold_their_level_at_few_seeds(distribution: str, n: int) -> None:
    """Both groups from one distribution: a verdict other than "inconclusive" at most 7 % of
    the time at 2, 3 and 5 seeds a side (nominal 5 %)."""
    rng = np.random.default_rng(n)
    rate = _false_verdict_rate(difference_interval, SAMPLERS[distribution], n, rng)
    assert rate <= MAX_FALSE_VERDICTS, rate


def _percentile_bootstrap(a: np.ndarray, b: np.ndarray, rng=np.random.default_rng(0)):
    """The interval the verdicts used before issue 33: 95 % percentile bootstrap of the
    difference of means, resampling each group's seeds (1000 resamples)."""
    da = rng.choice(a, (1000, len(a))).mean(axis=1)
    db = rng.choice(b, (1000, len(b))).mean(axis=1)
    return tuple(np.percentile(da - db, [2.5, 97.5]))


@pytest.mark.parametrize("n", [2, 3, 5])
def test_the_percentile_bootstrap_fails_the_same_check(n: int) -> None:
    """The check above can fail: the old percentile bootstrap of 2-5 seeds makes a claim in
    far more than 7 % of draws with no difference."""
    rng = np.random.default_rng(100 + n)
    rate = _false_verdict_rate(_percentile_bootstrap, SAMPLERS["normal"], n, rng)
    assert rate > MAX_FALSE_VERDICTS * 1.5, rate


def test_mean_interval_is_the_one_sample_t_interval() -> None:
    """Known values: (1, 2, 3): mean 2, standard error 1/sqrt(3), t_0.975(2) = 4.302653."""
    low, high = mean_interval(np.array([1.0, 2.0, 3.0]))
    half = 4.302653 / np.sqrt(3)
    assert low == pytest.approx(2 - half, rel=1e-5) and high == pytest.approx(2 + half, rel=1e-5)
    assert mean_interval(np.array([2.0, 2.0])) == (2.0, 2.0)
    with pytest.raises(ValueError, match=">= 2 values"):
        mean_interval(np.array([1.0]))


# Seed scores around the behaviour score: (sampler, its mean). The one-sample t interval has
# no second group with the same skew to cancel it, so its level holds for symmetric and mildly
# skewed scores (gamma, shape 4: skewness 1) and not for strongly skewed ones (below).
CENTRED = {
    "normal": (SAMPLERS["normal"], 10.0),
    "gamma4": (lambda rng, n: rng.gamma(4.0, 1.0, n), 4.0),
}


def _false_beyond_rate(sampler, mean: float, n: int, rng: np.random.Generator) -> float:
    false = 0
    for _ in range(DRAWS):
        low, high = mean_interval(sampler(rng, n) - mean)
        false += verdict(low, high) != "inconclusive"
    return false / DRAWS


@pytest.mark.parametrize("n", [2, 3, 5])
@pytest.mark.parametrize("distribution", sorted(CENTRED))
def test_behaviour_verdicts_hold_their_level_at_few_seeds(distribution: str, n: int) -> None:
    """Scores drawn around the behaviour score itself (the distribution's mean): "learns
    beyond" or "below" at most 7 % of the time at 2, 3 and 5 seeds (nominal 5 %)."""
    sampler, mean = CENTRED[distribution]
    rate = _false_beyond_rate(sampler, mean, n, np.random.default_rng(10 + n))
    assert rate <= MAX_FALSE_VERDICTS, rate


@pytest.mark.parametrize("n", [3, 5])
def test_behaviour_verdicts_lose_their_level_on_strongly_skewed_scores(n: int) -> None:
    """The limit the report states: lognormal (σ 1, skewness about 6) scores make a claim in
    well over 7 % of draws with none to make (measured 11-18 % at 2-5 seeds)."""
    rate = _false_beyond_rate(SAMPLERS["lognormal"], float(np.exp(0.5)), n,
                              np.random.default_rng(20 + n))  # fmt: skip
    assert rate > MAX_FALSE_VERDICTS * 1.5, rate
