"""The learned dynamics (docs/design.md §4): Gaussian ensemble, its fit, termination functions,
model rollouts."""

from domain_pipe.dynamics.ensemble import (
    EnsembleConfig,
    GaussianEnsemble,
    make_targets,
    soft_bound_logvar,
)
from domain_pipe.dynamics.model_env import ModelEnv, uniform_random_policy
from domain_pipe.dynamics.termination import termination_fn
from domain_pipe.dynamics.train import (
    EnsembleTrainer,
    FitResult,
    fit_ensemble,
    load_model,
    save_model,
    select_elites,
)

__all__ = [
    "EnsembleConfig",
    "EnsembleTrainer",
    "FitResult",
    "GaussianEnsemble",
    "ModelEnv",
    "fit_ensemble",
    "load_model",
    "make_targets",
    "save_model",
    "select_elites",
    "soft_bound_logvar",
    "termination_fn",
    "uniform_random_policy",
]
