"""Stage ``make-dataset-mujoco``: D4RL-style MuJoCo datasets from an online SAC run.

``medium`` / ``expert`` roll the online SAC run's medium /
final snapshot with *sampled* actions; ``medium-replay`` is the run's replay buffer up to the
medium snapshot; ``medium-expert`` is medium followed by expert (docs/design.md §2.4).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from domain_pipe.core.errors import UserError
from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.checks import require_choice, require_nonnegative, require_positive
from domain_pipe.data.d4rl import read_d4rl
from domain_pipe.envs.registry import MUJOCO_ENVS, get_env_spec
from domain_pipe.stages.dataset_output import publish_dataset
from domain_pipe.stages.summaries import dataset_summary
from domain_pipe.store.stage import RunContext, StageResult, StageSpec
from domain_pipe.store.store import ArtifactRef

if TYPE_CHECKING:  # torch: imported where a rollout runs
    from domain_pipe.agents.networks import TanhGaussianActor

POLICY_LEVELS = ("medium", "medium-replay", "expert", "medium-expert")


@dataclass(frozen=True)
class MakeMujocoDatasetParams:
    env: str = "hopper"  # hopper | halfcheetah | walker2d (must match the SAC run)
    level: str = "medium"  # medium | medium-replay | expert | medium-expert
    transitions: int = 1_000_000  # rollout size per policy (medium-expert holds twice this)
    seed: int = 0  # seeds resets and action noise of the rollouts

    def __post_init__(self) -> None:
        require_choice(self, "env", MUJOCO_ENVS)
        require_choice(self, "level", POLICY_LEVELS)
        require_positive(self, "transitions")
        require_nonnegative(self, "seed")


def _load_actor(sac: ArtifactRef, step: int, obs_dim: int, act_dim: int) -> TanhGaussianActor:
    import torch

    from domain_pipe.agents.networks import TanhGaussianActor

    state = torch.load(sac.path / f"actor_{step}.pt", weights_only=True)
    hidden = tuple(sac.manifest["params"]["online"]["sac"]["actor_hidden"])
    actor = TanhGaussianActor(obs_dim, act_dim, hidden)
    actor.load_state_dict(state)
    return actor.eval()


def _rollout(ctx: RunContext, actor: TanhGaussianActor, part: str, seed: int) -> TransitionBatch:
    import torch

    from domain_pipe.data.collect import collect_transitions
    from domain_pipe.envs.make import make_env

    params: MakeMujocoDatasetParams = ctx.params
    generator = torch.Generator().manual_seed(seed)

    @torch.no_grad()
    def policy(obs: np.ndarray) -> np.ndarray:
        action, _ = actor(torch.as_tensor(obs, dtype=torch.float32), generator=generator)
        return action.numpy()

    env = make_env(params.env)
    return collect_transitions(
        env,
        policy,
        params.transitions,
        np.random.default_rng(seed),
        source=f"generated:{params.env}-{part}",
        progress=lambda t: ctx.progress(f"collect-{part}", t, params.transitions),
    )


def behaviour_of(sac: ArtifactRef, level: str) -> dict:
    """Where a level's data came from: the SAC run (its key, steps, cap, target and the expert
    level it reached) and the snapshot step of each policy the level rolls or replays."""
    summary = json.loads(sac.file("snapshots").read_text())
    metrics = sac.manifest.get("metrics") or {}
    steps = {"medium": summary["medium_step"], "expert": summary["expert_step"]}
    return {
        "sac": sac.key,
        **{
            name: metrics.get(name)
            for name in (
                "sac_steps",
                "step_cap",
                "target_score",
                "target_level",
                "target_reached",
                "expert_eval_return",
                "expert_eval_score",
                "medium_eval_score",
            )
        },
        "snapshot_steps": {part: steps[part] for part in level.split("-") if part in steps},
    }


def _policy_dataset(ctx: RunContext) -> TransitionBatch:
    from domain_pipe.data.collect import concatenate

    params: MakeMujocoDatasetParams = ctx.params
    sac = ctx.inputs["sac"]
    if sac.manifest["params"]["env"] != params.env:
        raise UserError(
            f"SAC run is for {sac.manifest['params']['env']}, dataset asks {params.env}"
        )
    online = sac.manifest["params"]["online"]
    if "expert" in params.level and online.get("target_level") == "medium":
        raise UserError(
            f"{params.env}-{params.level}: the SAC run {sac.key} stopped at D4RL's medium level "
            "(the cpu profile's online.target_level=medium), so it has no expert policy; build "
            f"expert data with --set sac-{params.env}.online.target_level=null (and a "
            "target_score) or under --profile paper"
        )
    summary = json.loads(sac.file("snapshots").read_text())
    medium, expert = summary["medium_step"], summary["expert_step"]
    if params.level == "medium-replay":
        replay = read_d4rl(sac.file("replay"))
        return _head(replay, summary["replay_counts"][str(medium)], f"{params.env}-medium-replay")
    spec = get_env_spec(params.env)
    dims = spec.obs_dim, spec.act_dim
    # Each part has its own seed, so medium-expert = the medium and expert datasets, in order.
    parts = {"medium": medium, "expert": expert}
    batches = {
        part: _rollout(ctx, _load_actor(sac, step, *dims), part, params.seed * 1000 + i)
        for i, (part, step) in enumerate(parts.items())
        if part in params.level.split("-")
    }
    if params.level == "medium-expert":
        return concatenate(
            batches["medium"], batches["expert"], f"generated:{params.env}-medium-expert"
        )
    return batches[params.level]


def _head(batch: TransitionBatch, count: int, name: str) -> TransitionBatch:
    """The first ``count`` transitions of a dataset read from disk."""
    starts = batch.episode_starts[batch.episode_starts < count]
    return TransitionBatch(
        batch.observations[:count],
        batch.actions[:count],
        batch.rewards[:count],
        batch.next_observations[:count],
        batch.terminals[:count],
        batch.timeouts[:count],
        starts,
        source=f"generated:{name}",
    )


def run_policy(ctx: RunContext) -> StageResult:
    params: MakeMujocoDatasetParams = ctx.params
    behaviour = behaviour_of(ctx.inputs["sac"], params.level)
    return publish_dataset(ctx, _policy_dataset(ctx), params.env, params.level, behaviour=behaviour)


STAGE = StageSpec(
    name="make-dataset-mujoco",
    params_type=MakeMujocoDatasetParams,
    inputs=("sac",),
    run=run_policy,
    module=__name__,
    main_params=("env", "level", "transitions", "seed"),
    summarise=dataset_summary,
)
