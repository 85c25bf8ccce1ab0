"""The option block every command shares (``Common``, declared once by ``command``), the other
shared option types, and the parsers of list-like option values."""

from __future__ import annotations

import functools
import inspect
import re
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer

from domain_pipe.cli import ui
from domain_pipe.core.errors import UserError
from domain_pipe.core.graph_file import find_graph
from domain_pipe.core.project import PROJECT
from domain_pipe.orchestration.workflows import Given
from domain_pipe.store.plan import AUTO, Planner
from domain_pipe.store.spec import load_pipeline
from domain_pipe.store.stage import nest_params

if TYPE_CHECKING:
    import click  # typer's own copy at run time

__all__ = [
    "Common",
    "Given",
    "command",
    "field_options",
    "fill_profile_defaults",
    "parse_grid_fields",
    "parse_age",
    "parse_list",
    "parse_seeds",
    "profile_defaults",
    "profile_of",
    "set_overrides",
    "with_fields",
]

StoreOpt = Annotated[
    Optional[Path],
    typer.Option(
        "--store", help="Artifact store directory [default: $DOMAIN_PIPE_STORE, else ./artifacts]."
    ),
]
ProfileOpt = Annotated[
    Optional[str],
    typer.Option(
        "--profile",
        help="Budget profile: paper | cpu | smoke [default: cpu, the default_profile of "
        "stages.yaml].",
    ),
]
SeedOpt = Annotated[
    Optional[int], typer.Option("--seed", help="Seed (>= 0) of the command's stage [default: 0].")
]
JsonOpt = Annotated[
    bool,
    typer.Option(
        "--json",
        help='Print one JSON object on stdout (on failure {"error": ..., "exit_code": N}); '
        "logs go to stderr.",
    ),
]
DebugOpt = Annotated[bool, typer.Option("--debug", help="Show tracebacks on errors.")]
DeviceOpt = Annotated[
    str, typer.Option("--device", help="auto (cuda when available) | cpu | cuda.")
]
ThreadsOpt = Annotated[
    Optional[int],
    typer.Option(
        "--threads",
        help="torch intra-op threads [default: $DOMAIN_PIPE_THREADS, else $OMP_NUM_THREADS, "
        "else the cores this process may use].",
    ),
]
DryRunOpt = Annotated[
    bool,
    typer.Option(
        "--dry-run",
        help="Print the plan (each stage cached / stale / missing, with keys); run nothing.",
    ),
]
SetOpt = Annotated[
    Optional[list[str]],
    typer.Option("--set", help="Override a node parameter: NODE.PARAM=VALUE (repeatable)."),
]
FieldSetOpt = Annotated[
    Optional[list[str]],
    typer.Option(
        "--set",
        help="Set any parameter of the run: FIELD=VALUE, dotted as `show` prints them "
        "(method.disc_normalize=true, method.sac.lr_actor=3e-4); repeatable; checked before "
        "anything runs.",
    ),
]
ConfigOpt = Annotated[
    Optional[Path],
    typer.Option(
        "--config",
        help="A YAML file of parameters for a run with many changes: the same FIELDs, nested "
        "(method: {omega_at: state}) or dotted; --set and the command's options win over it.",
    ),
]
EnvOpt = Annotated[
    Optional[str],
    typer.Option(
        "--env",
        help="The dataset's env: hopper | halfcheetah | walker2d | toy [default: from the "
        "dataset's name, else from its dims when they fit one env].",
    ),
]
DatasetOpt = Annotated[
    str,
    typer.Option(
        "--dataset",
        help="A D4RL .hdf5 path, a Minari dir or id, 'toy', or a name like hopper-medium-v2 "
        "(local D4RL file, else local Minari, else generated on demand).",
    ),
]
StackOpt = Annotated[
    Optional[bool],
    typer.Option(
        "--stack/--no-stack",
        help="Train runs that differ only in the seed as one stack (one batched update for all "
        "of them; each seed keeps its own artifact and key, its numbers within float tolerance "
        "of a lone run's), or one after another [default: stack on CUDA; one after another on "
        "CPU, where a stack measured slower per seed]. Only seeds on one model stack "
        "(--shared-model or --model).",
    ),
]
JobsOpt = Annotated[
    Optional[int],
    typer.Option(
        "--jobs",
        "-j",
        help="Nodes built at once, each in its own process with --threads torch threads (default "
        "1), as make -j does; 1 builds one node after another with all the cores [default: the "
        "cores this process may use; with --executor ray, the tasks the cluster holds at "
        "once].",
        show_default=False,
    ),
]
SharedModelOpt = Annotated[
    bool,
    typer.Option(
        "--shared-model",
        help="One dynamics model (fit-model's seed 0) for every seed, instead of a model per "
        "seed (fit-model's seed = the run's, as the paper graph does); the model's key is part "
        "of each run's key. Seeds on one model can stack (--stack).",
    ),
]
ModelOpt = Annotated[
    Optional[str],
    typer.Option(
        "--model",
        help="Key of a fit-model artifact fitted on this dataset, used instead of fitting one.",
    ),
]


