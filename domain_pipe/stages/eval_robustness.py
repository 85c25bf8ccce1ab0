"""Stage ``eval-robustness``: one cell of Fig. 8, a trained policy evaluated in a perturbed env.

Inputs ``policy`` (a train-policy artifact) and ``dataset`` (its data: the per-dimension
observation std that scales the attacks). A cell scales gravity and friction
(``envs/physics.py``) and/or attacks the observations the policy sees (``probes/attacks.py``:
RA or AD with the box ±ε·std), then runs ``episodes`` deterministic episodes from reset seeds
that are the same for every cell of a seed, so cells differ only in the perturbation (at
ε = 0 and scales 1 every cell equals the clean score).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from domain_pipe.core.errors import UserError
from domain_pipe.data.checks import require_choice, require_nonnegative, require_positive
from domain_pipe.data.d4rl import read_d4rl
from domain_pipe.data.scores import normalized_score
from domain_pipe.probes.attack_config import ATTACKS
from domain_pipe.store.stage import RunContext, StageResult, StageSpec

RETURNS_FILE = "returns.json"


@dataclass(frozen=True)
class RobustnessCellParams:
    gravity: float = 1.0  # gravity × the env's own (paper: 0.5-5)
    friction: float = 1.0  # sliding friction of every geom × its own (paper: 0.5-1.5)
    attack: str = "none"  # none | ra (random δ) | ad (δ maximising the Jeffreys divergence)
    epsilon: float = 0.0  # the attack box's half-width, in per-dimension observation stds
    episodes: int = 10  # deterministic evaluation episodes
    ad_steps: int = 10  # AD's projected Adam steps per observation
    seed: int = 0  # seeds the episodes' resets and the attack's random δ

    def __post_init__(self) -> None:
        require_positive(self, "gravity", "friction", "episodes")
        require_nonnegative(self, "epsilon", "ad_steps", "seed")
        require_choice(self, "attack", ATTACKS)


def episode_seeds(seed: int, episodes: int) -> list[int]:
    """Reset seeds shared by every cell of ``seed`` (common random numbers across cells)."""
    sequence = np.random.SeedSequence([seed, 0xF1B8])
    return [int(s) for s in sequence.generate_state(episodes, dtype=np.uint32) >> 1]


def _sample_std(values: list[float]) -> float | None:
    """The std over episodes with ddof 1; None for one episode (it has no spread to show)."""
    return float(np.std(values, ddof=1)) if len(values) > 1 else None


def run(ctx: RunContext) -> StageResult:
    import torch

    from domain_pipe.agents.evaluation import evaluate_policy
    from domain_pipe.agents.model_based import ModelBasedAgent
    from domain_pipe.envs.make import make_env
    from domain_pipe.envs.physics import scale_physics
    from domain_pipe.probes.attacks import ObservationAttack

    params: RobustnessCellParams = ctx.params
    policy, dataset = ctx.inputs["policy"], ctx.inputs["dataset"]
    env_name = (policy.manifest.get("dataset") or {}).get("env")
    if env_name is None or env_name == "toy":
        raise UserError("robustness needs a policy trained on MuJoCo data (hopper, ...)")
    agent = ModelBasedAgent.load(policy.file("agent"), ctx.device)
    obs_std = read_d4rl(dataset.file("dataset")).observations.std(axis=0)
    generator = torch.Generator(device=ctx.device).manual_seed(params.seed)
    attack = ObservationAttack(
        params.attack, params.epsilon, obs_std, agent.actor, generator, params.ad_steps
    )
    env = scale_physics(make_env(env_name), params.gravity, params.friction)
    ctx.log(
        f"eval-robustness: {env_name} gravity×{params.gravity:g} friction×{params.friction:g} "
        f"attack {params.attack} ε={params.epsilon:g}, {params.episodes} episode(s)"
    )
    returns, lengths = evaluate_policy(
        agent, env, episode_seeds(params.seed, params.episodes), observe=attack
    )
    scores = [normalized_score(env_name, r) for r in returns]
    (ctx.out_dir / RETURNS_FILE).write_text(
        json.dumps({"returns": returns, "lengths": lengths, "scores": scores})
    )
    method = policy.manifest["params"]["method"]
    metrics = {
        "env": env_name,
        "return_mean": float(np.mean(returns)),
        "return_std": _sample_std(returns),
        "score_mean": float(np.mean(scores)),
        "score_std": _sample_std(scores),
        "episodes": len(returns),
        "policy_steps": method.get("total_steps"),  # the evaluated policy's training budget
        "policy_seed": policy.manifest["params"].get("seed"),
    }
    return StageResult(outputs={"returns": RETURNS_FILE}, metrics=metrics)


STAGE = StageSpec(
    name="eval-robustness",
    params_type=RobustnessCellParams,
    inputs=("policy", "dataset"),
    run=run,
    module=__name__,
)
