"""One SAC-based engine: online SAC for dataset generation; DOMAIN / COMBO / MOPO extend its
hooks."""

from domain_pipe.agents.evaluation import evaluate_policy, evaluation_seeds
from domain_pipe.agents.networks import EnsembleLinear, StackedMLP, TanhGaussianActor, TwinCritic
from domain_pipe.agents.online import (
    OnlineResult,
    OnlineSACConfig,
    online_sac_defaults,
    train_online,
)
from domain_pipe.agents.replay import ReplayBuffer
from domain_pipe.agents.sac import SAC, SACConfig

__all__ = [
    "EnsembleLinear",
    "OnlineResult",
    "OnlineSACConfig",
    "ReplayBuffer",
    "SAC",
    "SACConfig",
    "StackedMLP",
    "TanhGaussianActor",
    "TwinCritic",
    "evaluate_policy",
    "evaluation_seeds",
    "online_sac_defaults",
    "train_online",
]
