"""Does ℓ see the model's error on MuJoCo? (docs/design.md §6.4c, issues 22 and 43.)

At each rollout, ``TrueErrorProbe`` takes up to ``max_pairs`` of the new model transitions
(s, a, ŝ'), spread over the rollout's steps, and measures, against the simulator's true next
state s' (``envs/true_dynamics.py``):

- ``true_error_mean``: mean ‖ŝ' − s'‖₂; ``true_error_q10`` / ``_q50`` / ``_q90``: its 10 / 50 /
  90 % quantiles over the pairs (whether there is a spread for ℓ or g to rank at all);
- ``true_error_spearman``: Spearman(ℓ(s, a, ŝ'), ‖ŝ' − s'‖) over the pairs, and the same
  ``_in_support`` / ``_out_support``: a pair is in the data's support when its standardised
  (s, a) lies within the median nearest-neighbour distance of the offline pairs to one another;
- ``true_error_spearman_g``: Spearman(g(s, a), ‖ŝ' − s'‖), g being the weight ω gives a state in
  the ``state`` reading (ties at the clip's floor share their average rank);
- ``true_error_spearman_by_h`` / ``true_error_spearman_g_by_h`` / ``true_error_mean_by_h``: the
  same per rollout step h = 1..H (lists of H; nan where a step has fewer than 2 pairs), so that
  an error that grows with h does not pass for a ranking;
- ``true_error_top_g`` / ``true_error_bottom_g``: the mean true error of the tenth of the pairs
  with the largest and the smallest g. Ties are split evenly: a group of equal g that straddles
  the cut enters with the share of its pairs that fit, at the group's mean error (the mean over
  every order of the tied pairs), so the numbers depend on no row order (before issue 43 a
  stable sort took the earliest horizon's floor pairs);
- ``probe_g_floor_share``: the pairs' share of g at the clip's floor (the ties above);
- ``velocity_clip_share``: pairs whose observed velocity sits at the task's clip (left out of
  the rest: the simulator cannot know the true velocity there); ``probe_pairs``: the pairs kept,
  ``probe_pairs_by_h``: per rollout step (rollouts that terminate early leave few at large h);
- ``support_share``: the share of the pairs in the data's support;
- ``probe_rollout_step``: the gradient step the measured rollout was made at, and
  ``probe_disc_step``: the Adam steps the measured discriminators had taken (``adam_steps``; 0:
  untrained, one step per gradient step of the run). The
  trainer logs a rollout's probe in the next evaluation record, so the record at step k holds the
  rollout of step k − ``rollout_every`` (the first record: an untrained discriminator's).

It draws from its own generator, seeded by the rollout's step, so the run's own random streams
and results are those of a run without it.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from domain_pipe.agents.diagnostics import floor_share, spearman
from domain_pipe.core.errors import UserError
from domain_pipe.envs.registry import get_env_spec
from domain_pipe.envs.true_dynamics import VELOCITY_CLIP, SimulatorDynamics

Metrics = dict[str, Tensor]
NEIGHBOUR_SAMPLE = 20_000  # offline pairs the support test compares with
TAIL = 0.1  # the share of pairs with the largest (smallest) g in the top (bottom) means
QUANTILES = (0.1, 0.5, 0.9)  # of the true error: true_error_q10, _q50, _q90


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
        observations, actions, next_observations, each (n, ·); ``horizon`` (n,) the rollout step
        h in 1..H of each row, all 1 where absent), made at gradient step ``step``; {} without a
        discriminator. The per-h lists have ``agent.config.rollout_length`` entries."""
        if agent.discriminator is None or len(rows["observations"]) == 0:
            return {}
        n = len(rows["observations"])
        index = torch.linspace(0, n - 1, min(n, self.max_pairs)).long().to(rows["actions"].device)
        obs, act = rows["observations"][index], rows["actions"][index]
        model_next = rows["next_observations"][index]
        horizon = (
            rows["horizon"][index].cpu().numpy()
            if "horizon" in rows
            else np.ones(len(index), dtype=np.int64)
        )  # (n,)
        true_next = self.sim.next_states(obs.cpu().numpy(), act.cpu().numpy())
        error = np.linalg.norm(model_next.cpu().numpy() - true_next, axis=-1)  # (n,)
        log_ratio = agent.discriminator.log_ratio(obs, act, model_next).float().cpu().numpy()
        generator = torch.Generator(device=obs.device).manual_seed(step)
        noise = model_env.next_state_noise(len(obs), agent.config.kl_samples, generator)
        g_tensor = agent.model_error_g(obs, act, model_env, noise)  # (n,)
        g = g_tensor.float().cpu().numpy()
        clipped = self.sim.velocity_clipped(obs.cpu().numpy())
        inside = self._in_support(obs, act)
        keep = ~clipped
        horizons = agent.config.rollout_length
        metrics = {
            "true_error_mean": float(error[keep].mean()) if keep.any() else float("nan"),
            **error_quantiles(error[keep]),
            "true_error_spearman": spearman(log_ratio[keep], error[keep]),
            "true_error_spearman_in_support": spearman(
                log_ratio[keep & inside], error[keep & inside]
            ),
            "true_error_spearman_out_support": spearman(
                log_ratio[keep & ~inside], error[keep & ~inside]
            ),
            "true_error_spearman_g": spearman(g[keep], error[keep]),
            **by_horizon(log_ratio[keep], g[keep], error[keep], horizon[keep], horizons),
            **tail_means(g[keep], error[keep]),
            "probe_g_floor_share": floor_share(g_tensor.cpu()[torch.as_tensor(keep)]),
            "velocity_clip_share": float(clipped.mean()),
            "support_share": float(inside.mean()),
        }
        values = {name: torch.tensor(value) for name, value in metrics.items()}
        counts = {
            "probe_pairs": int(keep.sum()),
            "probe_pairs_by_h": [
                int((keep & (horizon == h)).sum()) for h in range(1, horizons + 1)
            ],
            "probe_rollout_step": int(step),
            "probe_disc_step": adam_steps(agent.discriminator),
        }
        return {**values, **{name: torch.tensor(value) for name, value in counts.items()}}

    def _in_support(self, obs: Tensor, act: Tensor) -> np.ndarray:
        pairs = (torch.cat([obs, act], dim=-1).float().cpu() - self.mean) / self.std
        nearest = torch.cdist(pairs, self.reference).min(dim=1).values  # (n,)
        return (nearest <= self.radius).numpy()