@dataclass(frozen=True)
class Common:
    """The options that most commands share, parsed once by ``command``."""

    store: Path | None = None  # --store: the artifact store [default: $DOMAIN_PIPE_STORE, ...]
    profile: str | None = None  # --profile: budget profile [default: the graph's default]
    dry_run: bool = False  # --dry-run: print the plan, run nothing
    device: str = "auto"  # --device: auto | cpu | cuda
    threads: int | None = None  # --threads: torch intra-op threads [default: see ThreadsOpt]
    json_out: bool = False  # --json: one JSON object on stdout
    debug: bool = False  # --debug: tracebacks on errors

    def open(self, *, existing: bool = False) -> tuple[ui.Pipeline, str]:
        """The pipeline on --store and the checked --profile (``existing``: the store must be
        there already, for commands that only read it)."""
        pipeline = ui.open_pipeline(self.store, existing=existing, device=self.device)
        return pipeline, profile_of(pipeline, self.profile)

    def compute(self) -> str:
        """Set torch's threads and resolve --device ("cpu" or "cuda"); imports torch, so call it
        only when a stage is about to run."""
        return ui.setup_compute(self.device, self.threads)


_COMMON_TYPES: dict[str, Any] = {  # Common field -> its option type
    "store": StoreOpt,
    "profile": ProfileOpt,
    "dry_run": DryRunOpt,
    "device": DeviceOpt,
    "threads": ThreadsOpt,
    "json_out": JsonOpt,
    "debug": DebugOpt,
}


def command(
    *, omit: tuple[str, ...] = (), defaults: dict[str, Any] | None = None, **types: Any
) -> Callable:
    """Declare a command that takes the shared option block as ``common: Common``.

    The decorated function lists only its own options, plus a keyword ``common``. The wrapper
    adds the block's options to the signature Typer reads, checks --device and --threads (no
    torch), and runs the body under ``ui.exit_codes`` (one line and exit code 2 on bad input).

    Args:
        omit: fields of ``Common`` the command does not take (e.g. ``("dry_run", "device")``).
        defaults: a default other than ``Common``'s (``{"dry_run": True}``).
        types: an option type to use instead of the shared one (``dry_run=CellsDryRunOpt``).
    """
    names = [f.name for f in fields(Common) if f.name not in omit]

    def decorate(body: Callable) -> Callable:
        own = inspect.signature(body, eval_str=True)
        params = [p for p in own.parameters.values() if p.name != "common"]
        default = {f.name: f.default for f in fields(Common)} | (defaults or {})
        params += [
            inspect.Parameter(
                name,
                inspect.Parameter.KEYWORD_ONLY,
                default=default[name],
                annotation=types.get(name, _COMMON_TYPES[name]),
            )
            for name in names
        ]

        @functools.wraps(body)
        def run(**kwargs: Any) -> Any:
            common = Common(**{name: kwargs.pop(name) for name in names})
            with ui.exit_codes(common.debug, common.json_out):
                ui.check_compute(common.device, common.threads)
                return body(**kwargs, common=common)

        run.__signature__ = own.replace(parameters=params)  # type: ignore[attr-defined]
        run.__annotations__ = {p.name: p.annotation for p in params}
        return run

    return decorate


@functools.cache
def _default_planner() -> Planner:
    """A planner over the graph a command uses without --graph (loaded once per process); a
    param at ``auto`` resolves as for ``--device cpu`` (no torch; help shows ``auto`` itself)."""
    host = PROJECT.host("cpu") if PROJECT.host else None
    return Planner(load_pipeline(find_graph(None)), PROJECT, host=host)


_PROFILE_MARK = re.compile(r"<per-profile ([\w-]+) ([\w.]+)>")


def profile_defaults(stage: str, field: str) -> str:
    """A placeholder in an option's help for a stage parameter's value under each profile;
    ``fill_profile_defaults`` writes the values in when help is shown (reading them loads the
    graph and imports the stage's module, which a command that is not asking for help skips)."""
    return f"<per-profile {stage} {field}>"


