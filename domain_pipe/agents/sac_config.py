"""The SAC hyper-parameters (``SACConfig``), apart from the engine (``agents/sac.py``) so
that planning a run, which validates its params, imports no torch."""

from __future__ import annotations

from dataclasses import dataclass

from domain_pipe.data.checks import (
    ParamError,
    require_all_positive,
    require_fraction,
    require_positive,
)

LOG_STD_MIN = -5.0  # default clamps of the actor's pre-tanh log-std (``TanhGaussianActor``)
LOG_STD_MAX = 2.0


@dataclass(frozen=True)
class SACConfig:
    """SAC hyper-parameters; defaults are the DOMAIN paper's (docs/design.md §5)."""

    actor_hidden: tuple[int, ...] = (256, 256)  # actor hidden widths (ReLU)
    critic_hidden: tuple[int, ...] = (256, 256)  # hidden widths of each critic (ReLU)
    num_critics: int = 2  # stacked Q-networks; the backup takes their min
    lr_actor: float = 1e-4  # Adam learning rate of the actor
    lr_critic: float = 3e-4  # Adam learning rate of the critics
    lr_alpha: float = 1e-4  # Adam learning rate of log α
    gamma: float = 0.99  # discount factor
    tau: float = 5e-3  # Polyak rate of the target critics
    batch_size: int = 256  # transitions per gradient step (consumers sample this many)
    init_alpha: float = 1.0  # initial entropy temperature α
    auto_alpha: bool = True  # tune α towards target_entropy; False keeps α = init_alpha
    target_entropy: float | None = None  # None → −act_dim
    # subtract α·log π(a'|s') in the TD target (the paper's Eq. 6; False: deterministic backup)
    backup_entropy: bool = True
    log_std_min: float = LOG_STD_MIN  # lower clamp of the actor's pre-tanh log-std
    log_std_max: float = LOG_STD_MAX  # upper clamp of the actor's pre-tanh log-std

    def __post_init__(self) -> None:
        require_all_positive(self, "actor_hidden")
        require_all_positive(self, "critic_hidden")
        require_positive(
            self, "num_critics", "lr_actor", "lr_critic", "lr_alpha", "batch_size", "init_alpha"
        )
        require_fraction(self, "gamma", high_open=False)
        require_fraction(self, "tau", high_open=False)
        if not self.log_std_min < self.log_std_max:
            raise ParamError("log_std_min", f"must be < log_std_max={self.log_std_max}")