def adam_steps(discriminator) -> int:
    """The optimiser steps ``discriminator`` has taken: the largest ``step`` in its Adam's state
    (0 before the first; restored with a checkpoint); 0 for one without an ``optimizer``.

    Read here rather than counted by the engine, so that the engine's code (and every key whose
    chain holds it, the MuJoCo data's included) stays as it was."""
    optimizer = getattr(discriminator, "optimizer", None)
    states = optimizer.state.values() if optimizer is not None else ()
    steps = (state.get("step") for state in states)
    return max((int(step) for step in steps if step is not None), default=0)


def _median_neighbour_distance(points: Tensor, sample: int = 500) -> float:
    """The median distance from (up to) ``sample`` of the points to their nearest other point."""
    chosen = torch.linspace(0, len(points) - 1, min(len(points), sample)).long()
    distances = torch.cdist(points[chosen], points)  # (m, K)
    distances[torch.arange(len(chosen)), chosen] = float("inf")  # not to itself
    return float(distances.min(dim=1).values.median())


def _mean(values: np.ndarray) -> float:
    """The mean as a float; nan for no values."""
    return float(values.mean()) if values.size else float("nan")


def error_quantiles(error: np.ndarray) -> dict[str, float]:
    """``true_error_q10`` / ``_q50`` / ``_q90`` of ``error`` (n,) (numpy's linear
    interpolation); nan for no pairs."""
    names = [f"true_error_q{round(100 * q)}" for q in QUANTILES]
    if len(error) == 0:
        return dict.fromkeys(names, float("nan"))
    return dict(zip(names, (float(v) for v in np.quantile(error, QUANTILES))))


def by_horizon(
    log_ratio: np.ndarray, g: np.ndarray, error: np.ndarray, horizon: np.ndarray, horizons: int
) -> dict[str, list[float]]:
    """Per rollout step h = 1..``horizons``: Spearman of ℓ and of g with the true error, and the
    true error's mean, over the pairs of that step (nan where it has < 2 pairs, or none).

    Args: log_ratio, g, error, horizon (n,) (h of each pair). Returns: three lists of
    ``horizons``: ``true_error_spearman_by_h``, ``true_error_spearman_g_by_h``,
    ``true_error_mean_by_h``.
    """
    at = [horizon == h for h in range(1, horizons + 1)]
    return {
        "true_error_spearman_by_h": [spearman(log_ratio[m], error[m]) for m in at],
        "true_error_spearman_g_by_h": [spearman(g[m], error[m]) for m in at],
        "true_error_mean_by_h": [_mean(error[m]) for m in at],
    }


def tail_means(g: np.ndarray, error: np.ndarray, share: float = TAIL) -> dict[str, float]:
    """Mean true error of the ``share`` of pairs with the largest and the smallest g.

    The tail holds c = max(1, round(share·n)) pairs. Pairs of equal g are one group; a group that
    straddles the cut enters with the share of its pairs that fit (k of its m pairs: k/m of its
    error sum), which is the mean over every order of the tied pairs. The sums run over the pairs
    sorted by (g, error), so the result does not depend on the rows' order, to the bit.

    Args: g (n,), error (n,). Returns: ``true_error_top_g``, ``true_error_bottom_g`` (nan for n=0).
    """
    g, error = np.asarray(g, np.float64).reshape(-1), np.asarray(error, np.float64).reshape(-1)
    if len(g) == 0:
        return {"true_error_top_g": float("nan"), "true_error_bottom_g": float("nan")}
    count = max(1, int(round(share * len(g))))
    order = np.lexsort((error, g))  # by g, ties by error: one order for every row order
    _, starts, sizes = np.unique(g[order], return_index=True, return_counts=True)
    sums = np.add.reduceat(error[order], starts)  # (U,) each group's error sum, g ascending

    def tail(sums: np.ndarray, sizes: np.ndarray) -> float:
        before = np.cumsum(sizes) - sizes  # pairs in the groups ahead of each group
        taken = np.clip(count - before, 0, sizes)  # of each group's pairs, those in the tail
        return float((sums * taken / sizes).sum() / count)

    return {
        "true_error_top_g": tail(sums[::-1], sizes[::-1]),
        "true_error_bottom_g": tail(sums, sizes),
    }
