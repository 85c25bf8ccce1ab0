"""The penalty-readings sections: DOMAIN's readings of ω beside the batch default, with the
diagnostics of where the penalty went (docs/design.md §6.4, §6.4e)."""

from __future__ import annotations

import numpy as np

from domain_pipe.report.section import ReportContext, Section, artifact_list
from domain_pipe.report.table2_sections import (
    DIRECTION,
    family_sentence,
    read_as_family,
    welch_comparison,
)
from domain_pipe.report.tables import Table, rounded, to_markdown
from domain_pipe.store.store import ArtifactRef

# -- the penalty readings ------------------------------------------------------------------
READINGS = ("state", "action", "batch", "factored")  # model_based_config.OMEGA_AT, in order
READING_METRICS = {  # final metric -> column
    "final_score": "score",
    "penalty_states_effective": "penalty states reached",
    "g_floor_share": "ĝ at its floor",
    "true_error_spearman": "Spearman(ℓ, true error)",
}


def readings_section(ctx: ReportContext) -> Section:
    """DOMAIN's four penalty readings on hopper-medium-replay (``readings-hopper``)."""
    return _readings_section(ctx, "readings-hopper", "readings", READINGS)


def halfcheetah_readings_section(ctx: ReportContext) -> Section:
    """The evidence's readings on halfcheetah-medium-replay (``readings-halfcheetah``: state and
    factored beside the batch default, Table 2's DOMAIN runs), for the default's choice
    (docs/design.md §6.4e)."""
    return _readings_section(
        ctx, "readings-halfcheetah", "readings-halfcheetah", ("state", "batch", "factored")
    )


BESIDE_BATCH = {"holds": "above batch", "does not hold": "below batch"}


def _readings_section(
    ctx: ReportContext, target: str, key: str, readings: tuple[str, ...]
) -> Section:
    """DOMAIN's penalty readings of one target: score and the diagnostics of where the penalty
    went (docs/design.md §6.4), mean ± sample std over seeds per reading, and each reading's
    score minus the batch default's with Welch's 95 % interval over seeds, the section's
    comparisons read as one Holm family (``read_as_family``: ``verdict`` the family's,
    ``verdict_alone`` the interval's)."""
    found = ctx.found.get(target, {})
    runs = [ref for ref in found.values() if ref.stage == "train-policy"]
    by_reading = {
        reading: [r for r in runs if (r.manifest.get("resolved") or {}).get("omega_at") == reading]
        for reading in readings
    }
    numbers: dict = {}
    compared = []
    for reading, chosen in by_reading.items():
        cells = numbers[reading] = {"seeds": len(chosen)}
        for metric in READING_METRICS:
            values = _metric(chosen, metric)
            cells[metric] = {
                "mean": rounded(values.mean(), 3) if len(values) else None,
                "std": rounded(values.std(ddof=1), 3) if len(values) > 1 else None,
            }
        pair = None if reading == "batch" else _beside_batch(chosen, by_reading.get("batch", []))
        cells["beside_batch"] = None if pair is None else welch_comparison(*pair)
        if pair is not None:
            compared.append((cells["beside_batch"], *pair))
    family = read_as_family(compared)  # the section's comparisons with batch: one Holm family
    rows = []
    for reading, cells in numbers.items():
        beside = cells["beside_batch"]
        if reading == "batch":
            compared_cells = ["", "the default"]
        elif beside is None:
            compared_cells = ["", "needs 2 seeds a side"]
        else:
            compared_cells = [_interval_text(beside), _supports(beside)]
        spreads = [_spread(cells[m]) for m in READING_METRICS]
        rows.append([reading, cells["seeds"], *spreads, *compared_cells])
    table = Table(
        key,
        ["reading", "seeds", *READING_METRICS.values(), "score − batch [95 %]", "supports"],
        rows,
        [
            "Mean ± sample std over seeds of each run's last evaluations. Penalty states "
            "reached: the model states the penalty's gradient on Q reaches per update (of the "
            "batch's model rows); ĝ at its floor: the share of pairs whose weight sits at the "
            "clip's floor; Spearman(ℓ, true error): ℓ against the simulator's true model error "
            "on fresh rollouts (agents/true_error_probe.py). Score − batch: the reading's mean "
            "score minus the batch default's, Welch's 95 % t interval over seeds (where both "
            "have at least 2); supports: "
            + (
                f"{family_sentence(family)} (the readings' comparisons with batch)."
                if family
                else "no reading compared with batch yet."
            )
        ],
        title=f"Penalty readings ({target})",
        digits=3,
    )
    datasets = sorted({"{env}-{level}".format(**r.manifest["dataset"]) for r in runs})
    md = [
        "DOMAIN (λ, H of the paper) with each reading of ω, "
        + (f"on {', '.join(datasets)}." if datasets else "no runs in the store yet."),
        "",
        to_markdown(table),
        readings_decision(numbers),
        ctx.missing_note(target),
        artifact_list(runs),
    ]
    extra = {"datasets": datasets, "keys": sorted(r.key for r in runs), "family": family}
    return Section(_READINGS_TITLES[target], "\n".join(md), [table], numbers, extra, bool(runs))


