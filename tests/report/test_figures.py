"""Figures: every plot writes a real PNG of the declared size with stable bytes; empty inputs."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure

from domain_pipe.data.batch import TransitionBatch
from domain_pipe.envs.toy import toy_mean, toy_std
from domain_pipe.report.figures import plot_model_error, save_png
from domain_pipe.report.toy_figures import (
    ERROR_SCALE,
    model_data_error_figure,
    plot_model_data_error,
    plot_toy_data,
    plot_toy_model,
    plot_toy_q,
    toy_data_figure,
    toy_model_figure,
    toy_q_figure,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
DPI = 40  # small images: fast tests


def _png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk, after checking the signature."""
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, f"{path.name} is not a PNG"
    assert data[12:16] == b"IHDR"
    assert data.rstrip(b"\x00").endswith(b"IEND\xaeB`\x82")  # complete file
    return struct.unpack(">II", data[16:24])


def _table(scale: float = 1.0) -> list[dict]:
    return [
        {"horizon": h, "mean": scale * h**1.5, "std": 0.1 * scale * h, "starts": 8}
        for h in (1, 3, 5, 7)
    ]


def _toy_batch(n: int = 200, seed: int = 0) -> TransitionBatch:
    rng = np.random.default_rng(seed)
    a = np.clip(rng.normal(0, 0.35, (n, 1)), -1, 1).astype(np.float32)
    s = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
    s_next = np.clip(toy_mean(a) + toy_std(a) * rng.standard_normal(a.shape), -1, 1).astype(
        np.float32
    )
    timeouts = np.zeros(n, bool)
    timeouts[9::10] = True
    return TransitionBatch(
        s, a, s[:, 0].copy(), s_next, np.zeros(n, bool), timeouts, np.arange(0, n, 10)
    )


def _model_table(grid: int = 41) -> dict[str, np.ndarray]:
    a = np.linspace(-1, 1, grid)
    return {
        "action": a,
        "true_mean": np.clip(toy_mean(a), -1, 1),
        "true_std": toy_std(a),
        "model_mean": np.clip(toy_mean(a), -1, 1) + 0.05 * a,
        "model_spread": 0.1 * np.abs(a) ** 2,
        "model_std": np.full(grid, 0.05),
    }


def _q_curves(grid: int = 41) -> tuple[np.ndarray, dict[str, list[np.ndarray]]]:
    a = np.linspace(-1, 1, grid)
    return a, {
        "domain": [-((a - 0.1) ** 2) + i * 0.01 for i in range(3)],
        "combo": [-((a + 0.2) ** 2) + 0.5 + i * 0.02 for i in range(2)],
    }


def _error_data(n: int = 300, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, n)
    s_next = toy_mean(a) + rng.normal(0, 0.1, n)
    return {"action": a, "next_state": s_next, "error": np.abs(s_next - toy_mean(a))}


# -- figures.py ---------------------------------------------------------------------------------
def test_model_error_figure_is_a_png_of_its_size(tmp_path) -> None:
    path = tmp_path / "fig4.png"
    plot_model_error({"hopper-medium": _table(), "walker2d-medium": _table(2.0)}, path)
    assert _png_size(path) == (5 * 120, int(3.4 * 120))


def test_model_error_figure_bytes_are_stable_and_data_dependent(tmp_path) -> None:
    a, b, c = tmp_path / "a.png", tmp_path / "b.png", tmp_path / "c.png"
    plot_model_error({"x": _table()}, a)
    plot_model_error({"x": _table()}, b)
    plot_model_error({"x": _table(3.0)}, c)
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


def test_model_error_figure_of_no_datasets_still_draws_axes(tmp_path) -> None:
    path = tmp_path / "empty.png"
    with pytest.warns(UserWarning, match="legend"):
        plot_model_error({}, path)
    _png_size(path)


def test_save_png_has_no_software_stamp_and_honours_dpi(tmp_path) -> None:
    fig = Figure(figsize=(2, 1))
    fig.subplots().plot([0, 1], [1, 0])
    save_png(fig, tmp_path / "f.png", dpi=30)
    assert _png_size(tmp_path / "f.png") == (60, 30)
    assert b"Software" not in (tmp_path / "f.png").read_bytes()


# -- toy_figures.py -----------------------------------------------------------------------------
def test_toy_data_figure_and_its_summary(tmp_path) -> None:
    batch = _toy_batch()
    path = tmp_path / "fig6a.png"
    summary = plot_toy_data(batch, path, bins=20, dpi=DPI)
    assert _png_size(path) == (8 * DPI, int(3.2 * DPI))
    a = batch.actions[:, 0]
    assert summary["action_share_abs_below_0.6"] == pytest.approx(np.mean(np.abs(a) < 0.6))
    assert summary["action_std"] == pytest.approx(a.std())


