"""Have the learning curves flattened where they are scored? (issue 44 item 1; the rule of
docs/design.md §7.2, declared before the runs it judges.)

A dataset's scores are taken "where the curves have flattened" at step N when, for every method
of the dataset, the least-squares slope of its mean curve over seeds through its last ``WINDOW``
evaluations up to N is below ``THRESHOLD`` normalised points per 1000 gradient steps; otherwise
the evidence is "early learning at N steps". The Table 2 section and its summary line apply it
(``report/table2_sections.py``); ``benchmarks/flattening.py`` prints it for any bundles.
"""

from __future__ import annotations

import json

import numpy as np

WINDOW = 8  # evaluations the slope is fitted over (8 × 1000 steps at the cpu profile)
THRESHOLD = 0.5  # normalised points per 1000 steps
SCORE_EVALS = 5  # a run's score: the mean of its last 5 evaluations (ModelBasedConfig)

Curve = list[tuple[int, float]]  # (gradient step, normalised score)


def slope(steps: np.ndarray, scores: np.ndarray) -> tuple[float, float]:
    """Least-squares slope of ``scores`` on ``steps`` per 1000 steps, and its standard error
    (from the residuals, n − 2 degrees of freedom; nan with fewer than 3 points)."""
    x = np.asarray(steps, float) / 1000.0
    y = np.asarray(scores, float)
    if len(x) < 3:
        return float("nan"), float("nan")
    xc = x - x.mean()
    b = float((xc * (y - y.mean())).sum() / (xc**2).sum())
    residual = y - (y.mean() + b * xc)
    se = float(np.sqrt((residual**2).sum() / (len(x) - 2) / (xc**2).sum()))
    return b, se


def mean_curve(curves: list[Curve]) -> tuple[np.ndarray, np.ndarray]:
    """Steps every curve has, and the mean score over the curves at each."""
    common = sorted(set.intersection(*(set(s for s, _ in c) for c in curves)))
    by = [dict(c) for c in curves]
    return np.array(common), np.array([np.mean([c[s] for c in by]) for s in common])


def measure(runs: list[dict], window: int = WINDOW, threshold: float = THRESHOLD) -> dict:
    """The rule over ``runs`` ({dataset, group, seed, curve}; a group is a method):
    {window, threshold, datasets: {dataset: {flat, step, groups: {group: {seeds, last_step,
    score, slope, slope_se, flat}}}}}; ``step`` is the last step every group reached. A slope of
    nan (fewer than 3 evaluations) is not flat."""
    out: dict = {"window": window, "threshold": threshold, "datasets": {}}
    by_group: dict[tuple[str, str], list[dict]] = {}
    for run in runs:
        if run["curve"]:
            by_group.setdefault((run["dataset"], run["group"]), []).append(run)
    for (dataset, group), members in sorted(by_group.items()):
        steps, scores = mean_curve([m["curve"] for m in members])
        b, se = slope(steps[-window:], scores[-window:])
        entry = out["datasets"].setdefault(dataset, {"groups": {}})
        entry["groups"][group] = {
            "seeds": sorted(m["seed"] for m in members),
            "last_step": int(steps[-1]),
            "score": float(np.mean(scores[-SCORE_EVALS:])),
            "slope": b,
            "slope_se": se,
            "flat": bool(b < threshold),
        }
    for entry in out["datasets"].values():
        entry["flat"] = all(g["flat"] for g in entry["groups"].values())
        entry["step"] = min(g["last_step"] for g in entry["groups"].values())
    return out


def read_curve(ref) -> Curve:
    """A train-policy artifact's (step, normalised score) evaluations from its ``eval_log``."""
    path = ref.file("eval_log")
    if path is None or not path.is_file():
        return []
    records = (json.loads(line) for line in path.read_text().splitlines() if line.strip())
    return [
        (int(r["step"]), float(r["normalized_score"]))
        for r in records
        if r.get("normalized_score") is not None
    ]


def early_learning(result: dict) -> list[str]:
    """The datasets of ``measure``'s result whose curves have not flattened."""
    return [d for d, entry in result["datasets"].items() if not entry["flat"]]


def sentence(result: dict) -> str:
    """The rule's reading in one sentence, with each dataset's steepest method."""
    parts = []
    for dataset, entry in result["datasets"].items():
        group, g = max(entry["groups"].items(), key=lambda item: item[1]["slope"])
        state = "flattened" if entry["flat"] else "not flattened"
        parts.append(
            f"{dataset} {state} at {entry['step']} steps (steepest: {group} "
            f"{g['slope']:+.2f} ± {g['slope_se']:.2f} points per 1000 steps)"
        )
    early = early_learning(result)
    steps = ", ".join(sorted({str(result["datasets"][d]["step"]) for d in early}))
    head = (
        f"**Early learning at {steps} steps**"
        if early
        else "**Scored where the curves have flattened**"
    )
    return (
        f"{head} by docs/design.md §7.2's rule (every method's mean curve over seeds, the slope "
        f"of a line through its last {result['window']} evaluations below "
        f"{result['threshold']:g} normalised points per 1000 steps): {'; '.join(parts)}."
    )
