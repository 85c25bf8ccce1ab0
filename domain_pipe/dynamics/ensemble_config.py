"""The dynamics ensemble's hyper-parameters (``EnsembleConfig``), apart from the network
(``dynamics/ensemble.py``) so that planning a fit, which validates its params, imports no torch."""

from __future__ import annotations

from dataclasses import dataclass

from domain_pipe.data.checks import (
    ParamError,
    require_all_positive,
    require_choice,
    require_fraction,
    require_nonnegative,
    require_positive,
)

# the hidden activations ``GaussianEnsemble`` builds (sorted; "swish" is SiLU)
ACTIVATIONS = ("relu", "silu", "swish", "tanh")


@dataclass(frozen=True)
class EnsembleConfig:
    """Hyper-parameters of the dynamics ensemble and its training; defaults as in
    docs/design.md §4."""

    num_members: int = 7  # N Gaussian members trained together
    num_elites: int = 5  # M members with the lowest holdout MSE used for rollouts
    hidden: tuple[int, ...] = (200, 200, 200, 200)  # hidden layer widths of every member
    activation: str = "silu"  # hidden activation: "silu" (= Swish), "relu" or "tanh"
    # L2 coefficient per layer (len(hidden) + 1 values)
    weight_decay: tuple[float, ...] = (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4)
    lr: float = 1e-4  # Adam learning rate (paper; MBPO uses 1e-3)
    batch_size: int = 256  # transitions per member per gradient step
    max_holdout: int = 1000  # holdout size cap: min(holdout_fraction·N, max_holdout)
    holdout_fraction: float = 0.2  # fraction of transitions held out for early stopping / elites
    patience: int = 5  # stop after this many epochs in a row without any member improving
    improvement_threshold: float = 0.01  # relative holdout-MSE drop that counts as an improvement
    max_epochs: int | None = None  # hard epoch cap; None = train until early stopping
    logvar_bound_coef: float = 0.01  # coefficient of Σ max_logvar − Σ min_logvar in the loss
    init_max_logvar: float = 0.5  # initial value of the learnable upper log-variance bound
    init_min_logvar: float = -10.0  # initial value of the learnable lower log-variance bound
    # each member trains on its own bootstrap resample (MBPO); False: the full set
    bootstrap: bool = True

    def __post_init__(self) -> None:
        require_all_positive(self, "hidden")
        if len(self.weight_decay) != len(self.hidden) + 1:
            raise ParamError(
                "weight_decay",
                f"needs {len(self.hidden) + 1} values (one per layer), got {self.weight_decay}",
            )
        if any(w < 0 for w in self.weight_decay):
            raise ParamError("weight_decay", f"must be >= 0, got {list(self.weight_decay)}")
        require_positive(
            self, "num_members", "lr", "batch_size", "max_holdout", "patience", "max_epochs"
        )
        if not 0 < self.num_elites <= self.num_members:
            raise ParamError(
                "num_elites",
                f"must be in [1, num_members={self.num_members}], got {self.num_elites}",
            )
        require_choice(self, "activation", ACTIVATIONS)
        require_fraction(self, "holdout_fraction")
        require_nonnegative(self, "improvement_threshold", "logvar_bound_coef")
        if not self.init_min_logvar < self.init_max_logvar:
            raise ParamError("init_min_logvar", f"must be < init_max_logvar={self.init_max_logvar}")
