"""What the stage commands plan and run (no Typer here, no printing).

A command is planned in full before anything runs: its upstream comes from the graph's own
nodes (a generated dataset is the ``stages.yaml`` node that makes it, with that node's inputs,
e.g. ``sac-hopper -> hopper-medium``), and the command's own stage is planned against those
nodes exactly as a graph node of that stage without node-level params would be. Per-dataset
defaults (the paper's H and λ) are derived by the stage from its dataset input, so a graph node
and the equivalent command plan the same key.
"""

from __future__ import annotations

from dataclasses import dataclass

from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.d4rl import read_d4rl
from domain_pipe.data.resolve import LEVELS, MUJOCO_ENVS, DatasetSource, read_local, resolve_dataset
from domain_pipe.errors import UserError
from domain_pipe.stages.identity import dataset_identity
from domain_pipe.stages.import_dataset import data_file
from domain_pipe.store.hashing import file_sha256
from domain_pipe.store.pipeline import Hooks, Outcome, Pipeline, PlannedNode
from domain_pipe.store.store import ArtifactRef

Plan = list[PlannedNode]  # upstream first; the command's own node last
DATASET_STAGES = ("make-dataset-toy", "make-dataset-random", "make-dataset-mujoco")


@dataclass
class LoadedDataset:
    batch: TransitionBatch
    source: DatasetSource
    outcome: Outcome | None  # the make-dataset artifact when the data is generated


def dataset_node(pipeline: Pipeline, env: str, level: str | None) -> str:
    """The graph node that generates ``env``/``level`` data (UserError if the graph has none)."""
    if env == "toy" and level is not None:
        raise UserError("the toy MDP has no dataset levels; drop LEVEL")
    if env != "toy" and env not in MUJOCO_ENVS:
        raise UserError(f"unknown env {env!r} (known: toy, {', '.join(MUJOCO_ENVS)})")
    if env != "toy" and level is None:
        raise UserError(f"make-dataset {env} needs LEVEL, one of {', '.join(LEVELS)}")
    if env != "toy" and level not in LEVELS:
        raise UserError(f"unknown level {level!r} for {env}; one of {', '.join(LEVELS)}")
    for name, node in pipeline.spec.nodes.items():
        if node.stage in DATASET_STAGES and dataset_identity(node.stage, node.params) == (
            env,
            level,
        ):
            return name
    name = "-".join(part for part in (env, level) if part)
    raise UserError(f"{pipeline.spec.path} has no node that makes {name} data")


def plan_generated(
    pipeline: Pipeline, env: str, level: str | None, profile: str, values: dict | None = None
) -> Plan:
    """The graph's plan for the project's own ``env``/``level`` dataset; ``values`` override the
    dataset node's params (``seed`` seeds every stage of the chain, as ``repro --seed``)."""
    values = dict(values or {})
    seed = values.pop("seed", None)
    node = dataset_node(pipeline, env, level)
    return pipeline.plan(node, profile, {node: values} if values else None, seed)


def plan_dataset(pipeline: Pipeline, spec: str, profile: str) -> tuple[Plan, DatasetSource]:
    """The plan whose last node is the dataset artifact of a ``--dataset`` value: generated
    data (the graph's node) or a local D4RL / Minari dataset imported into the store (its
    manifest's ``dataset.source`` says where it came from)."""
    source = resolve_dataset(spec)
    if source.kind == "generated":
        return plan_generated(pipeline, source.env, source.level, profile), source
    values = {
        "path": str(source.path.resolve()),
        "format": source.kind,
        "sha256": file_sha256(data_file(source.path, source.kind)),
        "env": source.env or "",
        "level": source.level or "",
    }
    return [pipeline.plan_stage("import-dataset", profile, values)], source


def plan_fit_model(pipeline: Pipeline, spec: str, profile: str, values: dict | None = None) -> Plan:
    """Dataset plan, then the ensemble fitted on it."""
    plan, _ = plan_dataset(pipeline, spec, profile)
    inputs = {"dataset": plan[-1]}
    return [*plan, pipeline.plan_stage("fit-model", profile, values or {}, inputs)]


def plan_on_model(
    pipeline: Pipeline,
    stage: str,
    spec: str,
    profile: str,
    values: dict,
    extra: dict[str, ArtifactRef] | None = None,
) -> Plan:
    """Dataset and model plan, then ``stage`` on both (plus ``extra`` existing artifacts)."""
    plan = plan_fit_model(pipeline, spec, profile)  # [..., dataset, model]
    inputs = {"dataset": plan[-2], "model": plan[-1], **(extra or {})}
    return [*plan, pipeline.plan_stage(stage, profile, values, inputs)]


def agent_input(pipeline: Pipeline, agent_key: str) -> ArtifactRef:
    """The train-policy artifact named by ``--agent KEY``."""
    agent = pipeline.store.get("train-policy", agent_key)
    if agent is None:
        raise UserError(f"--agent {agent_key}: no train-policy artifact with that key in the store")
    return agent


def load_dataset(
    pipeline: Pipeline, spec: str, profile: str, device: str, hooks: Hooks
) -> LoadedDataset:
    """Resolve ``spec`` and read it; generated data is built on demand."""
    source = resolve_dataset(spec)
    if source.kind != "generated":
        return LoadedDataset(read_local(source), source, None)
    plan = plan_generated(pipeline, source.env, source.level, profile)
    outcome = pipeline.run(plan, profile, device, hooks)[-1]
    batch = read_d4rl(outcome.ref.file("dataset"))
    batch.source = f"generated:{outcome.ref.stage}/{outcome.ref.key}"
    return LoadedDataset(batch, source, outcome)


def export_minari(
    pipeline: Pipeline, dataset: Outcome, profile: str, device: str, hooks: Hooks
) -> Outcome:
    """Write a dataset artifact as a Minari dataset (its own cached artifact)."""
    meta = dataset.ref.manifest.get("dataset") or {}
    name = "-".join(p for p in (meta.get("env") or "data", meta.get("level")) if p)
    values = {"dataset_id": f"domain-pipe/{name}-v0"}
    planned = pipeline.plan_stage("export-minari", profile, values, {"dataset": dataset.ref})
    return pipeline.execute(planned, {"dataset": dataset.ref}, profile, device, hooks)
