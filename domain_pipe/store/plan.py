"""Planning: resolve each node's parameters and key top-down without running anything.

Parameters of a node, lowest layer first: the params dataclass defaults, the stage's values
for the profile in stages.yaml, the stage's ``input_defaults`` (derived from its upstream
artifacts), the node's values, ``--seed``, and ``--set`` overrides (a stage command's values
take the place of the last three). ``status`` compares a plan with the store, so it is free.

A top-level parameter whose resolved value is ``auto`` is the host's to choose: where the
caller gave the planner a ``HostChooser`` that answers for that field, the choice replaces
``auto`` before the params are made, so keys and manifests hold the concrete value (a run
where ``auto`` chose a value and one that asked for it are the same computation, the same
key), and ``PlannedNode.chosen`` says which fields the host chose and why.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from .hashing import code_fingerprint, digest_json
from .project import Project
from .provenance import major_versions
from .spec import PipelineError, PipelineSpec, StageRegistry
from .stage import ParamError, StageSpec, deep_merge, make_params, nest_params, params_dict
from .store import ArtifactRef, Store

KEY_SCHEME = 1  # bump when the meaning of a key changes; every artifact then rebuilds
AUTO = "auto"  # a top-level param at this value is the host's to choose (HostChooser)


@dataclass(frozen=True)
class HostChoice:
    """The value a host chose for a parameter left at ``auto``, and why.

    Attributes:
        value: the concrete value that enters the params and the key.
        reason: why this host chose it (``this CPU has avx512_bf16``).
        options: every value ``auto`` may become on some host (gc keeps each one's keys; a
            record made where the host chose another of them is the same node's result).
    """

    value: Any
    reason: str
    options: tuple = ()

    def __str__(self) -> str:
        return f"{self.value} (auto: {self.reason})"

    @classmethod
    def parse(cls, value: Any, text: str) -> HostChoice:
        """The choice ``str(choice)`` wrote (a manifest's ``chosen`` entry) for ``value``."""
        head = f"{value} (auto: "
        reason = text[len(head) : -1] if text.startswith(head) and text.endswith(")") else text
        return cls(value, reason)


# field name -> the host's choice for a param of that name left at ``auto``, None: no choice
HostChooser = Callable[[str], "HostChoice | None"]


class BadParam(PipelineError):
    """A node's or a command's parameter is out of range (exit 2, before anything runs).

    Attributes:
        field: dotted path from the params root (``method.total_steps``), so a command can name
            its own option instead.
        problem: what is wrong (``must be > 0, got 0``).
    """

    def __init__(self, error: ParamError):
        super().__init__(str(error))
        self.field = error.field
        self.problem = error.problem


@dataclass
class PlannedNode:
    """One node of a plan: its resolved parameters, input nodes, key and key material."""

    node: str
    stage: StageSpec
    params: Any
    inputs: dict[str, str]
    key: str
    material: dict
    chosen: dict[str, HostChoice] = field(default_factory=dict)  # fields the host chose (auto)


class Planner:
    """Resolves parameters and keys of stages.yaml nodes and of single stage runs.

    Args:
        spec: the parsed stages.yaml.
        project: package, fingerprint exclusions and keyed package versions.
        stages: the stage registry (a new one over ``spec`` when None).
        host: chooses the value of a top-level param left at ``auto`` (see the module's
            docstring); None: no choice, so ``auto`` stays and the params' checks judge it.
    """

    def __init__(
        self,
        spec: PipelineSpec,
        project: Project,
        stages: StageRegistry | None = None,
        host: HostChooser | None = None,
    ):
        self.spec = spec
        self.project = project
        self.stages = stages or StageRegistry(spec)
        self.host = host
        self._code_memo: dict[str, dict[str, str]] | None = None  # see _one_pass

    def check_profile(self, profile: str) -> str:
        if profile not in self.spec.profiles:
            known = ", ".join(self.spec.profiles)
            raise PipelineError(f"unknown profile {profile!r} (profiles: {known})")
        return profile

    def resolve_params(self, stage_name: str, profile: str, *layers: dict, where: str = "") -> Any:
        """Dataclass defaults <- stages.yaml profile values <- each layer in turn (a param left
        at ``auto`` takes the host's choice)."""
        return self._resolve(stage_name, profile, layers, where)[0]

    def _resolve(
        self, stage_name: str, profile: str, layers: tuple[dict, ...], where: str = ""
    ) -> tuple[Any, dict[str, HostChoice]]:
        """``resolve_params``, and the fields the host chose (field -> its choice)."""
        stage = self.stages.get(stage_name)
        decl = self.spec.stages[stage_name]
        values = nest_params(decl.profile_params.get(self.check_profile(profile), {}))
        for layer in layers:
            values = deep_merge(values, nest_params(layer))
        chosen = self.choose(values)
        values.update((name, choice.value) for name, choice in chosen.items())
        try:
            return make_params(stage.params_type, values, where or stage_name), chosen
        except ParamError as e:
            raise BadParam(e) from None

    def choose(self, values: dict) -> dict[str, HostChoice]:
        """The host's choice for each top-level value of ``values`` that is ``auto`` (those
        the host has no choice for are left out)."""
        if self.host is None:
            return {}
        chosen = {}
        for name, value in values.items():
            if isinstance(value, str) and value == AUTO:
                choice = self.host(name)
                if choice is not None:
                    chosen[name] = choice
        return chosen

    @contextmanager
    def _one_pass(self) -> Iterator[None]:
        """Within one planning pass the code does not change: fingerprint each stage module
        once (a graph has hundreds of nodes and a dozen stages)."""
        outer = self._code_memo is None
        if outer:
            self._code_memo = {}
        try:
            yield
        finally:
            if outer:
                self._code_memo = None

    def _code(self, module: str) -> dict[str, str]:
        if self._code_memo is not None and module in self._code_memo:
            return self._code_memo[module]
        code = code_fingerprint(module, self.project.package_of(module), self.project.exclude)
        if self._code_memo is not None:
            self._code_memo[module] = code
        return code

    def key_material(self, stage: StageSpec, params: Any, input_keys: dict[str, str]) -> dict:
        """Everything a key is the digest of: stage, params, input keys, code, versions."""
        code = self._code(stage.module)
        return {
            "scheme": KEY_SCHEME,
            "stage": stage.name,
            "params": params_dict(params),
            "inputs": dict(sorted(input_keys.items())),
            "code": code,
            "versions": major_versions(self.project.keyed_packages),
        }

    def plan(
        self,
        target: str,
        profile: str,
        overrides: dict[str, dict] | None = None,
        seed: int | None = None,
    ) -> list[PlannedNode]:
        """Resolve every node a target needs, upstream first, with keys (nothing runs).

        Args:
            overrides: node name -> {param: value}, from ``--set node.param=value``.
            seed: when given, replaces the ``seed`` parameter of every stage that has one.
        """
        overrides = overrides or {}
        for node in overrides:
            if node not in self.spec.nodes:
                raise PipelineError(f"--set: unknown node {node!r}")
        planned: dict[str, PlannedNode] = {}
        with self._one_pass():
            for name in self.spec.order(target, profile):
                override = overrides.get(name, {})
                planned[name] = self._plan_node(name, profile, override, seed, planned)
        outside = sorted(set(overrides) - set(planned))
        if outside:
            raise PipelineError(f"--set: node {outside[0]!r} is not part of target {target!r}")
        return list(planned.values())

    def plan_targets(self, targets: list[str], profile: str) -> list[PlannedNode]:
        """Every node any of ``targets`` needs under ``profile``, each planned once (a node
        shared by several targets is not re-planned)."""
        planned: dict[str, PlannedNode] = {}
        with self._one_pass():
            for target in targets:
                for name in self.spec.order(target, profile):
                    if name not in planned:
                        planned[name] = self._plan_node(name, profile, {}, None, planned)
        return list(planned.values())

    def _plan_node(
        self,
        name: str,
        profile: str,
        override: dict,
        seed: int | None,
        done: dict[str, PlannedNode],
    ) -> PlannedNode:
        """Plan one graph node whose upstream nodes are all in ``done``."""
        decl = self.spec.nodes[name]
        stage = self.stages.get(decl.stage)
        check_inputs(stage, decl.inputs, f"node {name}")
        upstream = {inp: _stage_and_params(done[up]) for inp, up in decl.inputs.items()}
        seed_layer = (
            {"seed": seed} if seed is not None and has_field(stage.params_type, "seed") else {}
        )
        requested = (decl.params, seed_layer, override)
        derived = self._derived(stage, decl.stage, profile, upstream, requested, name)
        params, chosen = self._resolve(decl.stage, profile, (derived, *requested), name)
        input_keys = {inp: done[up].key for inp, up in decl.inputs.items()}
        material = self.key_material(stage, params, input_keys)
        key = digest_json(material)
        return PlannedNode(name, stage, params, dict(decl.inputs), key, material, chosen)

    def plan_stage(
        self,
        stage_name: str,
        profile: str,
        values: dict,
        inputs: dict[str, ArtifactRef | PlannedNode] | None = None,
    ) -> PlannedNode:
        """Plan one stage run outside the graph (a stage command): profile values <- ``values``.

        The node is named after the stage; with no extra values it gets the same key as a
        graph node of that stage with no node-level params, so the two share the cache.

        Args:
            inputs: input name -> an existing artifact, or a planned node not yet made (then
                the result's ``inputs`` names that node, as a graph node's would).
        """
        stage = self.stages.get(stage_name)
        inputs = inputs or {}
        check_inputs(stage, inputs, f"stage {stage_name}")
        upstream = {n: _stage_and_params(source) for n, source in inputs.items()}
        derived = self._derived(stage, stage_name, profile, upstream, (values,), stage_name)
        params, chosen = self._resolve(stage_name, profile, (derived, values))
        material = self.key_material(stage, params, {n: s.key for n, s in inputs.items()})
        sources = {n: s.node if isinstance(s, PlannedNode) else s.key for n, s in inputs.items()}
        key = digest_json(material)
        return PlannedNode(stage_name, stage, params, sources, key, material, chosen)

    def replan(self, ref_manifest: dict) -> PlannedNode:
        """Re-plan a finished artifact from its manifest alone (to rebuild it in place).

        Every parameter is taken from the manifest, so profiles and ``input_defaults`` play
        no part (nor the host: what it chose is in the params; the manifest's ``chosen``
        says so again); inputs are named by key (``PlannedNode.inputs``: input name -> key),
        as a stage command's given artifacts are.

        Raises:
            PipelineError: the manifest lacks a field, or the key recomputed with today's
                code and package versions is not the artifact's key.
        """
        m = ref_manifest
        where = f"{m.get('stage')}/{m.get('key')}"
        absent = [f for f in ("stage", "key", "node", "params", "inputs") if f not in m]
        if absent:
            raise PipelineError(f"cannot rebuild {where}: its manifest has no {absent[0]!r}")
        stage = self.stages.get(m["stage"])
        try:
            params = make_params(stage.params_type, m["params"], where)
        except (TypeError, ValueError) as e:
            raise PipelineError(f"cannot rebuild {where}: {e}") from None
        input_keys = {name: source["key"] for name, source in m["inputs"].items()}
        material = self.key_material(stage, params, input_keys)
        key = digest_json(material)
        if key != m["key"]:
            why = first_difference(m.get("material", {}), material)
            raise PipelineError(
                f"cannot rebuild {where} to the same key: the code or package versions changed "
                f"since it was built ({why}); rebuild it with repro"
            )
        chosen = {
            name: HostChoice.parse(material["params"].get(name), text)
            for name, text in (m.get("chosen") or {}).items()
        }
        return PlannedNode(m["node"], stage, params, dict(input_keys), key, material, chosen)

    def _derived(
        self,
        stage: StageSpec,
        stage_name: str,
        profile: str,
        upstream: dict[str, tuple[str, dict]],
        requested: tuple[dict, ...],
        where: str,
    ) -> dict:
        """The stage's ``input_defaults`` layer for these upstream (stage, params) pairs.

        The hook also sees what the other layers ask for: the stages.yaml profile values, then
        ``requested`` (node values, ``--seed``, ``--set``; or a command's values) merged over
        them as ``resolve_params`` merges them (nested, uncoerced: ``--set`` values are the
        strings given). Both arguments are copies. The layer it returns still sits under
        ``requested``, so an explicit value wins over a derived one.
        """
        if stage.input_defaults is None:
            return {}
        decl = self.spec.stages[stage_name]
        asked = nest_params(decl.profile_params.get(self.check_profile(profile), {}))
        for layer in requested:
            asked = deep_merge(asked, nest_params(layer))
        layer = stage.input_defaults(copy.deepcopy(upstream), copy.deepcopy(asked))
        if not isinstance(layer, dict):
            raise PipelineError(
                f"{where}: input_defaults of stage {stage.name} returned "
                f"{type(layer).__name__}, not a mapping"
            )
        return layer


def _stage_and_params(source: ArtifactRef | PlannedNode) -> tuple[str, dict]:
    """(stage name, params as a plain dict) of a planned node or a finished artifact."""
    if isinstance(source, PlannedNode):
        return source.stage.name, source.material["params"]
    return source.stage, source.manifest.get("params", {})


def check_inputs(stage: StageSpec, given: dict, where: str) -> None:
    """Every required input is given; ``name?`` inputs are optional; extra ones must match a
    declared ``prefix*`` pattern (at least one of them) or ``prefix*?`` (any number, none too)."""
    fixed = {n for n in stage.inputs if not n.endswith(("*", "?"))}
    optional = {n[:-1] for n in stage.inputs if n.endswith("?") and not n.endswith("*?")}
    patterns = [n[:-1] for n in stage.inputs if n.endswith("*")]
    any_number = [n[:-2] for n in stage.inputs if n.endswith("*?")]
    missing = fixed - set(given)
    if missing:
        raise PipelineError(f"{where}: stage {stage.name} needs input(s) {sorted(missing)}")
    prefixes = patterns + any_number
    extra = [n for n in set(given) - fixed - optional if not any(n.startswith(p) for p in prefixes)]
    if extra:
        raise PipelineError(f"{where}: stage {stage.name} takes no input {sorted(extra)[0]!r}")
    if patterns and not any(n.startswith(p) for n in given for p in patterns):
        raise PipelineError(f"{where}: stage {stage.name} needs at least one input {stage.inputs}")


def has_field(params_type: type, name: str) -> bool:
    return name in getattr(params_type, "__dataclass_fields__", {})


# -- status ------------------------------------------------------------------------------


@dataclass
class NodeStatus:
    node: str
    stage: str
    key: str
    state: str  # "cached" | "partial" (a build left a checkpoint) | "stale" | "missing"
    why: str = ""


def previous(store: Store, node: str, profile: str, exclude_key: str) -> ArtifactRef | None:
    """The most recent artifact made for this node and profile under another key."""
    for event in reversed(store.events()):
        if (
            event.get("event") == "run"
            and event.get("node") == node
            and event.get("profile") == profile
            and event.get("key") != exclude_key
        ):
            ref = store.get(event["stage"], event["key"])
            if ref is not None:
                return ref
    return None


def status(store: Store, plan: list[PlannedNode], profile: str) -> list[NodeStatus]:
    """For each planned node: cached; partial (an interrupted build of this very key left its
    progress: it will resume); stale (a graph node whose earlier artifact, under this profile,
    has another key: the first differing field says why); or missing (never built). A stage
    command's node (named after its stage) is compared with nothing: another run of the same
    command is not an earlier version of this one."""
    out: list[NodeStatus] = []
    by_node: dict[str, NodeStatus] = {}
    for planned in plan:
        stage = planned.stage.name
        if store.get(stage, planned.key) is not None:
            state, why = "cached", ""
        elif (progress := store.progress(stage, planned.key)) is not None:
            total = f" of {progress['total']}" if progress.get("total") is not None else ""
            state = "partial"
            why = f"{progress.get('unit', 'step')} {progress['done']}{total}, will resume"
        elif (
            planned.node != stage
            and (prev := previous(store, planned.node, profile, planned.key)) is not None
        ):
            state, why = "stale", _stale_reason(prev, planned, by_node)
        else:
            state, why = "missing", "never built in this store"
        st = NodeStatus(planned.node, planned.stage.name, planned.key, state, why)
        by_node[planned.node] = st
        out.append(st)
    return out


def _stale_reason(prev: ArtifactRef, planned: PlannedNode, by_node: dict[str, NodeStatus]) -> str:
    why = first_difference(prev.manifest.get("material", {}), planned.material)
    if why.startswith("inputs."):
        up = planned.inputs.get(why.split(":")[0].removeprefix("inputs."))
        why += f" (upstream {up} is {by_node[up].state})" if up in by_node else ""
    return why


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
            if a != "<absent>" and b != "<absent>":
                return f"{path}: code changed"
            return f"{path}: module {'added' if a == '<absent>' else 'removed'}"
        return f"{path}: {_short(a)} -> {_short(b)}"
    return "no difference in the key material (the artifact was removed)"


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
