"""Re-export: the termination functions are env facts, in ``domain_pipe.envs.termination``
(functions) and ``domain_pipe.envs.registry`` (the env -> function map)."""

from __future__ import annotations

from domain_pipe.envs.registry import ENV_SPECS, termination_fn
from domain_pipe.envs.termination import (
    STATE_BOUND,
    TerminationFn,
    halfcheetah_termination,
    hopper_termination,
    never_terminates,
    walker2d_termination,
)

TERMINATION_FNS: dict[str, TerminationFn] = {n: s.termination for n, s in ENV_SPECS.items()}

__all__ = [
    "STATE_BOUND",
    "TERMINATION_FNS",
    "TerminationFn",
    "halfcheetah_termination",
    "hopper_termination",
    "never_terminates",
    "termination_fn",
    "walker2d_termination",
]