def precision_option(stage: str) -> Any:
    """``--precision`` of a command whose runs are ``stage``'s, its default per profile."""
    return Annotated[
        Optional[str],
        typer.Option(
            "--precision",
            help="auto | fp32 | bf16: bf16 runs the training matmuls in bfloat16 under autocast "
            "(weights, Adam state, losses stay fp32), its own artifact; faster only where the "
            "hardware multiplies bf16 natively, 16–24× slower where torch emulates it. auto "
            "picks when the run is planned: bf16 on a CPU with amx_bf16 or avx512_bf16 "
            "(--device cpu) or a CUDA device with bf16 (--device cuda, or auto with a GPU), "
            "else fp32; the key holds the value picked, and --dry-run says which and why "
            f"[default: {profile_defaults(stage, 'precision')}].",
        ),
    ]


PrecisionOpt = precision_option("train-policy")  # train-policy, sweep
FitPrecisionOpt = precision_option("fit-model")


def fill_profile_defaults(command: click.Command, args: list[str]) -> None:
    """Replace the ``profile_defaults`` placeholders in the help of ``command``'s options, and of
    the subcommands ``args`` names, by ``smoke 300, cpu 20000, paper 1000000``: the value under
    each profile of the default graph (its profile values over the params' own defaults). A
    graph that does not load gives a pointer to stages.yaml instead."""
    for param in command.params:
        if param.help and "<per-profile" in param.help:  # type: ignore[attr-defined]
            param.help = _PROFILE_MARK.sub(  # type: ignore[attr-defined]
                lambda m: _per_profile(m[1], m[2]),
                param.help,  # type: ignore[attr-defined]
            )
    for name, sub in getattr(command, "commands", {}).items():
        if name in args:
            fill_profile_defaults(sub, args)


def _per_profile(stage: str, field: str) -> str:
    try:
        planner = _default_planner()
        shown = []
        for profile in planner.spec.profiles:
            asked = nest_params(planner.spec.stages[stage].profile_params.get(profile, {}))
            if asked.get(field) == AUTO:  # the host's choice when the run is planned
                shown.append(f"{profile} {AUTO}")
                continue
            value = planner.resolve_params(stage, profile)
            for name in field.split("."):
                value = getattr(value, name)
            shown.append(f"{profile} {'none' if value is None else value}")
    except Exception:  # noqa: BLE001 - help must show even when the graph is broken
        return f"per profile: {stage} {field} in stages.yaml"
    return ", ".join(reversed(shown))  # smallest budget first


def profile_of(pipeline: ui.Pipeline, profile: str | None) -> str:
    """--profile, checked, else the graph's default profile."""
    if profile is not None and profile not in pipeline.spec.profiles:
        known = ", ".join(pipeline.spec.profiles)
        raise UserError(f"--profile: unknown profile {profile!r} (profiles: {known})")
    return pipeline.check_profile(profile or pipeline.spec.default_profile)


def parse_list(text: str | None, option: str, kind: type) -> tuple:
    """``--lambda 0.1,0.5`` -> (0.1, 0.5); None -> (None,) (the default applies)."""
    if text is None:
        return (None,)
    try:
        values = tuple(kind(part.strip()) for part in text.split(","))
    except ValueError:
        raise UserError(
            f"{option} {text!r}: expected a comma-separated list of {kind.__name__} values"
        ) from None
    if len(set(values)) != len(values):
        raise UserError(f"{option} {text!r}: a value is given twice")
    return values


def field_options(set_: list[str] | None, config: Path | None = None) -> dict[str, tuple]:
    """``--config FILE`` then ``--set FIELD=VALUE`` as ``Given`` options: field path ->
    (the option that set it, value); a --set wins over the file. Values stay as given (the
    params' own checks coerce and check them, as for the graph's parameters)."""
    out: dict[str, tuple] = {}
    if config is not None:
        out.update(
            (path, (f"--config {config}: {path}", value))
            for path, value in read_run_config(config).items()
        )
    for item in set_ or []:
        path, sep, value = item.partition("=")
        if not (sep and path.strip() and " " not in path.strip()):
            raise UserError(f"--set {item!r}: expected FIELD=VALUE (e.g. method.omega_at=state)")
        out[path.strip()] = (f"--set {path.strip()}", value)
    return out


