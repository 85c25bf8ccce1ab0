"""How a stage declares itself: typed parameters, named inputs, and a run function."""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .store import ArtifactRef, StageResult

__all__ = [
    "ParamError",
    "RunContext",
    "StageResult",
    "StageSpec",
    "UpstreamParams",
    "json_ready",
    "make_params",
    "nest_params",
    "params_dict",
]

UpstreamParams = dict[str, tuple[str, dict]]  # input name -> (upstream stage, its params)


class ParamError(ValueError):
    """A parameter value out of its range or of the wrong type.

    Attributes:
        field: the dotted path of the field from the params root (``method.total_steps``);
            a dataclass's ``__post_init__`` names its own field and ``make_params`` prefixes the
            path of the nested dataclass it was building.
        problem: what is wrong, without the field's name (``must be > 0, got 0``).
    """

    def __init__(self, field: str, problem: str):
        super().__init__(f"{field}: {problem}" if field else problem)
        self.field = field
        self.problem = problem


@dataclass
class RunContext:
    """Everything a stage's run function may use; nothing global.

    Attributes:
        params: the stage's parameter dataclass, resolved for this run.
        inputs: input name -> finished upstream artifact.
        out_dir: write outputs here (it becomes the artifact directory when the run succeeds).
        scratch_dir: resumable state (checkpoints) of this key; survives a crash.
        device: "cpu" or "cuda", resolved from --device.
        progress: callback(description, completed, total) for long work; may be a no-op.
        log: callback(message) writing one human-readable line to stderr.
    """

    params: Any
    inputs: dict[str, ArtifactRef]
    out_dir: Path
    scratch_dir: Path
    device: str = "cpu"
    progress: Callable[[str, float, float | None], None] = lambda *a: None
    log: Callable[[str], None] = lambda msg: None


