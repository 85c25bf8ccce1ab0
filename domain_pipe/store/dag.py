"""``stages.yaml``: stages, their parameters per profile, the nodes of the graph, and targets.

A *stage* is an implementation (a module exposing ``STAGE``); a *node* is one use of a stage in
the graph, with its inputs wired to other nodes; a *target* names the nodes a table or figure
needs. Keys are computed top-down without running anything, so ``status`` is free.
"""

from __future__ import annotations

import importlib
import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import yaml

from .errors import UsageError
from .hashing import code_fingerprint, digest_json
from .provenance import git_state, host_info, major_versions, package_version
from .stage import RunContext, StageSpec, make_params, nest_params, params_dict
from .store import ArtifactRef, BuildOutput, Store

KEY_SCHEME = 1  # bump when the meaning of a key changes; every artifact then rebuilds
KEYED_PACKAGES = ("torch", "mujoco", "gymnasium")  # major versions enter every key
RECORDED_PACKAGES = ("torch", "numpy", "mujoco", "gymnasium", "h5py", "minari", "pandas",
                     "matplotlib", "typer", "rich", "pyyaml", "domain-pipe")


class PipelineError(UsageError, ValueError):
    """stages.yaml, a target or an override is invalid (a usage error: exit 2)."""


@dataclass(frozen=True)
class StageDecl:
    module: str
    profile_params: dict[str, dict]  # profile -> {param: value}, over the dataclass defaults


@dataclass(frozen=True)
class NodeDecl:
    name: str
    stage: str
    params: dict  # node-level values, over the stage's profile values
    inputs: dict[str, str]  # input name -> upstream node


@dataclass
class PipelineSpec:
    path: Path
    default_profile: str
    profiles: dict[str, str]
    stages: dict[str, StageDecl]
    nodes: dict[str, NodeDecl]
    targets: dict[str, list[str]]


def _mapping(obj: Any, where: str) -> dict:
    if obj is None:
        return {}
    if not isinstance(obj, dict):
        raise PipelineError(f"{where}: expected a mapping, got {type(obj).__name__}")
    return obj


