"""How an artifact reads in ``domain-pipe list`` / ``show``: the formatters that stages share in
the ``summarise`` of their ``StageSpec`` (plain Python: nothing heavy to import)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def number(value: Any, spec: str = ".3g") -> str:
    """``value`` formatted with ``spec`` when it is a number, else as it is."""
    return format(value, spec) if isinstance(value, (int, float)) else str(value)


def metrics_of(manifest: Mapping) -> Mapping:
    """The manifest's metrics ({} when it has none)."""
    metrics = manifest.get("metrics")
    return metrics if isinstance(metrics, Mapping) else {}


def dataset_summary(manifest: Mapping) -> str:
    """``5000 transitions, 5 episodes`` ("" when the metrics do not say)."""
    metrics = metrics_of(manifest)
    if "transitions" in metrics and "episodes" in metrics:
        return f"{metrics['transitions']} transitions, {metrics['episodes']} episodes"
    return ""
