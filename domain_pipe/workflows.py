"""Multi-step jobs the CLI runs on the pipeline (no Typer here, no printing)."""

from __future__ import annotations

from dataclasses import dataclass

from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.d4rl import read_d4rl
from domain_pipe.data.resolve import DatasetSource, read_local, resolve_dataset
from domain_pipe.errors import UserError
from domain_pipe.store.dag import Hooks, Outcome, Pipeline


@dataclass
class LoadedDataset:
    batch: TransitionBatch
    source: DatasetSource
    outcome: Outcome | None  # the make-dataset artifact when the data is generated


def make_generated(pipeline: Pipeline, env: str, level: str | None, profile: str,
                   values: dict, device: str, hooks: Hooks) -> Outcome:
    """Build (or reuse) the project's own dataset for ``env`` / ``level``."""
    if env == "toy":
        if level is not None:
            raise UserError("the toy MDP has no dataset levels; drop LEVEL")
        planned = pipeline.plan_stage("make-dataset-toy", profile, values)
        return pipeline.execute(planned, {}, profile, device, hooks)
    raise UserError(f"unknown env {env!r} for make-dataset (known: toy)")


def load_dataset(pipeline: Pipeline, spec: str, profile: str, device: str,
                 hooks: Hooks) -> LoadedDataset:
    """Resolve ``spec`` (SPEC §4.3) and read it; generated data is built on demand."""
    source = resolve_dataset(spec)
    if source.kind != "generated":
        return LoadedDataset(read_local(source), source, None)
    outcome = make_generated(pipeline, source.env, source.level, profile, {}, device, hooks)
    batch = read_d4rl(outcome.ref.file("dataset"))
    batch.source = f"generated:{outcome.ref.stage}/{outcome.ref.key}"
    return LoadedDataset(batch, source, outcome)