def load_pipeline(path: Path) -> PipelineSpec:
    """Parse and check stages.yaml (names resolve, no cycles); PipelineError on any problem."""
    try:
        raw = _mapping(yaml.safe_load(Path(path).read_text()), str(path))
    except OSError as e:
        raise PipelineError(f"cannot read {path}: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise PipelineError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    profiles = {str(k): str(v) for k, v in _mapping(raw.get("profiles"), "profiles").items()}
    stages = {}
    for name, decl in _mapping(raw.get("stages"), "stages").items():
        decl = _mapping(decl, f"stages.{name}")
        if "module" not in decl:
            raise PipelineError(f"{path}: stages.{name} has no module")
        per_profile = _mapping(decl.get("params"), f"stages.{name}.params")
        for prof in per_profile:
            if prof not in profiles:
                raise PipelineError(f"{path}: stages.{name}.params: unknown profile {prof!r}")
        stages[name] = StageDecl(decl["module"], {p: _mapping(v, f"stages.{name}.params.{p}")
                                                  for p, v in per_profile.items()})
    nodes = {}
    for name, decl in _expand_foreach(_mapping(raw.get("nodes"), "nodes")).items():
        if decl.get("stage") not in stages:
            raise PipelineError(f"{path}: nodes.{name}: unknown stage {decl.get('stage')!r}")
        nodes[name] = NodeDecl(name, decl["stage"], _mapping(decl.get("params"), f"nodes.{name}.params"),
                               {str(k): str(v) for k, v in _mapping(decl.get("inputs"), name).items()})
    targets = {str(t): list(v) for t, v in _mapping(raw.get("targets"), "targets").items()}
    for node in nodes.values():
        for up in node.inputs.values():
            if up not in nodes:
                raise PipelineError(f"{path}: nodes.{node.name}: input from unknown node {up!r}")
    for target, members in targets.items():
        for member in members:
            if member not in nodes and member not in targets:
                raise PipelineError(f"{path}: targets.{target}: unknown node {member!r}")
    default = str(raw.get("default_profile", next(iter(profiles), "default")))
    spec = PipelineSpec(Path(path), default, profiles, stages, nodes, targets)
    for target in targets:
        _topological(spec, _target_nodes(spec, target))
    return spec


def _substitute(value: Any, env: dict[str, str]) -> Any:
    if isinstance(value, str):
        return value.format(**env)
    if isinstance(value, dict):
        return {_substitute(k, env): _substitute(v, env) for k, v in value.items()}
    if isinstance(value, list):
        return [_substitute(v, env) for v in value]
    return value


def _expand_foreach(raw_nodes: dict) -> dict[str, dict]:
    """Expand node templates: a node with ``foreach: {var: [values]}`` (several vars: their
    product) becomes one node per combination, ``{var}`` substituted in its name, params and
    inputs. A value of the form ``"{var}"`` stays a string; write numbers without templates."""
    out: dict[str, dict] = {}
    for name, decl in raw_nodes.items():
        decl = dict(_mapping(decl, f"nodes.{name}"))
        loops = _mapping(decl.pop("foreach", None), f"nodes.{name}.foreach")
        combos = [dict(zip(loops, values)) for values in itertools.product(*loops.values())]
        for env in combos or [{}]:
            try:
                expanded = _substitute({"name": name, **decl}, {k: str(v) for k, v in env.items()})
            except (KeyError, IndexError, ValueError) as e:
                raise PipelineError(f"nodes.{name}: bad template ({e})") from None
            node_name = expanded.pop("name")
            if node_name in out:
                raise PipelineError(f"nodes: {node_name!r} is declared twice")
            out[node_name] = expanded
    return out


def _target_nodes(spec: PipelineSpec, target: str, _seen: frozenset = frozenset()) -> list[str]:
    if target in spec.nodes:
        return [target]
    if target not in spec.targets:
        known = ", ".join(sorted(spec.targets))
        raise PipelineError(f"unknown target {target!r} (targets: {known})")
    if target in _seen:
        raise PipelineError(f"target {target!r} includes itself")
    out: list[str] = []
    for member in spec.targets[target]:
        out += [n for n in _target_nodes(spec, member, _seen | {target}) if n not in out]
    return out


def _topological(spec: PipelineSpec, roots: list[str]) -> list[str]:
    """Every node the roots need, upstream first; PipelineError on a cycle."""
    order: list[str] = []
    state: dict[str, str] = {}

    def visit(name: str, trail: tuple[str, ...]) -> None:
        if state.get(name) == "done":
            return
        if state.get(name) == "active":
            raise PipelineError(f"cycle in stages.yaml: {' -> '.join(trail + (name,))}")
        state[name] = "active"
        for up in spec.nodes[name].inputs.values():
            visit(up, trail + (name,))
        state[name] = "done"
        order.append(name)

    for root in roots:
        visit(root, ())
    return order


@dataclass
class PlannedNode:
    """One node of a plan: its resolved parameters, input nodes, key and key material."""

    node: str
    stage: StageSpec
    params: Any
    inputs: dict[str, str]
    key: str
    material: dict


@dataclass
class NodeStatus:
    node: str
    stage: str
    key: str
    state: str  # "cached" | "stale" | "missing"
    why: str = ""


@dataclass
class Outcome:
    """The result of making one node: the artifact and whether it came from the cache."""

    node: str
    ref: ArtifactRef
    cached: bool

    def as_json(self) -> dict:
        return {"stage": self.ref.stage, "node": self.node, "key": self.ref.key,
                "cached": self.cached, "path": str(self.ref.path),
                "outputs": self.ref.manifest.get("outputs", {}),
                "metrics": self.ref.manifest.get("metrics", {})}


@dataclass
class Hooks:
    """Callbacks from the runner to whatever shows progress (the CLI's rich console)."""

    on_start: Callable[[PlannedNode], None] = lambda planned: None
    on_done: Callable[[Outcome], None] = lambda outcome: None
    on_wait: Callable[[PlannedNode, dict], None] = lambda planned, holder: None
    progress: Callable[[str, float, float | None], None] = lambda *a: None
    log: Callable[[str], None] = lambda msg: None


@dataclass
class Pipeline:
    """A parsed stages.yaml bound to a store.

    Args:
        spec: the parsed stages.yaml.
        store: where artifacts live.
        package: the project's top-level package (its modules are fingerprinted).
        exclude: module prefixes left out of code fingerprints (pipeline plumbing).
    """

    spec: PipelineSpec
    store: Store
    package: str = "domain_pipe"
    exclude: tuple[str, ...] = ("domain_pipe.store", "domain_pipe.cli")
    _stage_cache: dict[str, StageSpec] = field(default_factory=dict)

    def stage(self, name: str) -> StageSpec:
        """The StageSpec of a declared stage (imports its module on first use)."""
        if name not in self._stage_cache:
            if name not in self.spec.stages:
                raise PipelineError(f"unknown stage {name!r}")
            module = importlib.import_module(self.spec.stages[name].module)
            stage = getattr(module, "STAGE", None)
            if not isinstance(stage, StageSpec):
                raise PipelineError(f"module {module.__name__} has no StageSpec named STAGE")
            self._stage_cache[name] = stage
        return self._stage_cache[name]

    def check_profile(self, profile: str) -> str:
        if profile not in self.spec.profiles:
            raise PipelineError(f"unknown profile {profile!r} (profiles: {', '.join(self.spec.profiles)})")
        return profile

    def resolve_params(self, stage_name: str, profile: str, *layers: dict, where: str = "") -> Any:
        """Dataclass defaults <- stages.yaml profile values <- each layer in turn."""
        stage = self.stage(stage_name)
        values = nest_params(self.spec.stages[stage_name].profile_params.get(self.check_profile(profile), {}))
        for layer in layers:
            values = _deep_merge(values, nest_params(layer))
        try:
            return make_params(stage.params_type, values, where or stage_name)
        except (TypeError, ValueError) as e:
            raise PipelineError(str(e)) from None

    def key_material(self, stage: StageSpec, params: Any, input_keys: dict[str, str]) -> dict:
        return {"scheme": KEY_SCHEME, "stage": stage.name, "params": params_dict(params),
                "inputs": dict(sorted(input_keys.items())),
                "code": code_fingerprint(stage.module, self.package, self.exclude),
                "versions": major_versions(KEYED_PACKAGES)}

    def plan(self, target: str, profile: str, overrides: dict[str, dict] | None = None,
             seed: int | None = None) -> list[PlannedNode]:
        """Resolve every node a target needs, upstream first, with keys (nothing runs).

        Args:
            overrides: node name -> {param: value}, from ``--set node.param=value``.
            seed: when given, replaces the ``seed`` parameter of every stage that has one.
        """
        overrides = overrides or {}
        for node in overrides:
            if node not in self.spec.nodes:
                raise PipelineError(f"--set: unknown node {node!r}")
        keys: dict[str, str] = {}
        plan = []
        for name in _topological(self.spec, _target_nodes(self.spec, target)):
            decl = self.spec.nodes[name]
            stage = self.stage(decl.stage)
            seed_layer = {"seed": seed} if seed is not None and _has_field(stage.params_type, "seed") else {}
            params = self.resolve_params(decl.stage, profile, decl.params, seed_layer,
                                         overrides.get(name, {}), where=name)
            check_inputs(stage, decl.inputs, f"node {name}")
            input_keys = {inp: keys[up] for inp, up in decl.inputs.items()}
            material = self.key_material(stage, params, input_keys)
            keys[name] = digest_json(material)
            plan.append(PlannedNode(name, stage, params, dict(decl.inputs), keys[name], material))
        outside = sorted(set(overrides) - set(keys))
        if outside:
            raise PipelineError(f"--set: node {outside[0]!r} is not part of target {target!r}")
        return plan

    def plan_stage(self, stage_name: str, profile: str, values: dict,
                   inputs: dict[str, ArtifactRef] | None = None) -> PlannedNode:
        """Plan one stage run outside the graph (a stage command): profile values <- ``values``.

        The node is named after the stage; with no extra values it gets the same key as a
        graph node of that stage with no node-level params, so the two share the cache.
        """
        stage = self.stage(stage_name)
        inputs = inputs or {}
        check_inputs(stage, inputs, f"stage {stage_name}")
        params = self.resolve_params(stage_name, profile, values)
        material = self.key_material(stage, params, {n: r.key for n, r in inputs.items()})
        return PlannedNode(stage_name, stage, params, {n: r.key for n, r in inputs.items()},
                           digest_json(material), material)

    # -- status --------------------------------------------------------------------------
    def previous(self, node: str, profile: str, exclude_key: str) -> ArtifactRef | None:
        """The most recent artifact made for this node and profile under another key."""
        for event in reversed(self.store.events()):
            if event.get("event") == "run" and event.get("node") == node \
                    and event.get("profile") == profile and event.get("key") != exclude_key:
                ref = self.store.get(event["stage"], event["key"])
                if ref is not None:
                    return ref
        return None

    def status(self, plan: list[PlannedNode], profile: str) -> list[NodeStatus]:
        """cached / stale / missing for each planned node, with the first differing field."""
        out, by_node = [], {}
        for planned in plan:
            if self.store.get(planned.stage.name, planned.key) is not None:
                st = NodeStatus(planned.node, planned.stage.name, planned.key, "cached")
            elif (prev := self.previous(planned.node, profile, planned.key)) is not None:
                why = first_difference(prev.manifest.get("material", {}), planned.material)
                if why.startswith("inputs."):
                    name = why.split(":")[0].removeprefix("inputs.")
                    up = planned.inputs.get(name)
                    why += f" (upstream {up} is {by_node[up].state})" if up in by_node else ""
                st = NodeStatus(planned.node, planned.stage.name, planned.key, "stale", why)
            else:
                st = NodeStatus(planned.node, planned.stage.name, planned.key, "missing",
                                "never built in this store")
            by_node[planned.node] = st
            out.append(st)
        return out

    # -- running -------------------------------------------------------------------------
    def run(self, plan: list[PlannedNode], profile: str, device: str = "cpu",
            hooks: Hooks | None = None, lock_timeout: float = 3600.0) -> list[Outcome]:
        """Make every node of the plan, upstream first, reusing cached artifacts."""
        hooks = hooks or Hooks()
        refs: dict[str, ArtifactRef] = {}
        outcomes = []
        for planned in plan:
            inputs = {inp: refs[up] for inp, up in planned.inputs.items()}
            outcome = self.execute(planned, inputs, profile, device, hooks, lock_timeout)
            refs[planned.node] = outcome.ref
            outcomes.append(outcome)
        return outcomes

    def execute(self, planned: PlannedNode, inputs: dict[str, ArtifactRef], profile: str,
                device: str = "cpu", hooks: Hooks | None = None,
                lock_timeout: float = 3600.0) -> Outcome:
        """Make one node from finished inputs (the cache is checked first)."""
        hooks = hooks or Hooks()
        manifest = self._manifest(planned, inputs, profile, device)
        started = []

        def builder(out_dir: Path, scratch_dir: Path) -> BuildOutput:
            started.append(True)
            hooks.on_start(planned)
            ctx = RunContext(planned.params, inputs, out_dir, scratch_dir, device,
                             hooks.progress, hooks.log)
            result = planned.stage.run(ctx)
            return BuildOutput(result.outputs, result.metrics, result.extra)

        ref, cached = self.store.build(planned.stage.name, planned.key, manifest, builder, inputs,
                                       lock_timeout, on_wait=lambda h: hooks.on_wait(planned, h))
        self.store.record("run", node=planned.node, profile=profile, stage=planned.stage.name,
                          key=planned.key, cached=cached)
        outcome = Outcome(planned.node, ref, cached)
        hooks.on_done(outcome)
        return outcome

    def _manifest(self, planned: PlannedNode, inputs: dict[str, ArtifactRef], profile: str,
                  device: str) -> dict:
        params = planned.material["params"]
        return {"node": planned.node, "profile": profile, "material": planned.material,
                "params": params, "seed": params.get("seed"),
                "inputs": {n: {"stage": r.stage, "key": r.key} for n, r in inputs.items()},
                "provenance": {**git_state(Path(__file__).resolve().parents[2]), **host_info(),
                               "device": device, "stages_file": str(self.spec.path),
                               "packages": {p: package_version(p) for p in RECORDED_PACKAGES}}}

    # -- graph-wide ----------------------------------------------------------------------
    def reachable_keys(self) -> set[str]:
        """Keys of every node of every target under every profile (what gc keeps)."""
        keys = set()
        for profile in self.spec.profiles:
            for target in self.spec.targets:
                keys.update(p.key for p in self.plan(target, profile))
        return keys

    def mermaid(self, plan: list[PlannedNode], statuses: list[NodeStatus] | None = None) -> str:
        """The plan as a mermaid flowchart (upstream on top)."""
        state = {s.node: s.state for s in statuses or []}
        lines = ["flowchart TD"]
        for planned in plan:
            label = f"{planned.node}<br/>{planned.stage.name}"
            if planned.node in state:
                label += f"<br/>{state[planned.node]}"
            lines.append(f'    {_mid(planned.node)}["{label}"]')
        for planned in plan:
            for inp, up in planned.inputs.items():
                lines.append(f"    {_mid(up)} -->|{inp}| {_mid(planned.node)}")
        return "\n".join(lines)


def check_inputs(stage: StageSpec, given: dict, where: str) -> None:
    """Every required input is given; ``name?`` inputs are optional; extra ones must match a
    declared ``prefix*`` pattern (at least one of them)."""
    fixed = {n for n in stage.inputs if not n.endswith(("*", "?"))}
    optional = {n[:-1] for n in stage.inputs if n.endswith("?")}
    patterns = [n[:-1] for n in stage.inputs if n.endswith("*")]
    missing = fixed - set(given)
    if missing:
        raise PipelineError(f"{where}: stage {stage.name} needs input(s) {sorted(missing)}")
    extra = [n for n in set(given) - fixed - optional if not any(n.startswith(p) for p in patterns)]
    if extra:
        raise PipelineError(f"{where}: stage {stage.name} takes no input {sorted(extra)[0]!r}")
    if patterns and not any(n.startswith(p) for n in given for p in patterns):
        raise PipelineError(f"{where}: stage {stage.name} needs at least one input {stage.inputs}")


def _deep_merge(base: dict, update: dict) -> dict:
    """``update`` over ``base``; mappings (nested dataclass params) merge key by key."""
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _mid(node: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in node)


def _has_field(params_type: type, name: str) -> bool:
    return name in getattr(params_type, "__dataclass_fields__", {})


def first_difference(old: dict, new: dict, prefix: str = "") -> str:
    """The first field (in key order: stage, params, inputs, code, versions) whose value differs."""
    order = ["scheme", "stage", "params", "inputs", "code", "versions"]
    keys = sorted(set(old) | set(new), key=lambda k: (order.index(k) if k in order else 99, k))
    for k in keys:
        a, b = old.get(k, "<absent>"), new.get(k, "<absent>")
        if a == b:
            continue
        path = f"{prefix}{k}"
        if isinstance(a, dict) and isinstance(b, dict):
            return first_difference(a, b, path + ".")
        if prefix.startswith("code."):
            return f"{path}: code changed" if a != "<absent>" and b != "<absent>" else \
                f"{path}: module {'added' if a == '<absent>' else 'removed'}"
        return f"{path}: {_short(a)} -> {_short(b)}"
    return "no difference in the key material (the artifact was removed)"


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
