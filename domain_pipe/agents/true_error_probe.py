"""Does ℓ see the model's error on MuJoCo? (docs/design.md §6.4c, issue 22.)

At each rollout, ``TrueErrorProbe`` takes up to ``max_pairs`` of the new model transitions
(s, a, ŝ'), spread over the rollout's steps, and measures, against the simulator's true next
state s' (``envs/true_dynamics.py``):

- ``true_error_mean``: mean ‖ŝ' − s'‖₂;
- ``true_error_spearman``: Spearman(ℓ(s, a, ŝ'), ‖ŝ' − s'‖) over the pairs, and the same
  ``_in_support`` / ``_out_support``: a pair is in the data's support when its standardised
  (s, a) lies within the median nearest-neighbour distance of the offline pairs to one another;
- ``true_error_top_g`` / ``true_error_bottom_g``: the mean true error of the tenth of the pairs
  with the largest and the smallest g (the weight ω gives a state in the ``state`` reading);
- ``velocity_clip_share``: pairs whose observed velocity sits at the task's clip (left out of
  the rest: the simulator cannot know the true velocity there);
- ``support_share``: the share of the pairs in the data's support.

It draws from its own generator, seeded by the rollout's step, so the run's own random streams
and results are those of a run without it.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from domain_pipe.agents.diagnostics import spearman
from domain_pipe.core.errors import UserError
from domain_pipe.envs.registry import get_env_spec
from domain_pipe.envs.true_dynamics import VELOCITY_CLIP, SimulatorDynamics

Metrics = dict[str, Tensor]
NEIGHBOUR_SAMPLE = 20_000  # offline pairs the support test compares with
TAIL = 0.1  # the share of pairs with the largest (smallest) g in the top (bottom) means


class TrueErrorProbe:
    """The probe of one run: the simulator, and the offline pairs that define the support."""

    def __init__(self, env_name: str, offline: dict[str, Tensor], max_pairs: int = 1000) -> None:
        """Args: offline: the offline buffer's ``observations`` (N, o) and ``actions`` (N, a)."""
        self.sim = SimulatorDynamics(env_name)
        self.max_pairs = max_pairs
        pairs = torch.cat([offline["observations"], offline["actions"]], dim=-1).float().cpu()
        keep = torch.linspace(0, len(pairs) - 1, min(len(pairs), NEIGHBOUR_SAMPLE)).long()
        self.mean, self.std = pairs.mean(0), pairs.std(0).clamp_min(1e-6)
        self.reference = (pairs[keep] - self.mean) / self.std  # (K, o + a)
        self.radius = _median_neighbour_distance(self.reference)

    @staticmethod
    def applies(env_name: str | None, obs_dim: int) -> bool:
        """Whether ``env_name`` names a task with simulator dynamics (MuJoCo, not the toy)
        whose observations have ``obs_dim`` dimensions."""
        try:
            spec = get_env_spec(env_name) if env_name is not None else None
        except UserError:
            return False
        return spec is not None and spec.name in VELOCITY_CLIP and spec.obs_dim == obs_dim

    @torch.no_grad()
    def measure(self, agent, model_env, rows: dict[str, Tensor], step: int) -> Metrics:
        """The metrics of the module docstring over the rollout's ``rows`` (model transitions:
        observations, actions, next_observations, each (n, ·)); {} without a discriminator."""
        if agent.discriminator is None or len(rows["observations"]) == 0:
            return {}
        n = len(rows["observations"])
        index = torch.linspace(0, n - 1, min(n, self.max_pairs)).long().to(rows["actions"].device)
        obs, act = rows["observations"][index], rows["actions"][index]
        model_next = rows["next_observations"][index]
        true_next = self.sim.next_states(obs.cpu().numpy(), act.cpu().numpy())
        error = np.linalg.norm(model_next.cpu().numpy() - true_next, axis=-1)  # (n,)
        log_ratio = agent.discriminator.log_ratio(obs, act, model_next).float().cpu().numpy()
        generator = torch.Generator(device=obs.device).manual_seed(step)
        noise = model_env.next_state_noise(len(obs), agent.config.kl_samples, generator)
        g = agent.model_error_g(obs, act, model_env, noise).float().cpu().numpy()  # (n,)
        clipped = self.sim.velocity_clipped(obs.cpu().numpy())
        inside = self._in_support(obs, act)
        keep = ~clipped
        metrics = {
            "true_error_mean": float(error[keep].mean()) if keep.any() else float("nan"),
            "true_error_spearman": spearman(log_ratio[keep], error[keep]),
            "true_error_spearman_in_support": spearman(
                log_ratio[keep & inside], error[keep & inside]
            ),
            "true_error_spearman_out_support": spearman(
                log_ratio[keep & ~inside], error[keep & ~inside]
            ),
            **_tails(g[keep], error[keep]),
            "velocity_clip_share": float(clipped.mean()),
            "support_share": float(inside.mean()),
        }
        return {name: torch.tensor(value) for name, value in metrics.items()}

    def _in_support(self, obs: Tensor, act: Tensor) -> np.ndarray:
        pairs = (torch.cat([obs, act], dim=-1).float().cpu() - self.mean) / self.std
        nearest = torch.cdist(pairs, self.reference).min(dim=1).values  # (n,)
        return (nearest <= self.radius).numpy()


def _median_neighbour_distance(points: Tensor, sample: int = 500) -> float:
    """The median distance from (up to) ``sample`` of the points to their nearest other point."""
    chosen = torch.linspace(0, len(points) - 1, min(len(points), sample)).long()
    distances = torch.cdist(points[chosen], points)  # (m, K)
    distances[torch.arange(len(chosen)), chosen] = float("inf")  # not to itself
    return float(distances.min(dim=1).values.median())


def _tails(g: np.ndarray, error: np.ndarray) -> dict[str, float]:
    """Mean true error of the ``TAIL`` share of pairs with the largest and the smallest g."""
    if len(g) == 0:
        return {"true_error_top_g": float("nan"), "true_error_bottom_g": float("nan")}
    order = np.argsort(g, kind="stable")
    count = max(1, int(round(TAIL * len(g))))
    return {
        "true_error_top_g": float(error[order[-count:]].mean()),
        "true_error_bottom_g": float(error[order[:count]].mean()),
    }
