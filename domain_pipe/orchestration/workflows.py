"""What the stage commands plan and run (no Typer here, no printing).

A command is planned in full before anything runs: its upstream comes from the graph's own
nodes (a generated dataset is the ``stages.yaml`` node that makes it, with that node's inputs,
e.g. ``sac-hopper -> hopper-medium``), and the command's own stage is planned against those
nodes exactly as a graph node of that stage without node-level params would be. Per-dataset
defaults (the paper's H and λ) are derived by the stage from its dataset input, so a graph node
and the equivalent command plan the same key.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from domain_pipe.core.errors import UserError
from domain_pipe.data.resolve import LEVELS, MUJOCO_ENVS, DatasetSource, read_local, resolve_dataset
from domain_pipe.data.validate import dataset_env
from domain_pipe.envs.registry import env_from_name, get_env_spec
from domain_pipe.stages.identity import dataset_identity
from domain_pipe.stages.import_dataset import data_file
from domain_pipe.store.hashing import file_sha256
from domain_pipe.store.pipeline import Hooks, Outcome, Pipeline, PlannedNode
from domain_pipe.store.plan import BadParam
from domain_pipe.store.store import ArtifactRef

if TYPE_CHECKING:
    from domain_pipe.data.batch import TransitionBatch

Plan = list[PlannedNode]  # upstream first; the command's own node last
DATASET_STAGES = ("make-dataset-toy", "make-dataset-random", "make-dataset-mujoco")


class Given:
    """The options a user gave, as parameter values, remembering which option set each one.

    Args:
        options: parameter path (``method.total_steps``) -> (option name, value); a value of
            None was not given (the params' own default applies).
    """

    def __init__(self, options: dict[str, tuple[str, Any]]):
        self.values = {path: v for path, (_, v) in options.items() if v is not None}
        self.names = {path: name for path, (name, _) in options.items()}

    @contextmanager
    def named(self) -> Iterator[None]:
        """Report a parameter error as the option that set it (``--steps: must be > 0``)."""
        try:
            yield
        except BadParam as e:
            option = self.names.get(e.field)
            if option is None:
                raise
            raise UserError(f"{option}: {e.problem}") from None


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


def plan_dataset(
    pipeline: Pipeline, spec: str, profile: str, env: str | None = None
) -> tuple[Plan, DatasetSource]:
    """The plan whose last node is the dataset artifact of a ``--dataset`` value: generated
    data (the graph's node) or a local D4RL / Minari dataset imported into the store (its
    manifest's ``dataset.source`` says where it came from).

    A local dataset is read and checked here, before anything is planned, and its env is
    ``env`` (``--env``), else the env its name names, else the one env its dims fit.

    Raises:
        UserError: ``env`` contradicts the dataset, or a local dataset is malformed or of
            an env nothing tells.
    """
    if env is not None:
        check_env_option(env)  # an unknown --env is refused first
    source = resolve_dataset(spec)
    if source.kind == "generated":
        if env is not None and env_from_name(env) != source.env:
            raise UserError(f"--env {env} does not match --dataset {spec} (a {source.env} dataset)")
        return plan_generated(pipeline, source.env, source.level, profile), source
    resolved = dataset_env(read_local(source), env, source.env)
    values = {
        "path": str(source.path.resolve()),
        "format": source.kind,
        "sha256": file_sha256(data_file(source.path, source.kind)),
        "env": resolved,
        "level": source.level or "",
    }
    return [pipeline.plan_stage("import-dataset", profile, values)], source


def check_env_option(env: str) -> str:
    """The base env of ``--env ENV``; UserError naming the option when it is unknown."""
    try:
        return get_env_spec(env_from_name(env)).name
    except UserError as e:
        raise UserError(f"--env {env}: {e}") from None


def planned_env(dataset: PlannedNode | ArtifactRef) -> str | None:
    """The env of a planned dataset node, or of a finished artifact (its manifest's dataset)."""
    if isinstance(dataset, PlannedNode):
        return dataset_identity(dataset.stage.name, dataset.material["params"])[0]
    return (dataset.manifest.get("dataset") or {}).get("env")


def check_values(pipeline: Pipeline, stage: str, profile: str, values: list[dict]) -> None:
    """Refuse a bad option value before the upstream is planned (which reads and fingerprints
    code): each entry of ``values`` over the profile's params. The dataset's ``input_defaults``
    (H, λ) are left at their dataclass defaults here; the stage's checks pass on those, so what
    this refuses the full plan refuses too."""
    for entry in values:
        pipeline.planner.resolve_params(stage, profile, entry)


def plan_fit_model(
    pipeline: Pipeline, spec: str, profile: str, values: dict | None = None, env: str | None = None
) -> Plan:
    """Dataset plan, then the ensemble fitted on it."""
    check_values(pipeline, "fit-model", profile, [values or {}])
    plan, _ = plan_dataset(pipeline, spec, profile, env)
    inputs = {"dataset": plan[-1]}
    return [*plan, pipeline.plan_stage("fit-model", profile, values or {}, inputs)]


def plan_many_on_dataset(
    pipeline: Pipeline,
    stage: str,
    spec: str,
    profile: str,
    values: list[dict],
    env: str | None = None,
) -> Plan:
    """Dataset plan (resolved once), then one ``stage`` node per entry of ``values`` on it
    alone, in order: a stage with no model input (``train-bc``)."""
    check_values(pipeline, stage, profile, values)
    plan, _ = plan_dataset(pipeline, spec, profile, env)
    inputs = {"dataset": plan[-1]}
    return [*plan, *(pipeline.plan_stage(stage, profile, v, inputs) for v in values)]


def plan_on_model(
    pipeline: Pipeline,
    stage: str,
    spec: str,
    profile: str,
    values: dict,
    extra: dict[str, tuple[str, ArtifactRef]] | None = None,
    env: str | None = None,
    model: ArtifactRef | None = None,
) -> Plan:
    """Dataset and model plan, then ``stage`` on both (plus ``extra`` existing artifacts);
    see ``plan_many_on_model``."""
    return plan_many_on_model(pipeline, stage, spec, profile, [values], extra, env, model)


def plan_many_on_model(
    pipeline: Pipeline,
    stage: str,
    spec: str,
    profile: str,
    values: list[dict],
    extra: dict[str, tuple[str, ArtifactRef]] | None = None,
    env: str | None = None,
    model: ArtifactRef | None = None,
    model_per_seed: bool = False,
) -> Plan:
    """Dataset and model plan (resolved once: a local dataset is read and hashed once), then
    one ``stage`` node per entry of ``values`` on both, in order, after the upstream.

    Args:
        extra: input name -> (the option that named it, an existing artifact), e.g.
            ``{"policy": ("--agent", ref)}``; it must come from data of the same env.
        model: an existing fit-model artifact (``--model KEY``) to use instead of fitting one;
            it must have been fitted on this very dataset. Every entry shares it.
        model_per_seed: fit a model per entry's ``seed`` (fit-model's seed = the run's, as the
            graph's ``model-{env}-{level}-s{seed}`` nodes do); False: one model, fit-model's
            default seed, for every entry (``--shared-model``).
    """
    check_values(pipeline, stage, profile, values)
    plan, _ = plan_dataset(pipeline, spec, profile, env)
    dataset = plan[-1]
    if model is None:
        seeds = [v.get("seed") if model_per_seed else None for v in values]
        distinct = list(dict.fromkeys(seeds))  # one model per distinct seed, in order
        fitted_by_seed = {}
        for seed in distinct:
            given = {} if seed is None else {"seed": seed}
            check_values(pipeline, "fit-model", profile, [given])
            fitted = pipeline.plan_stage("fit-model", profile, given, {"dataset": dataset})
            if len(distinct) > 1:  # a plan names each node once (node names are not in keys)
                fitted = replace(fitted, node=f"fit-model-s{seed}")
            fitted_by_seed[seed] = fitted
            plan.append(fitted)
        models = [fitted_by_seed[seed] for seed in seeds]
    else:
        models = [model] * len(values)
        fitted_on = model.manifest.get("inputs", {}).get("dataset", {}).get("key")
        if fitted_on != dataset.key:
            raise UserError(
                f"--model {model.key} was fitted on dataset {fitted_on}, not on --dataset "
                f"{spec} ({dataset.key})"
            )
    for option, ref in (extra or {}).values():
        theirs, ours = planned_env(ref), planned_env(dataset)
        if theirs != ours:
            raise UserError(f"{option} {ref.key} was trained on {theirs} data, not on {ours}")
    refs = {name: ref for name, (_, ref) in (extra or {}).items()}
    return [
        *plan,
        *(
            pipeline.plan_stage(stage, profile, v, {"dataset": dataset, "model": fitted, **refs})
            for v, fitted in zip(values, models)
        ),
    ]


def stored_artifact(pipeline: Pipeline, stage: str, option: str, key: str) -> ArtifactRef:
    """The ``stage`` artifact named by ``--option KEY``: a full key, a unique prefix or
    ``STAGE/KEY``, as ``show`` takes them (``catalog.find``)."""
    from domain_pipe.orchestration.catalog import NoSuchArtifact, find

    named, _, bare = key.strip().rpartition("/")
    if named and named != stage:
        raise UserError(f"{option} {key}: that names a {named} artifact; give a {stage} one")
    try:
        return find(pipeline.store, f"{stage}/{bare}")
    except NoSuchArtifact:
        raise UserError(f"{option} {key}: no {stage} artifact with that key in the store") from None
    except UserError as e:
        raise UserError(f"{option} {key}: {e}") from None


@dataclass
class DatasetState:
    """A ``--dataset`` value as ``dataset info``/``validate`` see it, without building anything.

    Attributes:
        batch: the data when it is on disk (a local file, or a generated dataset built before).
        plan: for generated data, the plan that makes it; ``missing`` its nodes not yet built.
    """

    source: DatasetSource
    env: str | None
    batch: TransitionBatch | None
    plan: Plan
    missing: list[str]
    env_problem: str | None = None  # why no env fits the data (validate refuses it)
    behaviour: dict | None = None  # generated from a trained policy: its run (make_dataset_mujoco)


def inspect_dataset(
    pipeline: Pipeline, spec: str, profile: str, env: str | None = None
) -> DatasetState:
    """Read a ``--dataset`` value if it exists; never builds (see DatasetState)."""
    source = resolve_dataset(spec)
    if source.kind != "generated":
        batch = read_local(source)
        try:
            resolved, problem = dataset_env(batch, env, source.env), None
        except UserError as e:
            if env or source.env:
                raise  # the dims contradict the env given or named
            resolved, problem = None, str(e)  # nothing tells the env: no score in `info`
        return DatasetState(source, resolved, batch, [], [], problem)
    plan, _ = plan_dataset(pipeline, spec, profile, env)
    statuses = pipeline.status(plan, profile)
    missing = [s.node for s in statuses if s.state != "cached"]
    batch = None
    if not missing:
        ref = pipeline.store.get(plan[-1].stage.name, plan[-1].key)
        from domain_pipe.data.d4rl import read_d4rl

        batch = read_d4rl(ref.file("dataset"))
        batch.source = f"generated:{ref.stage}/{ref.key}"
        behaviour = (ref.manifest.get("dataset") or {}).get("behaviour")
        return DatasetState(source, source.env, batch, plan, missing, behaviour=behaviour)
    return DatasetState(source, source.env, batch, plan, missing)


def export_minari(
    pipeline: Pipeline, dataset: Outcome, profile: str, device: str, hooks: Hooks
) -> Outcome:
    """Write a dataset artifact as a Minari dataset (its own cached artifact, a user run of
    make-dataset)."""
    meta = dataset.ref.manifest.get("dataset") or {}
    name = "-".join(p for p in (meta.get("env") or "data", meta.get("level")) if p)
    values = {"dataset_id": f"domain-pipe/{name}-v0"}
    planned = pipeline.plan_stage("export-minari", profile, values, {"dataset": dataset.ref})
    return pipeline.execute(
        planned, {"dataset": dataset.ref}, profile, device, hooks, user="make-dataset"
    )


# The report's targets, and the stages of each target's nodes it reads.
REPORT_TARGETS = {
    "table2": ("train-policy",),
    "references": ("train-bc",),  # Table 2's BC reference (docs/design.md §5.6)
    "readings-halfcheetah": ("train-policy",),
    "mechanism": ("train-policy",),  # does ℓ see the model's error (docs/design.md §6.4c)
    "mechanism-noise0": ("train-policy",),  # rule 1's next step: DOMAIN with disc_noise 0
    "mechanism-2layers": ("train-policy",),  # its second setting: 2-layer discriminators
    "readings-hopper": ("train-policy",),
    "table5": ("sweep-table",),
    "table44": ("sweep-table",),
    # the cost table reads the policies and models; its build-time table every stage of the chain
    "cost": (
        "train-policy",
        "fit-model",
        "train-sac-online",
        "make-dataset-mujoco",
        "make-dataset-random",
        "import-dataset",
    ),
    # the evidence build's cost (docs/design.md §7.2): every stage of its chain
    "evidence": (
        "train-policy",
        "fit-model",
        "train-sac-online",
        "make-dataset-mujoco",
    ),
    "fig4": ("eval-model-error",),
    "fig6": ("plot-toy-data", "plot-toy-model", "toy-q-analysis"),
    "toy-ablation": ("toy-ablation",),
    "fig7": ("train-policy",),
    "fig8": ("robustness",),
}


def plan_report(pipeline: Pipeline, profile: str) -> tuple[PlannedNode, dict[str, ArtifactRef]]:
    """The report node over what the store holds of the report's targets under ``profile``:
    each existing artifact an input (``in_<target>/<node>``), each missing one named in its
    params. Returns the planned node and its inputs (input name -> artifact)."""
    inputs, missing = report_inputs(pipeline, profile)
    values = {"profile": profile, "missing": missing}
    planned = pipeline.plan_stage("report", profile, values, inputs)
    return planned, inputs


def report_inputs(
    pipeline: Pipeline,
    profile: str,
    results: Sequence[ArtifactRef] = (),
    use_store: bool = True,
) -> tuple[dict[str, ArtifactRef], list[str]]:
    """The artifacts of the report's targets under ``profile`` (input name -> artifact) and the
    ``<target>/<node>`` of those missing.

    A node's artifact is the store's (``use_store``) or a results bundle's record with its key;
    else the same computation built by other code (``results.find_record``: the same stage,
    params and inputs; params may differ in those the host chose, ``precision: auto``).
    """
    from domain_pipe.orchestration.results import find_record
    from domain_pipe.stages.report import input_name

    inputs: dict[str, ArtifactRef] = {}
    missing: list[str] = []
    for target, stages in REPORT_TARGETS.items():
        plan = pipeline.plan(target, profile)
        states = pipeline.status(plan, profile) if use_store else [None] * len(plan)
        matched: dict[str, str] = {}  # node -> the key found for it (upstream first)
        for planned, state in zip(plan, states, strict=True):
            ref = None
            if state is not None and state.state == "cached":
                ref = pipeline.store.get(planned.stage.name, planned.key)
            ref = ref or find_record(planned, results, matched)
            if ref is not None:
                matched[planned.node] = ref.key
            if planned.stage.name not in stages:
                continue
            if ref is None:
                missing.append(f"{target}/{planned.node}")
            else:
                inputs[input_name(target, planned.node)] = ref
    return inputs, missing