@dataclass(frozen=True)
class StageSpec:
    """A stage implementation. Each stage module exposes one as ``STAGE``.

    Attributes:
        name: the artifact namespace, e.g. "make-dataset-toy".
        params_type: a dataclass whose fields are the stage's declared parameters (all of them
            enter the artifact key; nothing else the run reads may change its result).
        inputs: names of the input artifacts the run expects; a name ending in ``*`` is a prefix
            that any number (at least one) of inputs may match (``policy_*``), in ``*?`` a
            prefix that any number, none included, may match (``in_*?``); a name ending in
            ``?`` is optional (``policy?``).
        run: the computation.
        module: the module whose code (and the project modules it imports) is fingerprinted.
        input_defaults: optional; called at planning time as ``input_defaults(upstream,
            requested)``: ``upstream`` is {input name: (upstream stage name, upstream params
            as a plain dict)}; ``requested`` is the nested dict of the values the other layers
            ask for (the stages.yaml profile values with node-level values, ``--seed`` and
            ``--set`` over them, or with a command's values over them; merged as the params
            are, not yet coerced), so a hook can read e.g.
            ``requested.get("method", {}).get("algo")``. Both are copies. It returns parameter
            values (nested or dotted names) derived from them. They sit over the stages.yaml
            profile values and under node-level values, ``--seed``, ``--set`` and a command's
            values (an explicit value always wins), so a graph node and the equivalent stage
            command with the same values get the same key.
        main_params, param_labels, resolved_params, summarise: optional; how an artifact of
            the stage reads in a listing of the store (none of them enters a key, but their
            code is the module's, which is fingerprinted).
        main_params: dotted names into the manifest's params shown for an artifact, in order
            (``("method.lr", "seed")``); empty: a listing picks them (the seed and a few values
            that differ from the defaults).
        param_labels: dotted name -> the short label it is shown under (``{"method.lr":
            "lr"}``); a name without one shows its last part.
        resolved_params: called with an artifact's manifest (a dict) as
            ``resolved_params(manifest)``; returns {dotted name: value} shown in place of the
            params' values, e.g. what a parameter left to its default (None) resolved to in
            that run, as the run recorded it in the manifest.
        summarise: called as ``summarise(manifest)``; the short text of the artifact's result
            (a score, its metrics); "" when there is nothing to say. None: no summary.
        stack_param, run_stacked: optional, both or neither; runs of the stage whose params
            differ only in ``stack_param`` (e.g. "seed") and whose inputs are the same may be
            made together, in one call ``run_stacked(ctxs)`` returning one StageResult per
            context, in order (``Runner.run(stack=True)``). Each run keeps its own key, out and
            scratch directories, and its result must not depend on the runs beside it beyond
            float tolerance.
    """

    name: str
    params_type: type
    inputs: tuple[str, ...]
    run: Callable[[RunContext], StageResult]
    module: str
    input_defaults: Callable[[UpstreamParams, dict], dict] | None = None
    main_params: tuple[str, ...] = ()
    param_labels: Mapping[str, str] = field(default_factory=dict, hash=False)
    resolved_params: Callable[[dict], Mapping[str, Any]] | None = None
    summarise: Callable[[dict], str] | None = None
    stack_param: str | None = None
    run_stacked: Callable[[list[RunContext]], list[StageResult]] | None = None

    def __post_init__(self) -> None:
        if (self.stack_param is None) != (self.run_stacked is None):
            raise ValueError(f"stage {self.name}: stack_param and run_stacked go together")


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    """Convert a YAML / command-line value to a parameter's declared type, or raise ParamError."""
    origin = typing.get_origin(annotation)
    if annotation is bool:
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
        if isinstance(value, bool):
            return value
        raise ParamError(where, f"expected true/false, got {value!r}")
    if annotation in (int, float):
        try:
            out = annotation(value)
        except (TypeError, ValueError):
            raise ParamError(where, f"expected {annotation.__name__}, got {value!r}") from None
        if annotation is int and isinstance(value, float) and not value.is_integer():
            raise ParamError(where, f"expected an integer, got {value!r}")
        return out
    if annotation is str:
        return str(value)
    if origin in (tuple, list):
        if isinstance(value, str):  # "64,64", or YAML's and Hydra's list form "[64, 64]"
            text = value.strip()
            if text[:1] + text[-1:] in ("[]", "()"):
                text = text[1:-1]
            items = [part.strip() for part in text.split(",")] if text.strip() else []
        else:
            items = list(value)
        (inner, *_rest) = typing.get_args(annotation) or (str,)
        return tuple(_coerce(v, inner, where) for v in items)
    if origin is typing.Literal:
        if value not in typing.get_args(annotation):
            raise ParamError(where, f"expected one of {typing.get_args(annotation)}, got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(annotation)
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null")):
            if type(None) in args:
                return None
        for arg in (a for a in args if a is not type(None)):
            return _coerce(value, arg, where)
    return value


def nest_params(values: dict[str, Any]) -> dict[str, Any]:
    """``{"sac.lr_actor": 1}`` -> ``{"sac": {"lr_actor": 1}}`` (dotted names reach nested
    dataclasses); mappings and dotted names for the same field merge at every depth, later
    entries winning. The input is never modified."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        head, dot, rest = key.partition(".")
        if dot:
            value = {rest: value}
        if isinstance(value, dict):
            value = nest_params(value)
            current = out.get(head)
            if current is not None and not isinstance(current, dict):
                raise ValueError(f"{head!r} is given both as a value and with sub-fields")
            out[head] = deep_merge(current or {}, value)
        else:
            out[head] = value
    return out


def deep_merge(base: dict, update: dict) -> dict:
    """``update`` over ``base``, as a new dict; mappings (nested params) merge key by key."""
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def make_params(params_type: type, values: dict[str, Any], where: str, base: Any = None) -> Any:
    """Build the params dataclass from defaults (or ``base``) overridden by ``values``.

    A field that is itself a dataclass takes a mapping (or dotted names, ``sac.lr_actor``) of
    its own fields.

    Raises:
        ParamError: an unknown name, a value of the wrong type, or a value its dataclass's
            ``__post_init__`` refuses; ``field`` is the path from the root, the message names
            ``where`` (the node or stage) too.
    """
    try:
        return _make(params_type, values, "", base)
    except ParamError as e:
        raise _located(e, where) from None


def _located(error: ParamError, where: str) -> ParamError:
    located = ParamError(error.field, error.problem)
    path = f"{where}.{error.field}" if error.field else where
    located.args = (f"{path}: {error.problem}",)
    return located


def _make(params_type: type, values: dict[str, Any], prefix: str, base: Any) -> Any:
    """make_params without the location; ``prefix`` is the dotted path of ``params_type``."""
    values = nest_params(values)
    hints = typing.get_type_hints(params_type)
    names = {f.name for f in dataclasses.fields(params_type)}
    unknown = sorted(set(values) - names)
    if unknown:
        known = ", ".join(sorted(names))
        raise ParamError(prefix.rstrip("."), f"unknown parameter {unknown[0]!r} (known: {known})")
    coerced = {}
    for key, value in values.items():
        if dataclasses.is_dataclass(hints[key]) and isinstance(value, dict):
            current = getattr(base, key) if base is not None else _field_default(params_type, key)
            coerced[key] = _make(hints[key], value, f"{prefix}{key}.", current)
        else:
            coerced[key] = _coerce(value, hints[key], f"{prefix}{key}")
    try:
        if base is not None:
            return dataclasses.replace(base, **coerced)
        return params_type(**coerced)
    except ParamError as e:  # from __post_init__: its field is relative to params_type
        raise ParamError(f"{prefix}{e.field}", e.problem) from None
    except (TypeError, ValueError) as e:  # a check that names no single field
        raise ParamError(prefix.rstrip(".") or params_type.__name__, f"is invalid: {e}") from None


def _field_default(params_type: type, name: str) -> Any:
    """The default of a dataclass field (its ``default_factory()`` or ``default``; None for
    none): what values for a nested params dataclass are laid over, so that a layer naming
    some of its fields keeps the field's own default for the rest (``online``'s
    ``d4rl_online_config()``, not ``OnlineSACConfig()``'s class defaults)."""
    field = next(f for f in dataclasses.fields(params_type) if f.name == name)
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return None if field.default is dataclasses.MISSING else field.default


def params_dict(params: Any) -> dict:
    """The params dataclass as plain JSON-able values (tuples become lists)."""
    return json_ready(dataclasses.asdict(params))


def json_ready(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    return obj