def readings_decision(numbers: dict) -> str:
    """What the comparisons with batch say for the default (docs/design.md §6.4e's rule): the
    readings above batch, or that none is; empty before any comparison."""
    compared = {r: c["beside_batch"] for r, c in numbers.items() if c.get("beside_batch")}
    if not compared:
        return ""
    above = [r for r, v in compared.items() if v["verdict"] == "holds"]
    if above:
        return (
            f"\n{' and '.join(above)} above batch at these seeds: by docs/design.md §6.4e's "
            "rule the default should become the cheapest of them (the code's default is batch)."
        )
    return (
        "\nNo reading is above batch at these seeds, so the default stays batch "
        "(docs/design.md §6.4e: the decision, its numbers and what would overturn it)."
    )


_READINGS_TITLES = {
    "readings-hopper": "Penalty readings (the default's choice, docs/design.md §6.4)",
    "readings-halfcheetah": "Penalty readings on halfcheetah-medium-replay (the evidence's, "
    "docs/design.md §6.4e)",
}


def _metric(runs: list[ArtifactRef], metric: str) -> np.ndarray:
    """(seeds,) the runs' final values of ``metric``, those that did not record it left out."""
    values = np.array([r.manifest["metrics"].get(metric) for r in runs], dtype=float)
    return values[np.isfinite(values)]


def _beside_batch(
    runs: list[ArtifactRef], batch: list[ArtifactRef]
) -> tuple[np.ndarray, np.ndarray] | None:
    """The reading's scores and the batch reading's, or None (fewer than 2 seeds a side)."""
    ours, theirs = _metric(runs, "final_score"), _metric(batch, "final_score")
    if min(len(ours), len(theirs)) < 2:
        return None
    return ours, theirs


def _supports(v: dict) -> str:
    """The family's verdict in the table's words; an interval that excludes 0 alone but not
    under Holm says so."""
    if v["verdict"] in BESIDE_BATCH:
        return BESIDE_BATCH[v["verdict"]]
    if v.get("verdict_alone", "inconclusive") != "inconclusive":
        return f"inconclusive ({DIRECTION[v['verdict_alone']]} batch alone, not under Holm)"
    return "inconclusive"


def _interval_text(v: dict) -> str:
    """ "+1.2 [-0.3, +2.7]"."""
    return f"{v['difference']:+.1f} [{v['low']:+.1f}, {v['high']:+.1f}]"


def _spread(cell: dict) -> str | None:
    """ "mean ± std", the mean alone for one seed, None for none."""
    if cell["mean"] is None:
        return None
    return f"{cell['mean']:.3f}" + (f" ± {cell['std']:.3f}" if cell["std"] is not None else "")
