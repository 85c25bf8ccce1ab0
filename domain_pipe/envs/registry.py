"""The one table of env facts: gymnasium id and kwargs, dims, D4RL reference returns, termination.

Every module that needs a fact about an env reads it here (``get_env_spec`` / ``ENV_SPECS``).
Dataset-level defaults (the paper's rollout length and λ per dataset) live with dataset naming,
in ``domain_pipe.data.resolve.paper_hyperparameters``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from domain_pipe.core.errors import UserError

if TYPE_CHECKING:
    from domain_pipe.envs.termination import TerminationFn

TOY_ENV = "toy"


@dataclass(frozen=True)
class EnvSpec:
    """Facts about one env.

    Attributes:
        name: short name (``hopper``, ..., ``toy``), the key of ``ENV_SPECS``.
        gym_id: gymnasium id (``Hopper-v5``); None for the toy MDP, built by ``make_env``.
        kwargs: extra ``gym.make`` keyword arguments (read-only).
        obs_dim, act_dim: observation and action widths (gymnasium v5 and D4RL v2 agree).
        ref_random, ref_expert: D4RL reference returns of the normalised score; None for the toy.
        d4rl_medium: the normalised score of D4RL's medium data for the env (its v2 datasets'
            mean return, rounded): the level an online run stopping at "medium" aims for.
        termination_name: the name of its true done(s') in ``domain_pipe.envs.termination``
            (looked up by ``termination``, so reading env facts does not import torch).
        aliases: other spellings found in dataset and gym names (``cheetah``, ``walker``).
    """

    name: str
    gym_id: str | None
    obs_dim: int
    act_dim: int
    termination_name: str
    ref_random: float | None = None
    ref_expert: float | None = None
    d4rl_medium: float | None = None
    kwargs: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    aliases: tuple[str, ...] = ()

    @property
    def termination(self) -> TerminationFn:
        """The true done(s') on batched next observations, (N, obs_dim) -> (N,) bool."""
        from domain_pipe.envs import termination

        return getattr(termination, self.termination_name)

    @property
    def is_mujoco(self) -> bool:
        """A gymnasium MuJoCo task (everything but the toy MDP)."""
        return self.gym_id is not None

    @property
    def ref_returns(self) -> tuple[float, float] | None:
        """(random, expert) D4RL reference returns, or None (the toy MDP)."""
        if self.ref_random is None or self.ref_expert is None:
            return None
        return self.ref_random, self.ref_expert


# Reference returns: D4RL's own table (d4rl/infos.py). The DOMAIN paper's text lists the hopper
# and walker2d values swapped; D4RL's table wins (docs/design.md §2.2).
# Walker2d uses the old ``walker2d.xml`` asset that ships with gymnasium, whose foot frictions
# are 0.9 (right) / 1.9 (left) as in D4RL; the v5 default asset sets both feet to 1.9
# (docs/design.md §2.4).
ENV_SPECS: Mapping[str, EnvSpec] = MappingProxyType(
    {
        spec.name: spec
        for spec in (
            EnvSpec(
                "hopper",
                "Hopper-v5",
                obs_dim=11,
                act_dim=3,
                termination_name="hopper_termination",
                ref_random=-20.272305,
                ref_expert=3234.3,
                d4rl_medium=44.0,
            ),
            EnvSpec(
                "halfcheetah",
                "HalfCheetah-v5",
                obs_dim=17,
                act_dim=6,
                termination_name="halfcheetah_termination",
                ref_random=-280.178953,
                ref_expert=12135.0,
                d4rl_medium=40.0,
                aliases=("half_cheetah", "cheetah"),
            ),
            EnvSpec(
                "walker2d",
                "Walker2d-v5",
                obs_dim=17,
                act_dim=6,
                termination_name="walker2d_termination",
                ref_random=1.629008,
                ref_expert=4592.3,
                d4rl_medium=62.0,
                kwargs=MappingProxyType({"xml_file": "walker2d.xml"}),
                aliases=("walker",),
            ),
            EnvSpec(TOY_ENV, None, obs_dim=1, act_dim=1, termination_name="never_terminates"),
        )
    }
)
MUJOCO_ENVS: tuple[str, ...] = tuple(n for n, s in ENV_SPECS.items() if s.is_mujoco)
_SEPARATORS = re.compile(r"[-_.]")
_ALIASES = {alias: spec.name for spec in ENV_SPECS.values() for alias in spec.aliases}
_SPLIT_ALIASES = {alias: env for alias, env in _ALIASES.items() if _SEPARATORS.search(alias)}


def known_env_names() -> list[str]:
    """Every env name, sorted."""
    return sorted(ENV_SPECS)


def get_env_spec(name: str) -> EnvSpec:
    """The spec of env ``name``. Raises UserError (one line, listing the known envs)."""
    try:
        return ENV_SPECS[name]
    except KeyError:
        known = ", ".join(known_env_names())
        raise UserError(f"unknown env {name!r}; known envs: {known}") from None


def termination_fn(name: str) -> TerminationFn:
    """The true termination function of env ``name``. Raises UserError for an unknown env."""
    return get_env_spec(name).termination


def env_from_name(name: str) -> str:
    """Base env of a dataset or gym name, lower case (unknown envs come back as their head).

    ``"hopper-medium-v2"`` -> ``"hopper"``, ``"halfcheetah_medium_expert-v2.hdf5"`` ->
    ``"halfcheetah"``, ``"Walker2d-v5"`` -> ``"walker2d"``, ``"mujoco/hopper/medium-v0"`` ->
    ``"hopper"``, ``"toy"`` -> ``"toy"``.
    """
    parts = [p for p in name.strip().lower().split("/") if p]
    if not parts:
        raise ValueError("empty dataset/env name")
    base = parts[1] if len(parts) >= 3 else parts[-1]  # Minari ids: namespace/env/dataset-vN
    for alias, env in _SPLIT_ALIASES.items():  # aliases that contain a separator: a prefix
        if base.startswith(alias):
            return env
    head = _SEPARATORS.split(base)[0]
    return _ALIASES.get(head, head)
