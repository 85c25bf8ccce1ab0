"""The behaviour-cloning reference's config (``agents/bc.py`` runs it), apart from its
implementation so that the stage and the CLI read it without importing torch."""

from __future__ import annotations

from dataclasses import dataclass

from domain_pipe.data.checks import require_all_positive, require_positive


@dataclass(frozen=True)
class BCConfig:
    """Network, optimiser and schedule of one behaviour-cloning run (seed and device are
    arguments of the run). The schedule fields carry ModelBasedConfig's names and defaults, so
    a profile's and ``--set method.*`` values read the same for both stages."""

    hidden: tuple[int, ...] = (256, 256)  # hidden widths of the policy MLP (ReLU; SAC's actor's)
    lr: float = 1e-3  # Adam learning rate of the MSE regression
    batch_size: int = 256  # dataset rows per gradient step, drawn uniformly with replacement
    total_steps: int = 1_000_000  # gradient steps (train-policy's budget)
    eval_every: int = 1000  # gradient steps between evaluations (one epoch)
    eval_episodes: int = 10  # deterministic episodes per evaluation
    score_last_evals: int = 5  # final score = mean normalised score of the last evaluations

    def __post_init__(self) -> None:
        require_all_positive(self, "hidden")
        require_positive(
            self,
            "lr",
            "batch_size",
            "total_steps",
            "eval_every",
            "eval_episodes",
            "score_last_evals",
        )
