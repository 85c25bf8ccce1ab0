"""The configuration of one DOMAIN / COMBO / MOPO run (the implementation is ``model_based.py``
and ``model_based_trainer.py``). Seed and device are arguments of the run, not config fields."""

from __future__ import annotations

from dataclasses import dataclass, field

from domain_pipe.agents.sac_config import SACConfig
from domain_pipe.core.errors import UserError
from domain_pipe.data.checks import (
    ParamError,
    require_choice,
    require_fraction,
    require_nonnegative,
    require_positive,
)
from domain_pipe.envs.registry import get_env_spec

ALGOS = ("domain", "combo", "mopo")
ALGO_NAMES = {"domain": "DOMAIN", "combo": "COMBO", "mopo": "MOPO"}  # in tables and logs
# What --algo combo / mopo sets beyond the fields' defaults (DOMAIN's engine): each baseline as
# its authors ran it. train-policy's planning applies these wherever no other layer (profile,
# node, command, --set) names the field; docs/design.md §5.3 cites each value's source.
PUBLISHED_SETTINGS: dict[str, dict] = {
    # OfflineRL-Kit (e3ce697) run_example/run_combo.py and policy/model_based/combo.py
    "combo": {
        "penalty_states": "mix",  # rho_s "mix": real and model states (run_combo.py:64)
        "num_next_actions": 10,  # 10 π(·|s′) actions valued at Q(s, ·) (combo.py:181)
        "sac": {
            "backup_entropy": False,  # deterministic_backup True (run_combo.py:58)
            "actor_hidden": [256, 256, 256],  # --hidden-dims 256 256 256 (run_combo.py:47)
            "critic_hidden": [256, 256, 256],
        },
    },
    # tianheyu927/mopo (e5efe3e); max ‖σ‖ over all members is mopo_members' default
    "mopo": {
        "real_ratio": 0.05,  # examples/config/d4rl/base.py:25
        "sac": {
            "lr_actor": 3e-4,  # one lr for actor, critic, α (examples/development/base.py:50)
            "lr_alpha": 3e-4,
            "target_entropy": -3.0,  # every task (examples/config/d4rl/base.py:26)
        },
    },
}
# The runs Table 2 compares: the three algos, and COMBO's penalty on DOMAIN's engine (DOMAIN
# with ω uniform: model states, 10 + 10 actions, entropy backup), the same-engine ablation
METHODS = ("domain", "combo", "mopo", "domain-omega-uniform")
METHOD_NAMES = {
    **ALGO_NAMES,
    "domain-omega-uniform": "DOMAIN, ω uniform",
    "domain-oracle": "DOMAIN, ω oracle",
}


def method_of(method: dict) -> str:
    """The ``METHODS`` entry of a run's method params (``asdict`` of its config)."""
    if method.get("algo") == "domain" and method.get("omega") == "uniform":
        return "domain-omega-uniform"
    if method.get("algo") == "domain" and method.get("omega") == "oracle":
        return "domain-oracle"  # a control, in no table of the paper (issue 43)
    return method.get("algo", "domain")


# "oracle": g at each stored model pair is the simulator's true error ‖ŝ' − s'‖₂ of that pair,
# computed when the rollout is made and stored with it (issue 43; docs/design.md §6.4c)
OMEGA_MODES = ("kl", "kl3", "ratio", "uniform", "oracle")
# the envs whose true next state the oracle can compute: the MuJoCo tasks of
# envs/true_dynamics.py (VELOCITY_CLIP) and the toy (its mean next state; agents/oracle.py)
ORACLE_ENVS = ("hopper", "halfcheetah", "walker2d", "toy")
OMEGA_AT = ("state", "action", "batch", "factored")
PENALTY_STATES = ("model", "mix")
TD_WEIGHT_MODES = ("none", "ratio")
MOPO_MEMBERS = ("elites", "all")


def oracle_env(env_name: str | None) -> str | None:
    """The ``ORACLE_ENVS`` entry ``env_name`` names (aliases resolved); None where it names no
    env with a true next state (a user's env, the random env, an unknown name, None)."""
    if env_name is None:
        return None
    try:
        name = get_env_spec(env_name).name
    except UserError:
        return None
    return name if name in ORACLE_ENVS else None


