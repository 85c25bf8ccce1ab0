"""The report's peer-check section: our method beside a reference implementation's own.

A peer check (``benchmarks/peer_check.py``) trains OfflineRL-Kit's MOPO or COMBO and ours on
the same dataset at the same steps, evaluations, H and penalty weight. ``peer_check.py --bundle
DIR`` puts its JSON (both sides' curves and settings) and PNG into a results bundle as
``DIR/peer-checks/ALGO-DATASET.json|.png``; ``report --results DIR`` shows each as a row (each
side's score over seeds, the difference with Welch's interval, what it supports) and its figure.
A seed's score is the mean of its last evaluations, as every score of the report.

What a row supports (docs/design.md §5.3, declared before the evidence-settings runs): the
checks at the evidence's own settings (``settings: evidence``) with 2 seeds a side or more are
one family of k: "ours ahead" / "Kit ahead" by Holm over their Welch p-values at a family-wise
5 %, "equal within ±3" by TOST at 5 %/k each (Bonferroni), else "not shown different". The
checks at Kit's suggested settings are context, each read alone the same way (k = 1).
"""

from __future__ import annotations

import json
import shutil
import statistics
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from domain_pipe.agents.model_based_config import ModelBasedConfig
from domain_pipe.core.errors import UserError
from domain_pipe.report.stats import difference_interval, equivalent, family_verdicts, verdict

PEER_DIR = "peer-checks"  # in a results bundle
# a seed's score: the mean of its last evaluations, as many as a run's final score takes
LAST_EVALS = ModelBasedConfig.score_last_evals
MARGIN = 3.0  # normalised points: "equal" only inside ±MARGIN by TOST (declared in §5.3)
FAMILY_ERROR = 0.05  # the family-wise error rate of the evidence-settings checks
READS = {"holds": "ours ahead", "does not hold": "Kit ahead"}


@dataclass(frozen=True)
class PeerCheck:
    """One peer check as its JSON records it."""

    name: str  # ALGO-DATASET
    bundle: Path
    algo: str
    dataset: str
    behaviour: float | None  # the dataset's behaviour score
    steps: int
    eval_every: int
    eval_episodes: int
    kit_commit: str
    ours: dict[int, float]  # seed -> score
    kit: dict[int, float]
    settings: str = "kit"  # kit: Kit's suggested H and weight; evidence: the evidence's own

    @property
    def in_family(self) -> bool:
        """Read in the evidence-settings family (2 seeds a side or more)."""
        return self.settings == "evidence" and min(len(self.ours), len(self.kit)) >= 2

    @property
    def figure(self) -> Path:
        return self.bundle / PEER_DIR / f"{self.name}.png"


def seed_score(curve: list) -> float:
    """A seed's score from its curve of (step, score): the mean of its last ``LAST_EVALS``
    evaluations."""
    return statistics.fmean(float(score) for _, score in curve[-LAST_EVALS:])


def read_peer_check(path: Path) -> PeerCheck:
    """A peer check's JSON. Raises UserError (one line) on a file that is not one."""

    def scores(side: dict) -> dict[int, float]:
        return {int(r["seed"]): seed_score(r["curve"]) for r in side["runs"] if r["curve"]}

    try:
        data = json.loads(path.read_text())
        return PeerCheck(
            name=path.stem,
            bundle=path.parent.parent,
            algo=data["algo"],
            dataset=data["dataset"]["name"],
            behaviour=data["dataset"].get("behaviour_score"),
            steps=int(data["steps"]),
            eval_every=int(data["eval_every"]),
            eval_episodes=int(data["eval_episodes"]),
            kit_commit=str(data["kit"]["commit"]),
            ours=scores(data["ours"]),
            kit=scores(data["kit"]),
            settings=str(data.get("settings", "kit")),
        )
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise UserError(f"{path}: not a peer-check JSON ({type(e).__name__}: {e})") from None


def peer_checks(bundles: list[Path]) -> list[PeerCheck]:
    """Every peer check of the bundles, by name; a name in several bundles counts once (the
    first bundle given)."""
    found: dict[str, PeerCheck] = {}
    for bundle in bundles:
        for path in sorted((bundle / PEER_DIR).glob("*.json")):
            check = read_peer_check(path)
            found.setdefault(check.name, check)
    return list(found.values())


def _cell(scores: list[float]) -> str:
    if len(scores) < 2:
        return f"{scores[0]:.1f} (1)" if scores else "–"
    return f"{statistics.fmean(scores):.1f} ± {statistics.stdev(scores):.1f} ({len(scores)})"


def compare(
    ours: list[float], kit: list[float], family_verdict: str | None = None, family_size: int = 1
) -> dict:
    """Each side's seed scores, the difference of means and Welch's 95 % interval with what it
    supports: "ours ahead" / "Kit ahead" (``family_verdict``, the family's Holm verdict, or the
    interval's own when read alone), "equal within ±MARGIN" (TOST at FAMILY_ERROR /
    ``family_size``), else "not shown different"; no interval under 2 seeds a side."""
    out: dict = {"ours": ours, "kit": kit, "interval_95": None, "family_size": family_size}
    out["difference"] = statistics.fmean(ours) - statistics.fmean(kit) if ours and kit else None
    if min(len(ours), len(kit)) < 2:
        out["reads"] = "one seed a side: a size of effect, no interval"
        return out
    a, b = np.array(ours), np.array(kit)
    low, high = difference_interval(a, b)
    out["interval_95"] = [low, high]
    found = family_verdict or verdict(low, high)
    if found in READS:
        out["reads"] = READS[found]
    elif equivalent(a, b, MARGIN, level=1 - FAMILY_ERROR / family_size):
        out["reads"] = f"equal within ±{MARGIN:g}"
    else:
        out["reads"] = "not shown different"
    return out