def read_run_config(path: Path) -> dict[str, Any]:
    """A ``--config`` YAML file as {dotted field path: value} (nested mappings flattened)."""
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except OSError as e:
        raise UserError(f"--config {path}: cannot read it ({e.strerror or e})") from None
    except yaml.YAMLError as e:
        raise UserError(f"--config {path}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise UserError(f"--config {path}: expected a mapping of FIELD: VALUE")

    def flat(mapping: dict, prefix: str) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in mapping.items():
            name = f"{prefix}{key}"
            if isinstance(value, dict):
                out.update(flat(value, f"{name}."))
            else:  # YAML's null is the params' none (a missing value would mean "not given")
                out[name] = "none" if value is None else value
        return out

    return flat(data, "")


def parse_grid_fields(items: list[str] | None) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """``--grid FIELD=V1,V2`` items as ((field, (V1, V2)), ...), in the order given."""
    out: dict[str, tuple[str, ...]] = {}
    for item in items or []:
        path, sep, values = item.partition("=")
        path = path.strip()
        choices = tuple(v.strip() for v in values.split(","))
        if not (sep and path and " " not in path and all(choices)):
            raise UserError(
                f"--grid {item!r}: expected FIELD=V1,V2 (e.g. method.omega_at=state,batch)"
            )
        if path in out:
            raise UserError(f"--grid {path}: given twice; list every value in one --grid")
        if len(set(choices)) != len(choices):
            raise UserError(f"--grid {item!r}: a value is given twice")
        out[path] = choices
    return tuple(out.items())


def with_fields(options: dict[str, tuple], fields_given: dict[str, tuple]) -> dict[str, tuple]:
    """A command's own options over the ``field_options`` (--config, --set).

    Raises:
        UserError: an option and --set both set one field (which one is meant is unclear).
    """
    merged = dict(fields_given)
    for path, (name, value) in options.items():
        if value is None:
            merged.setdefault(path, (name, value))
            continue
        if merged.get(path, ("",))[0].startswith("--set"):
            raise UserError(f"{name} and --set {path} both set {path}: give one of them")
        merged[path] = (name, value)
    return merged


def set_overrides(items: list[str] | None) -> dict[str, dict]:
    """``--set NODE.PARAM=VALUE`` items as {node: {param: value}}."""
    out: dict[str, dict] = {}
    for item in items or []:
        lhs, sep, value = item.partition("=")
        node, dot, param = lhs.partition(".")  # node names have no dots; params may (sac.lr_actor)
        if not (sep and dot and node and param):
            raise UserError(f"--set {item!r}: expected NODE.PARAM=VALUE")
        out.setdefault(node, {})[param] = value
    return out


_UNITS = {"s": 1, "m": 60, "h": 3600, "d": 86400, "w": 604800}


def parse_age(text: str, option: str) -> float:
    """``--older-than 7d`` -> seconds; units s, m, h, d, w."""
    number, unit = text[:-1], text[-1:].lower()
    try:
        value = float(number)
    except ValueError:
        value = -1.0
    if unit not in _UNITS or value < 0:
        raise UserError(f"{option} {text!r}: expected a number >= 0 and a unit s|m|h|d|w (7d)")
    return value * _UNITS[unit]


def parse_seeds(text: str, option: str) -> list[int]:
    """``--seeds 0-4`` / ``0,2,5`` / ``0-2,7`` -> [0, 1, 2, 3, 4] (distinct seeds >= 0, in order).

    Raises:
        UserError: not a list of seeds and ranges, a seed < 0, an empty range or a repeat.
    """
    seeds: list[int] = []
    for part in text.split(","):
        lo, dash, hi = part.strip().partition("-")
        try:
            first, last = int(lo), int(hi if dash else lo)
        except ValueError:
            raise UserError(
                f"{option} {text!r}: expected seeds and ranges like 0-4 or 0,2,5"
            ) from None
        if first < 0 or last < first:
            raise UserError(f"{option} {text!r}: {part.strip()} is not a range of seeds >= 0")
        seeds.extend(range(first, last + 1))
    if len(set(seeds)) != len(seeds):
        raise UserError(f"{option} {text!r}: a seed is given twice")
    return seeds


def stack_seeds(stack: bool | None, device: str) -> bool:
    """--stack/--no-stack as given, else stack on CUDA only: on this project's 2-core CPU a stack
    of 5 default-DOMAIN seeds trains each seed at about half one seed's rate (docs/design.md
    §5.5)."""
    return stack if stack is not None else device == "cuda"
