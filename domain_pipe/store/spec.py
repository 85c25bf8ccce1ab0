"""``stages.yaml``: stages, their parameters per profile, the nodes of the graph, and targets.

A *stage* is an implementation (a module exposing ``STAGE``); a *node* is one use of a stage in
the graph, with its inputs wired to other nodes; a *target* names the nodes a table or figure
needs. This module only loads and checks the file; planning is in plan.py.
"""

from __future__ import annotations

import fnmatch
import importlib
import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .errors import UsageError
from .stage import StageSpec

_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml's parser where installed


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
    targets: dict[str, dict[str, list[str]]]  # target -> profile (or "default") -> members

    def order(self, target: str, profile: str | None = None) -> list[str]:
        """Every node a target (or a node) needs under ``profile``, upstream first."""
        return topological(self, target_nodes(self, target, profile))

    def members(self, target: str, profile: str | None = None) -> list[str]:
        """A target's members under ``profile`` (its own list, else its ``default`` list);
        None: the members under any profile."""
        lists = self.targets[target]
        if profile is None:
            return list(dict.fromkeys(m for members in lists.values() for m in members))
        return lists.get(profile, lists.get(DEFAULT_MEMBERS, []))


def _mapping(obj: Any, where: str) -> dict:
    if obj is None:
        return {}
    if not isinstance(obj, dict):
        raise PipelineError(f"{where}: expected a mapping, got {type(obj).__name__}")
    return obj


