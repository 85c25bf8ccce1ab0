"""Peer check (``peer_check.py``): what both sides agree on. Kit's commit and mirror, the two
algorithms and datasets, Kit's suggested H and weight per dataset (``KIT_SUGGESTED``, given to
both sides under ``--settings kit``), ``KitSettings`` (Kit's run script's defaults) and the
one-line ``CheckError``."""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

KIT_URL = "https://github.com/yihaosun1124/OfflineRL-Kit"
KIT_COMMIT = "e3ce697"  # the commit our published COMBO settings cite
KIT_MIRROR = Path("/work/.mirror/yihaosun1124+OfflineRL-Kit/repo")
KIT_CACHE = Path(tempfile.gettempdir()) / f"offlinerl-kit-{KIT_COMMIT}"
ALGOS = ("combo", "mopo")
DATASETS = ("hopper-medium-replay", "halfcheetah-medium-replay")
# Kit's "suggested hypers" (run_combo.py:28-36, run_mopo.py:26-36): (rollout length H, weight:
# COMBO's cql_weight β or MOPO's penalty_coef c), given to both sides
KIT_SUGGESTED = {
    ("combo", "hopper-medium-replay"): (5, 0.5),
    ("combo", "halfcheetah-medium-replay"): (5, 0.5),
    ("mopo", "hopper-medium-replay"): (5, 2.5),
    ("mopo", "halfcheetah-medium-replay"): (5, 0.5),
}
OUR_WEIGHT = {"combo": "cql_lambda", "mopo": "mopo_penalty"}  # our field for the weight
KIT_WEIGHT = {"combo": "cql_weight", "mopo": "penalty_coef"}  # Kit's field for it
# kit: Kit's suggested H and weight given to both sides (issue 33); evidence: ours exactly as
# the evidence ran it, its H, weight and rollout batch given to Kit (issue 44, design §5.3)
SETTINGS = ("kit", "evidence")
KIT_ROLLOUT_BATCH = 50_000  # run_combo.py's and run_mopo.py's
KIT_OUTPUTS = {  # run_combo.py's output_config without "tb" (nothing to write it with)
    "consoleout_backup": "stdout",
    "policy_training_progress": "csv",
    "dynamics_training_progress": "csv",
}
KIT_SCORE = "eval/normalized_episode_reward"  # Kit's CSV column: D4RL score (x100)

Curve = list[tuple[int, float]]  # (gradient step, normalised score)


class CheckError(Exception):
    """A one-line error; ``code`` 2 for usage or input errors, 1 for a failed stage."""

    def __init__(self, message: str, code: int = 2) -> None:
        super().__init__(message)
        self.code = code


# ------------------------------------------------------------------------------ Kit's settings
@dataclass(frozen=True)
class KitSettings:
    """Kit's COMBO or MOPO as run_example/run_combo.py / run_mopo.py build it: their argparse
    defaults (run_combo.py:42-82, run_mopo.py:40-76) with the suggested hypers for the dataset
    (``KIT_SUGGESTED``); the schedule (epoch, step_per_epoch, eval_episodes) is mapped from
    ours. Fields that one algorithm does not read are ignored by it."""

    algo: str  # combo | mopo
    dataset: str  # ENV-medium-replay
    epoch: int
    step_per_epoch: int
    eval_episodes: int
    lr_schedule: str = "cosine"  # cosine: CosineAnnealingLR(actor_optim, epoch), as Kit runs it
    dynamics_max_epochs: int | None = None  # None: Kit's early stopping only
    rollout_batch_size: int = 50_000
    rollout_freq: int = 1000
    rollout_length: int = 5  # KIT_SUGGESTED
    cql_weight: float = 0.5  # COMBO's β, KIT_SUGGESTED
    penalty_coef: float = 2.5  # MOPO's c, KIT_SUGGESTED
    actor_lr: float = 1e-4
    critic_lr: float = 3e-4
    hidden_dims: tuple[int, ...] = (256, 256, 256)  # COMBO's; MOPO's run_mopo.py: 256, 256
    gamma: float = 0.99
    tau: float = 0.005
    auto_alpha: bool = True  # target entropy −act_dim, log α from 0 (α = 1)
    alpha_lr: float = 1e-4
    temperature: float = 1.0
    max_q_backup: bool = False
    deterministic_backup: bool = True
    with_lagrange: bool = False
    lagrange_threshold: float = 10.0
    cql_alpha_lr: float = 3e-4
    num_repeat_actions: int = 10
    uniform_rollout: bool = False
    rho_s: str = "mix"
    dynamics_lr: float = 1e-3
    dynamics_hidden_dims: tuple[int, ...] = (200, 200, 200, 200)
    dynamics_weight_decay: tuple[float, ...] = (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4)
    n_ensemble: int = 7
    n_elites: int = 5
    model_retain_epochs: int = 5
    real_ratio: float = 0.5  # COMBO's; MOPO's run_mopo.py: 0.05
    batch_size: int = 256
    max_epochs_since_update: int = 5  # dynamics.train(..., max_epochs_since_update=5)

    @property
    def steps(self) -> int:
        return self.epoch * self.step_per_epoch

    @property
    def env(self) -> str:
        return self.dataset.split("-")[0]

    @property
    def task(self) -> str:
        """Kit's task name (it picks its termination function by it)."""
        return f"{self.dataset}-v2"


def check_name(algo: str, dataset: str, settings: str = "kit") -> str:
    """The check's name in a bundle and in the report: ALGO-DATASET at Kit's suggested
    settings, ALGO-DATASET-evidence at the evidence's."""
    return f"{algo}-{dataset}" + ("" if settings == "kit" else f"-{settings}")


def kit_defaults(algo: str, dataset: str) -> dict:
    """The KitSettings fields that differ by algorithm and dataset."""
    horizon, weight = KIT_SUGGESTED[(algo, dataset)]
    if algo == "mopo":  # run_mopo.py:45, 64-65
        return {"rollout_length": horizon, "penalty_coef": weight, "hidden_dims": (256, 256),
                "real_ratio": 0.05}  # fmt: skip
    return {"rollout_length": horizon, "cql_weight": weight}
