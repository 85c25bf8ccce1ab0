"""What every report section shares: the context it reads, the ``Section`` it returns, the
train-policy runs as a frame and the collapsed list of the artifacts it came from."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from domain_pipe.agents.model_based_config import method_of
from domain_pipe.report.tables import Table
from domain_pipe.store.store import ArtifactRef

Found = Mapping[str, Mapping[str, ArtifactRef]]  # target -> node -> artifact


@dataclass
class Section:
    """One part of the report.

    ``markdown`` shows ``tables`` (each rendered by ``tables.to_markdown``) among its prose;
    ``numbers`` is every number the tables print (``results.json["tables"][name]``), ``extra``
    the other numbers (per-seed values, keys, files); a section with ``built`` False has no
    artifact to show (the README names it, and its command, once).
    """

    title: str
    markdown: str
    tables: list[Table] = field(default_factory=list)
    numbers: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    built: bool = True  # False: nothing of it is built (the README lists it under "Not built here")


@dataclass
class ReportContext:
    profile: str
    out: Path
    found: Found
    missing: Mapping[str, list[str]]  # target -> nodes not in the store
    reps: int  # rliable's bootstrap resamples
    seed: int
    # a results bundle's side folders (not artifacts: benchmarks' JSON) -> their files, e.g.
    # "mechanism-checks" -> [paired-*.json, control-*.json]; empty for a report from a store
    checks: Mapping[str, list[Path]] = field(default_factory=dict)

    def missing_note(self, target: str) -> str:
        """An italic line naming the ``repro`` command that builds the target's missing nodes,
        or "" when none is missing."""
        nodes = self.missing.get(target, [])
        if not nodes:
            return ""
        return (
            f"\n*{len(nodes)} of this section's artifacts are missing; build them with "
            f"`domain-pipe repro {target} --profile {self.profile}`.*\n"
        )


POLICY_COLUMNS = (
    "node",
    "dataset",
    "method",
    "seed",
    "score",
    "source",
    "behaviour_score",
    "steps",
    "wall_s",
    "model_key",
    "key",
)


def policy_rows(artifacts: Mapping[str, ArtifactRef]) -> pd.DataFrame:
    """One row per train-policy artifact, with ``POLICY_COLUMNS`` (dataset is ``env-level``,
    method the ``METHODS`` entry of its params, score the manifest's ``final_score``, source
    ``source_kind``'s word, behaviour_score the dataset's normalised score where its manifest
    records it)."""
    rows = []
    for node, ref in artifacts.items():
        if ref.stage != "train-policy":
            continue
        m, data = ref.manifest, ref.manifest.get("dataset") or {}
        rows.append(
            {
                "node": node,
                "dataset": f"{data.get('env')}-{data.get('level')}",
                "method": method_of(m["params"]["method"]),
                "seed": m["params"]["seed"],
                "score": m["metrics"].get("final_score"),
                "source": source_kind(data.get("source") or ""),
                "behaviour_score": data.get("behaviour_score"),
                "steps": m["metrics"].get("steps"),
                "wall_s": m.get("timing", {}).get("wall_s"),
                "model_key": m["inputs"]["model"]["key"],
                "key": ref.key,
            }
        )
    return pd.DataFrame(rows, columns=list(POLICY_COLUMNS))


def source_kind(source: str) -> str:
    """generated | D4RL | Minari | unknown, from a dataset manifest's ``source``."""
    if source.startswith("generated"):
        return "generated"
    return "Minari" if "minari" in source.lower() else "D4RL" if source else "unknown"


def artifact_list(refs: Iterable[ArtifactRef]) -> str:
    """A collapsed Markdown list of the artifacts a section came from ("" for none)."""
    pairs = sorted({(r.stage, r.key) for r in refs})
    if not pairs:
        return ""
    items = "\n".join(f"- `{stage}/{key}`" for stage, key in pairs)
    return f"\n<details><summary>{len(pairs)} artifact(s)</summary>\n\n{items}\n\n</details>\n"
