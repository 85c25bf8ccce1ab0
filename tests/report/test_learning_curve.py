"""The learning curve of a policy run: scores on 0–100 or returns from 0, a band only over
≥ 2 episodes (sample std), n in the legend, and a clear error when there is nothing to plot."""

from __future__ import annotations

import numpy as np
import pytest

from domain_pipe.report.figures import learning_curve_figure, plot_learning_curve

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _log(episodes: int = 2) -> list[dict]:
    """Three evaluations with returns 10, 15, 20 ± 1 (one return each when episodes is 1)."""
    spread = (-1.0, 1.0) if episodes == 2 else (0.0,)
    return [
        {"step": step, "returns": [10.0 + 5 * i + d for d in spread]}
        for i, step in enumerate((100, 200, 300))
    ]


def _score(ret: float) -> float:
    return 2.0 * ret  # an affine map of return to score, as normalized_score is


def test_a_curve_is_written_as_a_stable_png(tmp_path) -> None:
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    plot_learning_curve(_log(), a, "t", dpi=40)
    plot_learning_curve(_log(), b, "t", dpi=40)
    assert a.read_bytes()[:8] == PNG_SIGNATURE and a.read_bytes() == b.read_bytes()


def test_scores_are_drawn_on_0_to_100_with_a_sample_std_band() -> None:
    fig = learning_curve_figure(_log(), "domain on hopper", score=_score)
    ax = fig.axes[0]
    np.testing.assert_allclose(ax.lines[0].get_ydata(), [20.0, 30.0, 40.0])
    low, high = ax.get_ylim()
    assert low <= 0 and high >= 100  # not zoomed into 20–40
    band = ax.collections[0].get_paths()[0].vertices[:, 1]
    sample_std = 2.0 * np.std([-1.0, 1.0], ddof=1)  # 2√2 on the score scale, not 2
    assert band.max() == pytest.approx(40.0 + sample_std)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["mean over n=2 episodes", "±1 sample std"]
    assert ax.get_ylabel() == "normalised score"


def test_one_episode_draws_no_band_and_returns_keep_zero_on_the_axis() -> None:
    fig = learning_curve_figure(_log(episodes=1), "domain on toy")
    ax = fig.axes[0]
    assert not ax.collections  # no std of one episode
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["mean over n=1 episodes"]
    low, high = ax.get_ylim()
    assert low <= 0 < 20 <= high and high < 100  # returns: 0 on the axis, no score range
    assert ax.get_ylabel() == "return"


def test_records_without_episodes_are_skipped() -> None:
    log = _log()
    log.insert(1, {"step": 150, "returns": []})
    ax = learning_curve_figure(log, "t").axes[0]
    np.testing.assert_allclose(ax.lines[0].get_xdata(), [100, 200, 300])


def test_an_empty_log_is_refused(tmp_path) -> None:
    with pytest.raises(ValueError, match="eval log is empty"):
        plot_learning_curve([], tmp_path / "f.png", "t")
    assert not (tmp_path / "f.png").exists()


def test_a_log_without_returns_is_refused(tmp_path) -> None:
    log = [{"step": 100, "return_mean": None, "returns": []}]
    with pytest.raises(ValueError, match="no evaluation record has a return"):
        plot_learning_curve(log, tmp_path / "f.png", "t")
    assert not (tmp_path / "f.png").exists()
