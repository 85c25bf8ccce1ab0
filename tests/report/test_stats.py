"""A difference of means on one task: its interval and verdict (report/stats.py)."""

from __future__ import annotations

import numpy as np
import pytest

from domain_pipe.report.stats import (
    difference_interval,
    difference_p_value,
    equivalent,
    family_verdicts,
    mean_interval,
    verdict,
)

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


# ----------------------------------------------------------------------------- families
FAMILY_DRAWS = 1000


def _null_family(rng: np.random.Generator, sampler, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """A family as a report section makes one under the null: four methods of one distribution,
    every pair of them (6 comparisons sharing groups), and each against a known reference equal
    to the distribution's mean (4 one-sample comparisons)."""
    groups = [sampler(rng, n) for _ in range(4)]
    reference = np.array([float(sampler(rng, 200_000).mean())])
    pairs = [(groups[i], groups[j]) for i in range(4) for j in range(i + 1, 4)]
    return pairs + [(g, reference) for g in groups]


def _false_family_rate(read, sampler, n: int, rng: np.random.Generator) -> float:
    """Share of null families in which at least one verdict is not "inconclusive"."""
    false = 0
    for _ in range(FAMILY_DRAWS):
        false += any(v != "inconclusive" for v in read(_null_family(rng, sampler, n)))
    return false / FAMILY_DRAWS


def _one_by_one(pairs) -> list[str]:
    """The reading before issue 44: each pair at its own 95 %."""
    return [
        verdict(*(difference_interval(a, b) if len(b) > 1 else mean_interval(a - b[0])))
        for a, b in pairs
    ]


@pytest.mark.parametrize("n", [3, 5])
@pytest.mark.parametrize("distribution", ["normal", "gamma4"])
def test_family_verdicts_hold_the_family_level_at_few_seeds(distribution: str, n: int) -> None:
    """Under the null at most 7 % of 10-comparison families say anything but "inconclusive"
    (Holm at a family-wise 5 %), at 3 and 5 seeds; the one-sample comparisons need roughly
    symmetric scores (as ``mean_interval``'s), so the skewed case is gamma shape 4."""
    sampler = {
        "normal": SAMPLERS["normal"],
        "gamma4": lambda rng, n: rng.gamma(4.0, 1.0, n),
    }[distribution]
    rate = _false_family_rate(family_verdicts, sampler, n, np.random.default_rng(40 + n))
    assert rate <= MAX_FALSE_VERDICTS, rate


@pytest.mark.parametrize("n", [3, 5])
def test_verdicts_read_one_by_one_fail_the_family_check(n: int) -> None:
    """The check above can fail: the same families read pair by pair at 95 % each make a claim
    in far more than 7 % of them."""
    rate = _false_family_rate(_one_by_one, SAMPLERS["normal"], n, np.random.default_rng(60 + n))
    assert rate > 2 * MAX_FALSE_VERDICTS, rate


def test_family_verdicts_step_down_as_holm_does() -> None:
    """Holm's bounds 0.05/k, 0.05/(k−1), …: a clear difference holds, one whose p sits between
    its uncorrected 5 % and its Holm bound stays inconclusive, and the signs are kept."""
    clear_up = (np.array([10.0, 10.1, 9.9]), np.array([0.0, 0.1, -0.1]))
    clear_down = (clear_up[1], clear_up[0])
    none = (np.array([1.0, 2.0, 3.0]), np.array([1.5, 2.5, 2.0]))
    marginal = (np.array([2.0, 3.0, 4.0, 3.0, 2.5]), np.array([1.0, 2.0, 3.0, 1.5, 1.0]))
    p = difference_p_value(*marginal)
    assert 0.05 / 2 < p < 0.05  # holds alone, not as the third of a family (bound 0.05/2)
    assert family_verdicts([marginal]) == ["holds"]
    assert family_verdicts([clear_up, none, clear_down, marginal]) == [
        "holds",
        "inconclusive",
        "does not hold",
        "inconclusive",
    ]
    assert family_verdicts([]) == []


def test_p_value_agrees_with_the_intervals() -> None:
    """p < 0.05 exactly where the 95 % interval excludes 0: Welch's for two groups, the
    one-sample t against a reference of one value."""
    rng = np.random.default_rng(5)
    for _ in range(200):
        a, b = rng.normal(1.0, 1.0, 3), rng.normal(0.0, 1.0, 4)
        low, high = difference_interval(a, b)
        assert (difference_p_value(a, b) < 0.05) == (low > 0 or high < 0)
        low, high = mean_interval(a - 0.3)
        assert (difference_p_value(a, np.array([0.3])) < 0.05) == (low > 0 or high < 0)


def test_equivalence_needs_the_90_interval_inside_the_margin() -> None:
    """TOST at ±3: close, tight groups are equal; the same means with a wide spread are not
    shown equal (which is not "different")."""
    tight = (np.array([10.0, 10.2, 9.9]), np.array([10.5, 10.4, 10.6]))
    wide = (np.array([5.0, 10.0, 15.0]), np.array([6.0, 11.0, 14.0]))
    assert equivalent(*tight, margin=3.0)
    assert not equivalent(*wide, margin=3.0)
    low, high = difference_interval(*tight, level=0.90)
    assert -3 < low < high < 3