def refuse_without_oracle(env_name: str | None) -> None:
    """UserError (exit 2) unless ``env_name`` has a true next state for the oracle."""
    if oracle_env(env_name) is None:
        raise UserError(
            f"--omega oracle needs the env's true dynamics; {env_name or 'the dataset'!r} has "
            f"none (one of {', '.join(ORACLE_ENVS)})"
        )


@dataclass(frozen=True)
class ModelBasedConfig:
    """Method, penalty, rollouts and schedule of one run; ``sac`` holds the agent's SAC part.

    Every default is DOMAIN's: ``algo`` alone picks the penalty. COMBO and MOPO as published
    are ``published_config(algo)`` (what ``--algo`` gives on the command line).
    """

    algo: str = "domain"  # "domain" | "combo" | "mopo"
    # kl | kl3 | ratio | uniform | oracle; None: kl (domain), uniform (combo)
    omega: str | None = None
    # where ω weighs the penalty: "state" (g at the stored pair scales its state's LSE),
    # "action" (g at every penalty action inside each state's LSE), "batch" (one LSE over all
    # pairs, Eq. 9) or "factored" (g's mass per state weighs its LSE, g within it the actions);
    # None: batch where ω comes from the discriminators, state where ω is uniform (COMBO) or
    # MOPO. With ω uniform each reading is its own control (ĝ ≡ 1)
    omega_at: str | None = None
    penalty_states: str = "model"  # states of the LSE term: model rows, or "mix" (every row)
    td_weight: str = "none"  # "none" | "ratio": H2O weights clamp(exp(−ℓ), 1e-45, 1) on model TD
    cql_lambda: float = 5.0  # λ of the conservative critic penalty (domain, combo)
    num_random_actions: int = 10  # uniform actions per model state in the LSE
    num_policy_actions: int = 10  # actions from π(·|s) per penalty state in the LSE
    # actions from π(·|s′) per penalty state, valued at Q(s, ·) (published COMBO's third set)
    num_next_actions: int = 0
    kl_samples: int = 10  # m next states drawn from the ensemble per model pair for g(s, a)
    disc_hidden: int = 256  # width of each hidden layer of D_sa and D_sas
    disc_layers: int = 1  # hidden layers of D_sa and D_sas (the paper's Table: 1)
    disc_lr: float = 3e-4  # Adam learning rate of the discriminators
    disc_noise: float = 0.1  # std of the Gaussian noise on discriminator inputs in training
    # discriminator inputs standardised by the offline data's per-dimension mean and std, and
    # disc_noise relative to each dimension's std (False: raw inputs, absolute noise)
    disc_normalize: bool = False
    disc_batch_size: int = 256  # fresh offline rows and as many model rows per disc step
    mopo_penalty: float = 1.0  # c in MOPO's r − c·max ‖σ‖
    # the members MOPO's max ‖σ‖ is over: "all" (MOPO's code: every member's output) or "elites"
    mopo_members: str = "all"
    rollout_length: int = 5  # H, model steps per rollout
    rollout_every: int = 1000  # gradient steps between rollouts (one at step 0)
    rollout_batch: int = 50_000  # start states per rollout, drawn from the offline data
    model_retain_epochs: int = 5  # model buffer holds rollout_batch · H · this many transitions
    real_ratio: float = 0.5  # fraction of each SAC batch from offline data (1 − f)
    total_steps: int = 1_000_000  # gradient steps
    eval_every: int = 1000  # gradient steps between evaluations (one epoch)
    eval_episodes: int = 10  # deterministic episodes per evaluation
    score_last_evals: int = 5  # final score = mean normalised score of the last evaluations
    checkpoint_every: int = 10_000  # gradient steps between resume checkpoints
    sac: SACConfig = field(default_factory=SACConfig)  # DOMAIN's SAC (entropy backup, Eq. 6)

    def __post_init__(self) -> None:
        require_choice(self, "algo", ALGOS)
        if self.omega is not None:
            require_choice(self, "omega", OMEGA_MODES)
        if self.algo == "combo" and self.omega not in (None, "uniform"):
            raise ParamError("omega", "must be uniform for COMBO; use algo domain for other ω")
        if self.omega_at is not None:
            require_choice(self, "omega_at", OMEGA_AT)
        if self.omega_mode == "oracle" and self.omega_at not in (None, "state"):
            raise ParamError(
                "omega_at",
                f"must be state for omega oracle (the true error is stored per model pair, "
                f"not at the penalty's actions), got {self.omega_at!r}",
            )
        require_choice(self, "penalty_states", PENALTY_STATES)
        if self.omega_at not in (None, "state") and self.omega_mode is None:
            raise ParamError("omega_at", f"must be state for MOPO (no ω), got {self.omega_at!r}")
        require_choice(self, "td_weight", TD_WEIGHT_MODES)
        require_choice(self, "mopo_members", MOPO_MEMBERS)
        if self.omega_mode == "oracle" and self.td_weight != "none":
            raise ParamError("td_weight", "must be none for omega oracle (it has no discriminator)")
        if self.algo == "mopo" and self.td_weight != "none":
            raise ParamError("td_weight", "must be none for MOPO (it has no discriminator)")
        require_nonnegative(self, "cql_lambda", "disc_noise", "mopo_penalty", "num_next_actions")
        require_positive(
            self,
            "num_random_actions",
            "num_policy_actions",
            "kl_samples",
            "disc_hidden",
            "disc_layers",
            "disc_lr",
            "disc_batch_size",
            "rollout_length",
            "rollout_every",
            "rollout_batch",
            "model_retain_epochs",
            "total_steps",
            "eval_every",
            "eval_episodes",
            "score_last_evals",
            "checkpoint_every",
        )
        require_fraction(self, "real_ratio")
        if not 0 < self.num_offline < self.sac.batch_size:
            raise ParamError(
                "real_ratio",
                f"leaves no offline or no model rows in a batch of {self.sac.batch_size}, "
                f"got {self.real_ratio}",
            )

    @property
    def omega_mode(self) -> str | None:
        """The resolved ω mode (None for MOPO)."""
        if self.algo == "mopo":
            return None
        return self.omega or ("uniform" if self.algo == "combo" else "kl")

    @property
    def omega_at_mode(self) -> str:
        """The resolved ``omega_at``: batch with a discriminator ω, state with uniform or oracle ω
        or MOPO."""
        if self.omega_at is not None:
            return self.omega_at
        return "state" if self.omega_mode in ("uniform", "oracle", None) else "batch"

    @property
    def uses_oracle(self) -> bool:
        """ω from the simulator's true error, stored with each model pair at rollout time."""
        return self.omega_mode == "oracle"

    @property
    def uses_critic_penalty(self) -> bool:
        """DOMAIN and COMBO penalise the critic; MOPO penalises rewards instead."""
        return self.algo != "mopo"

    @property
    def uses_discriminator(self) -> bool:
        """The discriminators are trained when ω or the TD weights need ℓ."""
        return self.omega_mode in ("kl", "kl3", "ratio") or self.td_weight == "ratio"

    @property
    def num_offline(self) -> int:
        """Offline rows of each SAC batch (the first ones): real_ratio · batch truncated, as
        MOPO's and OfflineRL-Kit's code do (``int(batch_size * real_ratio)``: 0.05 · 256 → 12)."""
        return int(self.real_ratio * self.sac.batch_size)

    @property
    def num_penalty_states(self) -> int:
        """States of each batch in the penalty's LSE: the model rows, or all with "mix"."""
        return self.sac.batch_size - (0 if self.penalty_states == "mix" else self.num_offline)

    @property
    def num_penalty_actions(self) -> int:
        """K = K1 + K2 + K3 actions per penalty state."""
        return self.num_random_actions + self.num_policy_actions + self.num_next_actions

    @property
    def model_buffer_capacity(self) -> int:
        """rollout_batch · H · model_retain_epochs transitions."""
        return self.rollout_batch * self.rollout_length * self.model_retain_epochs


def published_config(algo: str, **fields: object) -> ModelBasedConfig:
    """The config of ``algo`` as its authors ran it: ``PUBLISHED_SETTINGS[algo]`` under
    ``fields`` (nested mappings for ``sac``), as train-policy's planning applies them.

    Example: ``published_config("combo", cql_lambda=0.5, sac={"batch_size": 128})``.
    """
    from domain_pipe.store.stage import deep_merge, make_params

    values = deep_merge(PUBLISHED_SETTINGS.get(algo, {}), {"algo": algo, **fields})
    return make_params(ModelBasedConfig, values, "method")
