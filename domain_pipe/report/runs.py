"""Comparing runs: which parameters differ between them, and their evaluation metrics over
training overlaid in one figure (mean ± std over the seeds of each variant).

Used by the ``sweep-table`` stage (a column per differing parameter) and by ``domain-pipe
compare``. Plain data in, files out: nothing here reads the store, and matplotlib is imported
only to draw.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SEED = "seed"  # the parameter that tells a variant's runs apart (never a variant's own)


def flat_params(params: Mapping, prefix: str = "") -> dict[str, str]:
    """Nested params as {dotted path: the value as JSON text} (comparable and hashable)."""
    out: dict[str, str] = {}
    for name, value in params.items():
        if isinstance(value, Mapping):
            out.update(flat_params(value, f"{prefix}{name}."))
        else:
            out[f"{prefix}{name}"] = json.dumps(value, sort_keys=True)
    return out


def differing_params(params: Sequence[Mapping], skip: Iterable[str] = ()) -> list[str]:
    """Dotted paths of the parameters whose value differs between the runs (a path that some
    run lacks counts as differing), in path order, leaving out ``skip``."""
    flats = [flat_params(p) for p in params]
    paths = sorted(set().union(*flats) - set(skip)) if flats else []
    return [path for path in paths if len({flat.get(path) for flat in flats}) > 1]


def param_value(params: Mapping, path: str) -> object:
    """The value at a dotted path (None where the run has none); lists as their JSON text."""
    value: object = params
    for name in path.split("."):
        value = value.get(name) if isinstance(value, Mapping) else None
    return json.dumps(value) if isinstance(value, list) else value


@dataclass
class Curve:
    """One run's evaluation log: ``records`` as the trainers write them (``step`` and metrics)."""

    variant: str  # what the run's differing params say (runs of one variant are its seeds)
    records: list[dict]


def overlay_figure(
    curves: Sequence[Curve],
    metric: str,
    title: str,
    path: Path,
    reference: tuple[str, float] | None = None,
) -> list[str]:
    """``metric`` over gradient steps, one line per variant: the mean over its seeds at each
    step, a ±1 std band (sample std) where at least two seeds have the step, and ``n`` seeds in
    the legend; ``title`` may hold a second line; written as ``path`` (.png, or .svg by its
    suffix). The y axis spans 0 and every value, so that no difference is zoomed into a trend;
    ``reference`` (label, value) is a dashed line across, e.g. the data's behaviour score.

    Returns: the variants drawn, in order.
    Raises:
        ValueError: no run logged ``metric``.
    """
    by_variant: dict[str, list[list[dict]]] = {}
    for curve in curves:
        points = [r for r in curve.records if as_number(r.get(metric)) is not None]
        if points:
            by_variant.setdefault(curve.variant, []).append(points)
    if not by_variant:
        raise ValueError(f"no run logged {metric!r}")
    from matplotlib.figure import Figure  # drawn only here: the table needs no matplotlib

    from domain_pipe.report.figures import save_png, save_svg

    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.subplots()
    low, high = 0.0, 0.0
    for variant, runs in by_variant.items():
        steps = sorted({r["step"] for run in runs for r in run})
        values = [
            [as_number(r[metric]) for run in runs for r in run if r["step"] == s] for s in steps
        ]
        mean = np.array([np.mean(v) for v in values])
        std = np.array([np.std(v, ddof=1) if len(v) > 1 else np.nan for v in values])
        line = ax.plot(steps, mean, marker="o", markersize=3, label=f"{variant} (n={len(runs)})")
        if len(runs) > 1:
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2, linewidth=0,
                            color=line[0].get_color())  # fmt: skip
        band = np.concatenate([mean, mean - np.nan_to_num(std), mean + np.nan_to_num(std)])
        low, high = min(low, float(np.min(band))), max(high, float(np.max(band)))
    if reference is not None:
        ax.axhline(reference[1], color="0.3", linestyle="--", linewidth=1.0, label=reference[0])
        low, high = min(low, reference[1]), max(high, reference[1])
    margin = 0.05 * ((high - low) or 1.0)
    ax.set_ylim(low - margin, high + margin)
    ax.axhline(0.0, color="0.6", linewidth=0.6)
    banded = any(len(r) > 1 for r in by_variant.values())
    ax.set(xlabel="gradient step", ylabel=f"{metric} (mean over seeds)")
    ax.set_title(title, fontsize=9)
    ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
    legend_title = "variant (n seeds)" + ("; band: ±1 sample std" if banded else "")
    ax.legend(fontsize=7, title=legend_title, title_fontsize=7)
    fig.tight_layout()
    if path.suffix == ".svg":
        save_svg(fig, path)
    else:
        save_png(fig, path)
    return list(by_variant)


def as_number(value: object) -> float | None:
    """A logged metric as a float; None for a missing, non-numeric, boolean or NaN value."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return None if math.isnan(value) else float(value)