def test_toy_data_summary_known_values(tmp_path) -> None:
    batch = _toy_batch(n=10)
    batch.actions[:, 0] = [-0.9, -0.7, -0.5, -0.1, 0.0, 0.0, 0.1, 0.5, 0.7, 0.9]
    summary = plot_toy_data(batch, tmp_path / "f.png", bins=5, dpi=DPI)
    assert summary["action_share_abs_below_0.6"] == pytest.approx(0.6)
    assert summary["action_std"] == pytest.approx(float(np.std(batch.actions[:, 0])))


def test_toy_data_figure_depends_on_the_data(tmp_path) -> None:
    plot_toy_data(_toy_batch(seed=0), tmp_path / "a.png", bins=20, dpi=DPI)
    plot_toy_data(_toy_batch(seed=0), tmp_path / "b.png", bins=20, dpi=DPI)
    plot_toy_data(_toy_batch(seed=1), tmp_path / "c.png", bins=20, dpi=DPI)
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    assert (tmp_path / "a.png").read_bytes() != (tmp_path / "c.png").read_bytes()


@pytest.mark.filterwarnings(
    "ignore:invalid value:RuntimeWarning", "ignore:Degrees of freedom:RuntimeWarning"
)
def test_toy_data_of_an_empty_batch_draws_and_reports_nan(tmp_path) -> None:
    empty = np.zeros((0, 1), np.float32)
    batch = TransitionBatch(
        empty,
        empty,
        np.zeros(0, np.float32),
        empty,
        np.zeros(0, bool),
        np.zeros(0, bool),
        np.zeros(0, np.int64),
    )
    with pytest.warns(RuntimeWarning, match="empty"):
        summary = plot_toy_data(batch, tmp_path / "f.png", bins=5, dpi=DPI)
    _png_size(tmp_path / "f.png")
    assert np.isnan(summary["action_share_abs_below_0.6"]) and np.isnan(summary["action_std"])


def test_toy_data_figure_shows_the_state_space_and_n() -> None:
    ax = toy_data_figure(_toy_batch(n=200), bins=20).axes[0]
    assert ax.get_ylim() == (-1.1, 1.1)  # all of [-1, 1], not zoomed
    assert "n=200 transitions" in ax.get_title()


def test_toy_model_figure_is_a_png(tmp_path) -> None:
    path = tmp_path / "fig6b.png"
    plot_toy_model(_model_table(), 5, path, DPI)
    assert _png_size(path) == (5 * DPI, int(3.4 * DPI))


def test_toy_model_figure_names_its_elites_and_widens_for_a_model_outside_the_states() -> None:
    table = _model_table()
    ax = toy_model_figure(table, 5).axes[0]
    low, high = ax.get_ylim()
    assert low == -1.1 and 1.1 <= high < 1.3  # the state space, and the model's top (1.15)
    assert "spread over 5 elites" in [t.get_text() for t in ax.get_legend().get_texts()][1]
    table["model_mean"] = table["model_mean"] + 1.0  # the model predicts s' up to ~2
    low, high = toy_model_figure(table, 5).axes[0].get_ylim()
    assert low == -1.1 and high >= float((table["model_mean"] + table["model_spread"]).max())


def test_toy_model_figure_ignores_extra_columns_but_needs_its_own(tmp_path) -> None:
    table = _model_table()
    del table["model_std"]  # not plotted
    plot_toy_model(table, 5, tmp_path / "ok.png", DPI)
    _png_size(tmp_path / "ok.png")
    del table["model_spread"]
    with pytest.raises(KeyError, match="model_spread"):
        plot_toy_model(table, 5, tmp_path / "missing.png", DPI)
    assert not (tmp_path / "missing.png").exists()


def test_toy_q_figure_is_a_png(tmp_path) -> None:
    a, curves = _q_curves()
    path = tmp_path / "fig6d.png"
    plot_toy_q(a, curves, 0.35, "300 steps", path, dpi=DPI)
    assert _png_size(path) == (5 * DPI, int(3.4 * DPI))


def test_toy_q_figure_bands_only_over_two_seeds_with_the_sample_std() -> None:
    """DOMAIN has 3 seeds (a band of ±1 sample std), a 1-seed COMBO draws no band; n of each in
    the legend, the budget in the title and 0 on the y axis (every Q here is above 0.4 but for
    DOMAIN's, which reach 0.02 at most)."""
    a, curves = _q_curves()
    curves["combo"] = curves["combo"][:1]
    ax = toy_q_figure(a, curves, 0.35, "300 steps").axes[0]
    assert [t.get_text() for t in ax.get_legend().get_texts()][1:] == [
        "COMBO (n=1 seeds)",
        "DOMAIN (n=3 seeds)",
    ]
    bands = ax.collections  # the behaviour region is a patch, not a collection
    assert len(bands) == 1
    top = bands[0].get_paths()[0].vertices[:, 1].max()
    q = np.stack(curves["domain"])
    assert top == pytest.approx(float((q.mean(0) + q.std(0, ddof=1)).max()))
    low, high = ax.get_ylim()
    assert low <= float(q.min()) and high >= 0.5
    assert ax.get_title().endswith("300 steps")