def load_pipeline(path: Path) -> PipelineSpec:
    """Parse and check stages.yaml (names resolve, no cycles); PipelineError on any problem."""
    try:
        raw = _mapping(yaml.load(Path(path).read_text(), Loader=_LOADER), str(path))
    except OSError as e:
        raise PipelineError(f"cannot read {path}: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise PipelineError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    profiles = {str(k): str(v) for k, v in _mapping(raw.get("profiles"), "profiles").items()}
    stages = _load_stages(path, raw, profiles)
    nodes = _load_nodes(path, raw, stages)
    targets = _load_targets(path, raw, profiles, nodes)
    _check_references(path, nodes, targets)
    default = str(raw.get("default_profile", next(iter(profiles), "default")))
    spec = PipelineSpec(Path(path), default, profiles, stages, nodes, targets)
    for target in targets:
        spec.order(target)  # raises on a cycle
    return spec


DEFAULT_MEMBERS = "default"  # a per-profile target's members under the profiles it does not name


def _load_targets(path: Path, raw: dict, profiles: dict[str, str], nodes: dict) -> dict:
    """Targets: a list of members (every profile), or a mapping profile -> list, with
    ``default`` for the profiles not named (``table5: {smoke: [t5-smoke], default: [t5]}``).
    A member with ``*`` stands for every node its glob matches (``t2-*-s0``), in graph order."""
    targets = {}
    for name, value in _mapping(raw.get("targets"), "targets").items():
        lists = {DEFAULT_MEMBERS: value} if isinstance(value, list) else _mapping(value, name)
        for prof in lists:
            if prof not in profiles and prof != DEFAULT_MEMBERS:
                raise PipelineError(f"{path}: targets.{name}: unknown profile {prof!r}")
        where = f"{path}: targets.{name}"
        targets[str(name)] = {
            str(p): _expand_members([str(m) for m in v], nodes, where) for p, v in lists.items()
        }
    return targets


def _expand_members(members: list[str], nodes: dict, where: str) -> list[str]:
    out: list[str] = []
    for member in members:
        if "*" not in member:
            out.append(member)
            continue
        matched = [n for n in nodes if fnmatch.fnmatchcase(n, member)]
        if not matched:
            raise PipelineError(f"{where}: {member!r} matches no node")
        out += [n for n in matched if n not in out]
    return out


def _load_stages(path: Path, raw: dict, profiles: dict[str, str]) -> dict[str, StageDecl]:
    stages = {}
    for name, decl in _mapping(raw.get("stages"), "stages").items():
        decl = _mapping(decl, f"stages.{name}")
        if "module" not in decl:
            raise PipelineError(f"{path}: stages.{name} has no module")
        per_profile = _mapping(decl.get("params"), f"stages.{name}.params")
        for prof in per_profile:
            if prof not in profiles:
                raise PipelineError(f"{path}: stages.{name}.params: unknown profile {prof!r}")
        stages[name] = StageDecl(
            decl["module"],
            {p: _mapping(v, f"stages.{name}.params.{p}") for p, v in per_profile.items()},
        )
    return stages


def _load_nodes(path: Path, raw: dict, stages: dict[str, StageDecl]) -> dict[str, NodeDecl]:
    expanded = _expand_foreach(_mapping(raw.get("nodes"), "nodes"))
    nodes = {}
    for name, decl in expanded.items():
        if decl.get("stage") not in stages:
            raise PipelineError(f"{path}: nodes.{name}: unknown stage {decl.get('stage')!r}")
        params = _mapping(decl.get("params"), f"nodes.{name}.params")
        inputs: dict[str, str] = {}
        for key, value in _mapping(decl.get("inputs"), name).items():
            value = value if isinstance(value, list) else str(value)
            inputs.update(_expand_input(str(key), value, expanded, f"{path}: nodes.{name}"))
        nodes[name] = NodeDecl(name, decl["stage"], params, inputs)
    return nodes


def _expand_input(key: str, value: str | list, nodes: dict, where: str) -> dict[str, str]:
    """An input, or a pattern of inputs: ``run_*: toy-abl-*`` wires one input per node whose
    name matches (``run_domain-s0: toy-abl-domain-s0``, ...), the ``*`` part carried over; a
    list of patterns (``cell_*: [t5-*-s0, t5-*-s1]``) wires every node any of them matches,
    the input named after the whole node (``cell_t5-hopper-medium-l0.5-h1-s0``); a member
    without ``*`` names one node."""
    if isinstance(value, list):
        if key.count("*") != 1:
            raise PipelineError(f"{where}: input pattern {key} needs one *")
        out: dict[str, str] = {}
        for pattern in map(str, value):
            if "*" in pattern:
                matched = list(_expand_input(key, pattern, nodes, where).values())
            elif pattern in nodes:
                matched = [pattern]
            else:
                raise PipelineError(f"{where}: input {pattern!r} is no node")
            for node in matched:
                out[key.replace("*", node)] = node
        return out
    if "*" not in key and "*" not in value:
        return {key: value}
    if key.count("*") != 1 or value.count("*") != 1:
        raise PipelineError(f"{where}: input pattern {key}: {value} needs one * on each side")
    head, tail = value.split("*")
    matched = sorted(
        n for n in nodes if n.startswith(head) and n.endswith(tail) and len(n) > len(value) - 1
    )
    if not matched:
        raise PipelineError(f"{where}: input pattern {value!r} matches no node")
    return {key.replace("*", n[len(head) : len(n) - len(tail)]): n for n in matched}


def _check_references(
    path: Path, nodes: dict[str, NodeDecl], targets: dict[str, dict[str, list[str]]]
) -> None:
    for node in nodes.values():
        for up in node.inputs.values():
            if up not in nodes:
                raise PipelineError(f"{path}: nodes.{node.name}: input from unknown node {up!r}")
    for target, lists in targets.items():
        for member in (m for members in lists.values() for m in members):
            if member not in nodes and member not in targets:
                raise PipelineError(f"{path}: targets.{target}: unknown node {member!r}")


def _substitute(value: Any, env: dict[str, str]) -> Any:
    if isinstance(value, str):
        return value.format(**env) if "{" in value or "}" in value else value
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


def target_nodes(
    spec: PipelineSpec, target: str, profile: str | None = None, _seen: frozenset = frozenset()
) -> list[str]:
    """The nodes a target names under ``profile`` (targets may include targets); a node names
    itself."""
    if target in spec.nodes:
        return [target]
    if target not in spec.targets:
        known = ", ".join(sorted(spec.targets))
        raise PipelineError(f"unknown target {target!r} (targets: {known})")
    if target in _seen:
        raise PipelineError(f"target {target!r} includes itself")
    out: list[str] = []
    for member in spec.members(target, profile):
        out += [n for n in target_nodes(spec, member, profile, _seen | {target}) if n not in out]
    return out


def topological(spec: PipelineSpec, roots: list[str]) -> list[str]:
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


class StageRegistry:
    """The StageSpec of each declared stage, imported from its module on first use."""

    def __init__(self, spec: PipelineSpec):
        self.spec = spec
        self._cache: dict[str, StageSpec] = {}

    def get(self, name: str) -> StageSpec:
        if name not in self._cache:
            if name not in self.spec.stages:
                raise PipelineError(f"unknown stage {name!r}")
            module = importlib.import_module(self.spec.stages[name].module)
            stage = getattr(module, "STAGE", None)
            if not isinstance(stage, StageSpec):
                raise PipelineError(f"module {module.__name__} has no StageSpec named STAGE")
            self._cache[name] = stage
        return self._cache[name]
