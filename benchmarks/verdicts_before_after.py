"""The toy ablation's verdicts under Welch's t interval (today's, ``report/stats.py:
difference_interval``) beside the percentile bootstrap the stage used before issue 33, from
the same runs: one ``ablation_runs.csv`` (a ``toy-ablation`` artifact's per-run table).

The bootstrap is recomputed as the stage computed it then: 10 000 resamples of each group's
seeds, one ``np.random.default_rng(0)`` drawn in the stage's order (variants as they appear,
``q_accurate`` then ``selective``), 95 % percentile interval of the difference of means
against the same-backup baseline (``is_baseline``).

Usage: python benchmarks/verdicts_before_after.py <store>/toy-ablation/<key>/ablation_runs.csv
"""

from __future__ import annotations

import sys

import numpy as np
import pandas as pd

from domain_pipe.report.stats import difference_interval, verdict
from domain_pipe.stages.toy_ablation import is_baseline

RESAMPLES = 10_000  # the old ToyAblationParams.bootstrap
CLAIMS = ("q_accurate", "selective")


def percentile_bootstrap(a: np.ndarray, b: np.ndarray, rng: np.random.Generator):
    """The old ``bootstrap_difference``: 95 % percentile interval of mean(a) − mean(b)."""
    da = rng.choice(a, (RESAMPLES, len(a))).mean(axis=1)
    db = rng.choice(b, (RESAMPLES, len(b))).mean(axis=1)
    low, high = np.percentile(da - db, [2.5, 97.5])
    return float(low), float(high)


def rows(runs: pd.DataFrame) -> list[dict]:
    """One row per (variant, claim) with both intervals and verdicts."""
    rng = np.random.default_rng(0)
    out = []
    for variant, group in runs.groupby("variant", sort=False):
        baseline = runs[is_baseline(runs) & (runs["backup"] == group["backup"].iloc[0])]
        if is_baseline(group).all() or baseline.empty:
            continue
        for claim in CLAIMS:
            a, b = group[claim].to_numpy(float), baseline[claim].to_numpy(float)
            old = percentile_bootstrap(a, b, rng)
            new = difference_interval(a, b)
            out.append(
                {
                    "variant": variant,
                    "claim": claim,
                    "difference": a.mean() - b.mean(),
                    "bootstrap": old,
                    "bootstrap_verdict": verdict(*old),
                    "welch": new,
                    "welch_verdict": verdict(*new),
                }
            )
    return out


def main(argv: list[str] | None = None) -> list[dict]:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print(__doc__.strip().splitlines()[-1], file=sys.stderr)
        raise SystemExit(2)
    runs = pd.read_csv(args[0])
    if "penalty_states" not in runs:  # tables written before issue 22 have no such column
        runs["penalty_states"], runs["next_actions"] = "model", 0
    found = rows(runs)
    print("| variant | claim | difference | bootstrap 95 % | verdict | Welch 95 % | verdict |")
    print("|---|---|---|---|---|---|---|")
    for r in found:
        (bl, bh), (wl, wh) = r["bootstrap"], r["welch"]
        print(
            f"| {r['variant']} | {r['claim']} | {r['difference']:+.2f} | [{bl:+.2f}, {bh:+.2f}] "
            f"| {r['bootstrap_verdict']} | [{wl:+.2f}, {wh:+.2f}] | {r['welch_verdict']} |"
        )
    print(f"\n{len(found)} comparisons, each at 95 % (no multiplicity correction).")
    return found


if __name__ == "__main__":
    main()