def test_toy_q_algorithm_without_seeds_is_refused(tmp_path) -> None:
    a, _ = _q_curves()
    with pytest.raises(ValueError, match="no seeds"):
        plot_toy_q(a, {"domain": []}, 0.35, "300 steps", tmp_path / "f.png", dpi=DPI)
    assert not (tmp_path / "f.png").exists()


def test_model_data_error_figure_is_a_png(tmp_path) -> None:
    path = tmp_path / "fig6c.png"
    plot_model_data_error(_error_data(), 0.35, 5, path, dpi=DPI)
    assert _png_size(path) == (5 * DPI, int(3.4 * DPI))


@pytest.mark.parametrize("scale", [0.0, 1.0, 10.0])
def test_model_data_error_colours_on_a_fixed_scale_whatever_the_errors(scale) -> None:
    data = _error_data()
    data["error"] = scale * data["error"]
    fig = model_data_error_figure(data, 0.35, 5)
    assert fig.axes[0].collections[0].get_clim() == ERROR_SCALE
    assert "fixed scale 0–0.5" in fig.axes[1].get_ylabel()  # the colour bar
    assert "n=300 transitions, H=5" in fig.axes[0].get_title()


def test_model_data_error_without_points_is_refused(tmp_path) -> None:
    data = {k: np.zeros(0) for k in ("action", "next_state", "error")}
    with pytest.raises(ValueError, match="no model transitions"):
        plot_model_data_error(data, 0.35, 5, tmp_path / "f.png", dpi=DPI)
    assert not (tmp_path / "f.png").exists()


def _robustness_cells(episodes: int):
    import pandas as pd

    physics = pd.DataFrame(
        [
            {"env": "hopper", "policy": "abcd1234ef", "gravity": g, "friction": f,
             "episodes": episodes, "score_mean": 40.0 + g + f, "score_std": 1.0,
             "policy_steps": 300, "policy_seed": 0}
            for g in (1.0, 2.0) for f in (0.5, 1.0)
        ]
    )  # fmt: skip
    attacks = pd.DataFrame(
        [
            {"env": "hopper", "policy": "abcd1234ef", "attack": "ra", "epsilon": e,
             "episodes": episodes, "score_mean": 44.0 - 10 * e, "score_std": 2.0,
             "policy_steps": 300, "policy_seed": 0}
            for e in (0.0, 0.1, 0.2)
        ]
    )  # fmt: skip
    return physics, attacks


@pytest.mark.parametrize("episodes", [1, 5])
def test_fig8_uses_fixed_scales_and_states_n(episodes) -> None:
    """Scores within 41–45 are drawn on the fixed 0–100 colour scale and axis (no auto-zoom
    into noise); the legend says n episodes, and a ±std band is drawn only where n ≥ 2."""
    from domain_pipe.report.robustness_figures import robustness_figure

    fig = robustness_figure(*_robustness_cells(episodes))
    heatmap = fig.axes[0]
    curves = next(ax for ax in fig.axes if "RA" in ax.get_title())
    assert heatmap.images[0].get_clim() == (0.0, 100.0)
    assert any("fixed scale 0–100" in ax.get_ylabel() for ax in fig.axes)  # the colour bar
    low, high = curves.get_ylim()
    assert low <= 0 and high >= 100
    labels = [t.get_text() for t in curves.get_legend().get_texts()]
    assert labels == [f"hopper (n={episodes} episodes)"]
    assert bool(curves.collections) == (episodes >= 2)  # the band
    title = fig.texts[0].get_text()  # the suptitle
    assert f"{episodes} episode(s) per cell" in title
    assert "policy abcd1234 (seed 0, 300 training steps)" in title


def test_an_overlay_draws_its_reference_line_inside_the_axis(tmp_path, monkeypatch) -> None:
    """The behaviour score as a dashed line across: in the legend, and the y axis spans it
    even when every curve stays below it."""
    import domain_pipe.report.figures as figures
    from domain_pipe.report.runs import Curve, overlay_figure

    drawn = []
    monkeypatch.setattr(figures, "save_png", lambda fig, path: drawn.append(fig))
    curves = [Curve("a", [{"step": s, "score": 2.0 * s} for s in (1, 2, 3)])]
    assert overlay_figure(curves, "score", "t", tmp_path / "f.png", ("behaviour (40.0)", 40.0))
    ax = drawn[0].axes[0]
    assert ax.get_ylim()[1] > 40.0 > 6.0
    assert "behaviour (40.0)" in [t.get_text() for t in ax.get_legend().get_texts()]
    drawn.clear()
    overlay_figure(curves, "score", "t", tmp_path / "g.png")
    assert drawn[0].axes[0].get_ylim()[1] < 40.0
