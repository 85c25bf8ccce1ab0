"""Multi-step jobs the CLI runs on the pipeline (no Typer here, no printing)."""

from __future__ import annotations

from dataclasses import dataclass

from domain_pipe.agents.model_based import paper_hyperparameters
from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.d4rl import read_d4rl
from domain_pipe.data.resolve import LEVELS, MUJOCO_ENVS, DatasetSource, read_local, resolve_dataset
from domain_pipe.errors import UserError
from domain_pipe.stages.import_dataset import data_file
from domain_pipe.store.hashing import file_sha256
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
    if env not in MUJOCO_ENVS:
        raise UserError(f"unknown env {env!r} (known: toy, {', '.join(MUJOCO_ENVS)})")
    if level not in LEVELS:
        raise UserError(f"make-dataset {env} needs LEVEL, one of {', '.join(LEVELS)}")
    values = {"env": env, **values}
    if level == "random":
        planned = pipeline.plan_stage("make-dataset-random", profile, values)
        return pipeline.execute(planned, {}, profile, device, hooks)
    sac_values = {k: v for k, v in values.items() if k in ("env", "seed")}
    sac = pipeline.execute(pipeline.plan_stage("train-sac-online", profile, sac_values), {},
                           profile, device, hooks)
    planned = pipeline.plan_stage("make-dataset-mujoco", profile, {**values, "level": level},
                                  {"sac": sac.ref})
    return pipeline.execute(planned, {"sac": sac.ref}, profile, device, hooks)


def export_minari(pipeline: Pipeline, dataset: Outcome, profile: str, device: str,
                  hooks: Hooks) -> Outcome:
    """Write a dataset artifact as a Minari dataset (its own cached artifact)."""
    meta = dataset.ref.manifest.get("dataset") or {}
    name = "-".join(p for p in (meta.get("env") or "data", meta.get("level")) if p)
    values = {"dataset_id": f"domain-pipe/{name}-v0"}
    planned = pipeline.plan_stage("export-minari", profile, values, {"dataset": dataset.ref})
    return pipeline.execute(planned, {"dataset": dataset.ref}, profile, device, hooks)


def dataset_artifact(pipeline: Pipeline, spec: str, profile: str, device: str,
                     hooks: Hooks) -> tuple[Outcome, DatasetSource]:
    """The dataset artifact for a ``--dataset`` value: a generated dataset (built on demand)
    or a local D4RL / Minari dataset imported into the store. Downstream stages take this;
    its manifest's ``dataset.source`` says where the data came from."""
    source = resolve_dataset(spec)
    hooks.log(f"dataset {source.describe()}")
    if source.kind == "generated":
        return make_generated(pipeline, source.env, source.level, profile, {}, device, hooks), source
    values = {"path": str(source.path.resolve()), "format": source.kind,
              "sha256": file_sha256(data_file(source.path, source.kind)),
              "env": source.env or "", "level": source.level or ""}
    planned = pipeline.plan_stage("import-dataset", profile, values)
    return pipeline.execute(planned, {}, profile, device, hooks), source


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


def fit_model(pipeline: Pipeline, spec: str, profile: str, values: dict, device: str,
              hooks: Hooks) -> tuple[Outcome, Outcome]:
    """(dataset artifact, fitted ensemble artifact) for a ``--dataset`` value."""
    dataset, _ = dataset_artifact(pipeline, spec, profile, device, hooks)
    inputs = {"dataset": dataset.ref}
    planned = pipeline.plan_stage("fit-model", profile, values, inputs)
    return dataset, pipeline.execute(planned, inputs, profile, device, hooks)


def eval_model_error(pipeline: Pipeline, spec: str, profile: str, values: dict, device: str,
                     hooks: Hooks, agent_key: str | None = None) -> Outcome:
    """Fig. 4's cumulative model error for a ``--dataset`` value (fits the model if needed);
    ``agent_key`` names a train-policy artifact whose policy drives the rollouts."""
    dataset, model = fit_model(pipeline, spec, profile, {}, device, hooks)
    inputs = {"dataset": dataset.ref, "model": model.ref}
    if agent_key is not None:
        agent = pipeline.store.get("train-policy", agent_key)
        if agent is None:
            raise UserError(f"--agent {agent_key}: no train-policy artifact with that key in the store")
        inputs["policy"] = agent
        values = {**values, "policy": "agent"}
    planned = pipeline.plan_stage("eval-model-error", profile, values, inputs)
    return pipeline.execute(planned, inputs, profile, device, hooks)


def train_policy(pipeline: Pipeline, spec: str, profile: str, values: dict, device: str,
                 hooks: Hooks) -> Outcome:
    """DOMAIN / COMBO / MOPO on a ``--dataset`` value; H and λ default to the paper's §5.1
    choice for that dataset unless ``values`` sets them."""
    dataset, model = fit_model(pipeline, spec, profile, {}, device, hooks)
    inputs = {"dataset": dataset.ref, "model": model.ref}
    defaults = {}
    if resolve_dataset(spec).env != "toy":
        horizon, lam = paper_hyperparameters(spec)
        defaults = {"rollout_length": horizon, "cql_lambda": lam}
    planned = pipeline.plan_stage("train-policy", profile, {**defaults, **values}, inputs)
    return pipeline.execute(planned, inputs, profile, device, hooks)
