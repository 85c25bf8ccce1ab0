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
    """DOMAIN's four penalty readings on hopper-medium-replay (``readings-hopper``), with the
    default reading §6.4e's rule gives over every evidence dataset's pick."""
    return _readings_section(ctx, "readings-hopper", "readings", READINGS, with_default=True)


def halfcheetah_readings_section(ctx: ReportContext) -> Section:
    """The evidence's readings on halfcheetah-medium-replay (``readings-halfcheetah``: state and
    factored beside the batch default, Table 2's DOMAIN runs), for the default's choice
    (docs/design.md §6.4e)."""
    return _readings_section(
        ctx, "readings-halfcheetah", "readings-halfcheetah", ("state", "batch", "factored")
    )


# the evidence's readings targets, one per dataset, and the readings each compares with batch
EVIDENCE_READINGS = {
    "readings-halfcheetah": ("state", "batch", "factored"),
    "readings-hopper": ("state", "batch", "factored"),  # as halfcheetah's (§6.4e)
}
# cheapest per update first, by docs/design.md §7.2's bench at the paper's sizes: state 40.9 ms,
# action 82.4 and batch 82.5 (the same cost within the bench's noise: the tie goes to the code's
# default, batch), factored batch's g work and more (§6.4e)
CHEAPEST_FIRST = ("state", "batch", "action", "factored")
RULE_SEEDS = 3  # §6.4e: at least 3 seeds a side for a dataset to pick
DEFAULT_READING = "batch"  # the code's default (ModelBasedConfig.omega_at resolves to it)


BESIDE_BATCH = {"holds": "above batch", "does not hold": "below batch"}


def readings_numbers(
    ctx: ReportContext, target: str, readings: tuple[str, ...]
) -> tuple[dict, list[ArtifactRef], int]:
    """(numbers, runs, family size) of one target's readings: per reading its seeds and the mean
    ± sample std of each final metric, and its score minus the batch default's with Welch's
    95 % interval over seeds, the target's comparisons read as one Holm family
    (``read_as_family``: ``verdict`` the family's, ``verdict_alone`` the interval's)."""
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
    return numbers, runs, family


def _readings_section(
    ctx: ReportContext,
    target: str,
    key: str,
    readings: tuple[str, ...],
    with_default: bool = False,
) -> Section:
    """DOMAIN's penalty readings of one target: score and the diagnostics of where the penalty
    went (docs/design.md §6.4) per reading, its comparisons with batch, the dataset's pick by
    §6.4e's rule and (``with_default``) the default the rule gives over every dataset."""
    numbers, runs, family = readings_numbers(ctx, target, readings)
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
    pick = dataset_pick(ctx, target)
    md = [
        "DOMAIN (λ, H of the paper) with each reading of ω, "
        + (f"on {', '.join(datasets)}." if datasets else "no runs in the store yet."),
        "",
        to_markdown(table),
        "",
        f"**The dataset's pick (docs/design.md §6.4e's rule):** {pick['text']}.",
    ]
    keys = sorted(r.key for r in runs)
    extra = {"datasets": datasets, "keys": keys, "family": family, "pick": pick}
    if with_default:
        picks = {t: pick if t == target else dataset_pick(ctx, t) for t in EVIDENCE_READINGS}
        extra["default"] = default = default_reading(picks)
        md += [
            "",
            "**The default reading (§6.4e's rule over the evidence's datasets):** "
            f"{default['text']}.",
        ]
    md += [ctx.missing_note(target), artifact_list(runs)]
    return Section(_READINGS_TITLES[target], "\n".join(md), [table], numbers, extra, bool(runs))


def dataset_pick(ctx: ReportContext, target: str) -> dict:
    """An evidence dataset's pick (``reading_pick``) from its readings target, over the readings
    the rule reads there (``EVIDENCE_READINGS``, their comparisons with batch one family)."""
    return reading_pick(readings_numbers(ctx, target, EVIDENCE_READINGS[target])[0])


def reading_pick(numbers: dict) -> dict:
    """One dataset's pick by docs/design.md §6.4e's rule as declared: with at least RULE_SEEDS
    seeds a side, the readings above batch under the family are the candidates; if none is,
    every reading not shown below batch and batch itself; the cheapest candidate per update.
    Returns {"pick": reading or None, "candidates": [...], "text": the sentence}."""
    compared = {r: c["beside_batch"] for r, c in numbers.items() if r != DEFAULT_READING}
    short = [r for r, c in numbers.items() if c["seeds"] < RULE_SEEDS]
    if short or any(v is None for v in compared.values()):
        missing = ", ".join(short) or "a comparison"
        text = f"none yet: the rule needs {RULE_SEEDS} seeds a side ({missing} short)"
        return {"pick": None, "candidates": [], "text": text}
    above = [r for r, v in compared.items() if v["verdict"] == "holds"]
    if above:
        candidates, why = above, f"{' and '.join(above)} above batch under the family"
    else:
        kept = [r for r, v in compared.items() if v["verdict"] != "does not hold"]
        below = [r for r in compared if r not in kept]
        candidates = [DEFAULT_READING, *kept]
        why = (
            "no reading above batch under the family"
            + (f", {', '.join(below)} below it" if below else "")
            + f"; the candidates: {', '.join(candidates)}"
        )
    pick = min(candidates, key=CHEAPEST_FIRST.index)
    text = f"{pick} ({why}; the cheapest per update)"
    return {"pick": pick, "candidates": candidates, "text": text}


def default_reading(picks: dict[str, dict]) -> dict:
    """The default by §6.4e's rule from each evidence dataset's pick (``reading_pick``): the
    reading every dataset picks; where they differ, the one more datasets pick, then the
    cheaper. Returns {"reading": reading or None, "picks": {target: reading}, "text": ...}."""
    chosen = {t: p["pick"] for t, p in picks.items()}
    said = ", ".join(
        f"{t.removeprefix('readings-')} picks {r or 'nothing yet'}" for t, r in chosen.items()
    )
    if any(r is None for r in chosen.values()):
        text = f"not decided ({said}); the code's default stays {DEFAULT_READING}"
        return {"reading": None, "picks": chosen, "text": text}
    counts = {r: list(chosen.values()).count(r) for r in chosen.values()}
    reading = min(counts, key=lambda r: (-counts[r], CHEAPEST_FIRST.index(r)))
    change = "it stays the code's default"
    if reading != DEFAULT_READING:
        change = (
            f"by the rule it replaces {DEFAULT_READING}; the code's default and the evidence's "
            f"DOMAIN rows follow once rebuilt with it (until then the code's is {DEFAULT_READING})"
        )
    return {"reading": reading, "picks": chosen, "text": f"{reading} ({said}): {change}"}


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
