"""Peer-check JSONs for the tests (the fields ``report/peer_checks.py`` reads)."""

from __future__ import annotations

import json
from pathlib import Path

from domain_pipe.report.peer_checks import PEER_DIR


def peer_json(ours: list[float], kit: list[float], behaviour: float | None = 10.8) -> dict:
    """A peer check whose seed i scores ours[i] / kit[i]: 7 evaluations, the first two far off
    (so only the last 5 make the score)."""

    def curve(score: float) -> list[list[float]]:
        return [[1000 * (i + 1), score + (50.0 if i < 2 else 0.0)] for i in range(7)]

    dataset = {"name": "hopper-medium-replay", "behaviour_score": behaviour}
    return {
        "algo": "mopo", "dataset": dataset, "steps": 7000, "eval_every": 1000,
        "eval_episodes": 5,
        "ours": {"runs": [{"seed": i, "curve": curve(x)} for i, x in enumerate(ours)]},
        "kit": {"commit": "e3ce697", "runs": [{"seed": i, "curve": curve(x)}
                                             for i, x in enumerate(kit)]},
    }  # fmt: skip


def write_check(bundle: Path, data: dict, name: str = "mopo-hopper-medium-replay") -> Path:
    path = bundle / PEER_DIR / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))
    return path
