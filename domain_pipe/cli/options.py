"""Option types shared by the commands, and the rule that turns a parameter error into the
name of the option that set it."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from domain_pipe.cli import ui
from domain_pipe.core.errors import UserError
from domain_pipe.orchestration.workflows import Given

__all__ = ["Given", "parse_age", "parse_seeds", "profile_of", "set_overrides"]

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
ModelOpt = Annotated[
    Optional[str],
    typer.Option(
        "--model",
        help="Key of a fit-model artifact fitted on this dataset, used instead of fitting one.",
    ),
]


def profile_of(pipeline: ui.Pipeline, profile: str | None) -> str:
    """--profile, checked, else the graph's default profile."""
    if profile is not None and profile not in pipeline.spec.profiles:
        known = ", ".join(pipeline.spec.profiles)
        raise UserError(f"--profile: unknown profile {profile!r} (profiles: {known})")
    return pipeline.check_profile(profile or pipeline.spec.default_profile)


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