def comparison(check: PeerCheck) -> dict:
    """``compare`` on a check's seed scores, read alone."""
    return compare(list(check.ours.values()), list(check.kit.values()))


def comparisons(checks: list[PeerCheck]) -> list[dict]:
    """``compare`` for every check: those ``in_family`` read as one family (Holm for a
    difference, TOST with Bonferroni for equality), the others alone (``family_size`` 1)."""
    family = [c for c in checks if c.in_family]
    pairs = [(np.array(list(c.ours.values())), np.array(list(c.kit.values()))) for c in family]
    found = family_verdicts(pairs, level=1 - FAMILY_ERROR)
    verdicts = dict(zip([c.name for c in family], found, strict=True))
    return [
        compare(list(c.ours.values()), list(c.kit.values()), verdicts[c.name], len(family))
        if c.in_family
        else comparison(c)
        for c in checks
    ]


def _settings(check: PeerCheck) -> str:
    return {"evidence": "the evidence's"}.get(check.settings, "Kit's suggested")


def _difference(c: dict) -> str:
    diff = "–" if c["difference"] is None else f"{c['difference']:+.1f}"
    if c["interval_95"]:
        diff += f" [{c['interval_95'][0]:+.1f}, {c['interval_95'][1]:+.1f}]"
    return diff


def peer_section(checks: list[PeerCheck], out_dir: Path) -> tuple[str, list[dict]]:
    """The section's Markdown (figures copied into ``out_dir`` as ``peer-NAME.png``) and its
    numbers for results.json."""
    read = comparisons(checks)
    k = sum(c.in_family for c in checks)
    lines = [
        "## Peer checks: ours beside OfflineRL-Kit's own",
        "",
        "Each row trains OfflineRL-Kit's implementation (as its `run_*.py` runs it) and ours on "
        "the same generated dataset, at the same gradient steps, evaluations, H and penalty "
        "weight (`benchmarks/peer_check.py`, docs/design.md §5.3): either Kit's suggested H and "
        "weight given to both, or ours exactly as the evidence ran it with its H, weight and "
        "rollout batch given to Kit. A seed's score is the mean of "
        f"its last {LAST_EVALS} evaluations; mean ± sample std over seeds (the count in "
        "brackets); the difference's interval is Welch's 95 % over seeds. What a row supports "
        f"(the rule declared before the runs): the {k} check(s) at the evidence's settings with "
        f'2 seeds a side are one family, "ours ahead" / "Kit ahead" by Holm at a '
        f'family-wise {FAMILY_ERROR:.0%}, "equal within ±{MARGIN:g}" (normalised points) by '
        f'TOST at {FAMILY_ERROR:.0%}/{max(k, 1)} each, else "not shown different"; the checks '
        "at Kit's suggested settings are context, each read alone by the same rule.",
        "",
        "| check | settings | data (its mean episode score) | budget | ours | OfflineRL-Kit | "
        "ours − Kit [95 %] | supports |",
        "|---|---|---|---|---|---|---|---|",
    ]
    numbers = []
    for check, c in zip(checks, read, strict=True):
        behaviour = "?" if check.behaviour is None else f"{check.behaviour:.1f}"
        how = "family" if check.in_family else "alone"
        lines.append(
            f"| {check.algo.upper()} | {_settings(check)} | {check.dataset} ({behaviour}) | "
            f"{check.steps} steps, eval every {check.eval_every} × {check.eval_episodes} | "
            f"{_cell(c['ours'])} | {_cell(c['kit'])} (Kit {check.kit_commit}) | "
            f"{_difference(c)} | {c['reads']} ({how}) |"
        )
        numbers.append(
            {"name": check.name, "algo": check.algo, "dataset": check.dataset,
             "settings": check.settings, "in_family": check.in_family} | c
        )  # fmt: skip
    lines.append("")
    for check in checks:
        if check.figure.is_file():
            name = f"peer-{check.name}.png"
            shutil.copyfile(check.figure, out_dir / name)
            lines += [f"![{name}]({name}) (from `{check.bundle}/{PEER_DIR}/{check.name}.json`)", ""]
    return "\n".join(lines) + "\n", numbers


def peer_summary(checks: list[PeerCheck]) -> str:
    """The summary's sentence: each check's difference, interval and reading, with its
    settings, budget and seeds."""
    parts = [
        f"{check.algo.upper()} on {check.dataset} at {_settings(check)} settings "
        f"({check.steps} steps, {len(c['ours'])}/{len(c['kit'])} seeds): ours − Kit "
        f"{_difference(c)}, {c['reads']}"
        for check, c in zip(checks, comparisons(checks), strict=True)
    ]
    return "; ".join(parts) + "."
