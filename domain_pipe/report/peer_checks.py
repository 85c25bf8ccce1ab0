"""The report's peer-check section: our method beside a reference implementation's own.

A peer check (``benchmarks/peer_check.py``) trains OfflineRL-Kit's MOPO or COMBO and ours on
the same dataset at the same steps, evaluations, H and penalty weight. ``peer_check.py --bundle
DIR`` puts its JSON (both sides' curves and settings) and PNG into a results bundle as
``DIR/peer-checks/ALGO-DATASET.json|.png``; ``report --results DIR`` shows each as a row (each
side's score over seeds, the difference with Welch's interval, what it supports) and its figure.
A seed's score is the mean of its last evaluations, as every score of the report.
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
from domain_pipe.report.stats import difference_interval, verdict

PEER_DIR = "peer-checks"  # in a results bundle
# a seed's score: the mean of its last evaluations, as many as a run's final score takes
LAST_EVALS = ModelBasedConfig.score_last_evals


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


def compare(ours: list[float], kit: list[float]) -> dict:
    """Each side's seed scores, the difference of means and Welch's 95 % interval with what it
    supports ("ours ahead", "Kit ahead", "inconclusive"; no interval under 2 seeds a side)."""
    out: dict = {"ours": ours, "kit": kit, "interval_95": None}
    out["difference"] = statistics.fmean(ours) - statistics.fmean(kit) if ours and kit else None
    if min(len(ours), len(kit)) < 2:
        out["reads"] = "one seed a side: a size of effect, no interval"
        return out
    low, high = difference_interval(np.array(ours), np.array(kit))
    out["interval_95"] = [low, high]
    out["reads"] = {"holds": "ours ahead", "does not hold": "Kit ahead"}.get(
        verdict(low, high), "inconclusive"
    )
    return out


def comparison(check: PeerCheck) -> dict:
    """``compare`` on a check's seed scores."""
    return compare(list(check.ours.values()), list(check.kit.values()))


def peer_section(checks: list[PeerCheck], out_dir: Path) -> tuple[str, list[dict]]:
    """The section's Markdown (figures copied into ``out_dir`` as ``peer-NAME.png``) and its
    numbers for results.json."""
    lines = [
        "## Peer checks: ours beside OfflineRL-Kit's own",
        "",
        "Each row trains OfflineRL-Kit's implementation (as its `run_*.py` runs it) and ours on "
        "the same generated dataset, at the same gradient steps, evaluations, H and penalty "
        "weight (`benchmarks/peer_check.py`, docs/design.md §5.3). A seed's score is the mean of "
        f"its last {LAST_EVALS} evaluations; mean ± sample std over seeds (the count in "
        "brackets); the difference's interval is Welch's 95 % over seeds.",
        "",
        "| check | data (behaviour score) | budget | ours | OfflineRL-Kit | ours − Kit [95 %] | "
        "supports |",
        "|---|---|---|---|---|---|---|",
    ]
    numbers = []
    for check in checks:
        c = comparison(check)
        diff = "–" if c["difference"] is None else f"{c['difference']:+.1f}"
        if c["interval_95"]:
            diff += f" [{c['interval_95'][0]:+.1f}, {c['interval_95'][1]:+.1f}]"
        behaviour = "?" if check.behaviour is None else f"{check.behaviour:.1f}"
        lines.append(
            f"| {check.algo.upper()} | {check.dataset} ({behaviour}) | {check.steps} steps, "
            f"eval every {check.eval_every} × {check.eval_episodes} | {_cell(c['ours'])} | "
            f"{_cell(c['kit'])} (Kit {check.kit_commit}) | {diff} | {c['reads']} |"
        )
        numbers.append({"name": check.name, "algo": check.algo, "dataset": check.dataset} | c)
    lines.append("")
    for check in checks:
        if check.figure.is_file():
            name = f"peer-{check.name}.png"
            shutil.copyfile(check.figure, out_dir / name)
            lines += [f"![{name}]({name}) (from `{check.bundle}/{PEER_DIR}/{check.name}.json`)", ""]
    return "\n".join(lines) + "\n", numbers


def peer_summary(checks: list[PeerCheck]) -> str:
    """The summary's sentence: each check's difference, interval and reading, with its budget
    and seeds."""
    parts = []
    for check in checks:
        c = comparison(check)
        diff = "–" if c["difference"] is None else f"{c['difference']:+.1f}"
        if c["interval_95"]:
            diff += f" [{c['interval_95'][0]:+.1f}, {c['interval_95'][1]:+.1f}]"
        parts.append(
            f"{check.algo.upper()} on {check.dataset} ({check.steps} steps, "
            f"{len(c['ours'])}/{len(c['kit'])} seeds): ours − Kit {diff}, {c['reads']}"
        )
    return "; ".join(parts) + "."
