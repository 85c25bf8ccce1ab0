"""The learning curve of a policy run: a PNG for scores or returns, a clear error for no data."""

from __future__ import annotations

import pytest

from domain_pipe.report.figures import plot_learning_curve

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _log(normalised: bool, std: bool = True) -> list[dict]:
    records = []
    for i, step in enumerate((100, 200, 300)):
        ret = 10.0 + 5 * i
        records.append(
            {
                "step": step,
                "return_mean": ret,
                "return_std": 1.0 + i if std else None,
                "returns": [ret - 1, ret + 1],
                "normalized_score": 20.0 + 10 * i if normalised else None,
            }
        )
    return records


def _is_png(path) -> bool:
    data = path.read_bytes()
    return data[:8] == PNG_SIGNATURE and len(data) > 1000


@pytest.mark.parametrize("normalised", [True, False])
def test_a_three_record_log_gives_a_png(tmp_path, normalised) -> None:
    path = tmp_path / "curve.png"
    plot_learning_curve(_log(normalised), path, "domain on toy, seed 0", dpi=40)
    assert _is_png(path)


def test_score_and_return_curves_differ_and_are_stable(tmp_path) -> None:
    a, b, c = tmp_path / "a.png", tmp_path / "b.png", tmp_path / "c.png"
    plot_learning_curve(_log(True), a, "t", dpi=40)
    plot_learning_curve(_log(True), b, "t", dpi=40)
    plot_learning_curve(_log(False), c, "t", dpi=40)
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


def test_normalised_std_draws_a_band(tmp_path) -> None:
    plain, banded = tmp_path / "plain.png", tmp_path / "band.png"
    log = _log(True)
    plot_learning_curve(log, plain, "t", dpi=40)
    plot_learning_curve([{**r, "normalized_std": 3.0} for r in log], banded, "t", dpi=40)
    assert _is_png(banded) and plain.read_bytes() != banded.read_bytes()


def test_records_without_std_or_with_gaps_still_plot(tmp_path) -> None:
    log = _log(False, std=False)
    log.insert(1, {"step": 150, "return_mean": None, "return_std": None})
    plot_learning_curve(log, tmp_path / "f.png", "t", dpi=40)
    assert _is_png(tmp_path / "f.png")
    plot_learning_curve(log[:1], tmp_path / "one.png", "one record", dpi=40)
    assert _is_png(tmp_path / "one.png")


def test_an_empty_log_is_refused(tmp_path) -> None:
    with pytest.raises(ValueError, match="eval log is empty"):
        plot_learning_curve([], tmp_path / "f.png", "t")
    assert not (tmp_path / "f.png").exists()


def test_a_log_without_returns_is_refused(tmp_path) -> None:
    log = [{"step": 100, "return_mean": None, "return_std": None, "normalized_score": None}]
    with pytest.raises(ValueError, match="no evaluation record has a return"):
        plot_learning_curve(log, tmp_path / "f.png", "t")
    assert not (tmp_path / "f.png").exists()
