"""Rollouts in the learned model (docs/design.md §4.3, §5.2 step 1): one random elite per row,
true termination.

Everything is batched on the model's device, with no loop over members or rows. ``step`` (and so
``rollout``) draws an elite per row, groups the rows by elite into one (K, ≈N/K, ·) batch and runs
each row through its own elite only (one forward, K = number of elites); ``next_states``
(DOMAIN's m samples) runs all K elites once on the N rows and gathers, per sample and row, a
random elite's Gaussian, from draws made beforehand (``next_state_noise``).
Random draws use an explicit ``torch.Generator``; draws are made on the generator's device and
moved to the model's, so a CPU generator also drives a CUDA model (a CUDA generator avoids the
copy).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor, nn

from domain_pipe.envs.registry import get_env_spec

Policy = Callable[[Tensor], Tensor]  # obs (N, o) -> action (N, a)


def uniform_random_policy(act_dim: int, generator: torch.Generator) -> Policy:
    """A policy drawing actions U(−1, 1)^act_dim from ``generator`` (benchmarks, tests)."""

    def policy(obs: Tensor) -> Tensor:
        draw = torch.rand(obs.shape[0], act_dim, generator=generator, device=generator.device)
        return (2.0 * draw - 1.0).to(obs.device)  # (N, a)

    return policy


def _module_device(module: nn.Module) -> torch.device:
    """Device of a module's first buffer or parameter (CPU if it has neither)."""
    for tensor in (*module.buffers(), *module.parameters()):
        return tensor.device
    return torch.device("cpu")


class ModelEnv:
    """The learned MDP: s', r ~ N(μ_k(s, a), σ_k(s, a)) with k a uniformly random elite per row.

    Args:
        model: a ``GaussianEnsemble`` (or any module with ``forward(obs, act, members)`` returning
            mean, logvar of shape (K, N, obs_dim + 1) and an ``obs_dim`` attribute).
        elites: member indices to sample from.
        env_name: selects the true termination function (``EnvSpec.termination``).
    """

    def __init__(self, model: nn.Module, elites: Sequence[int], env_name: str) -> None:
        self.model = model
        self.device = _module_device(model)
        self.elites = torch.as_tensor(list(elites), dtype=torch.long, device=self.device)  # (K,)
        self.env_name = env_name
        self.terminated = get_env_spec(env_name).termination

    def _randint(self, high: int, shape: tuple[int, ...], generator: torch.Generator) -> Tensor:
        return torch.randint(high, shape, generator=generator, device=generator.device).to(
            self.device
        )

    def _randn(self, shape: tuple[int, ...], generator: torch.Generator) -> Tensor:
        return torch.randn(shape, generator=generator, device=generator.device).to(self.device)

    def next_state_noise(
        self, num_pairs: int, num_samples: int, generator: torch.Generator
    ) -> dict[str, Tensor]:
        """The draws of ``next_states``: ``elite_choice`` (m, N) long, an elite slot per sample
        and pair, then ``normal`` (m, N, o + 1) standard normal, in that order."""
        choice = self._randint(len(self.elites), (num_samples, num_pairs), generator)  # (m, N)
        out_dim = self.model.obs_dim + 1
        return {
            "elite_choice": choice,
            "normal": self._randn((num_samples, num_pairs, out_dim), generator),
        }

    @torch.no_grad()
    def next_states(self, obs: Tensor, act: Tensor, noise: dict[str, Tensor]) -> Tensor:
        """m next states per pair from given draws (``next_state_noise``), each from its sample's
        elite (all elites run once on the N pairs, then gathered); draws nothing itself.

        Args: obs (N, o), act (N, a). Returns: (m, N, o).
        """
        mean, logvar = self.model(obs, act, members=self.elites)  # (K, N, o + 1) each
        choice = noise["elite_choice"]  # (m, N)
        num_pairs, width = obs.shape[0], mean.shape[-1]
        rows = torch.arange(num_pairs, device=self.device)  # (N,)
        flat = (choice * num_pairs + rows).flatten()  # (m·N,) rows of the (K·N, o + 1) outputs
        std = torch.exp(0.5 * logvar)  # (K, N, o + 1): on K elites, not on m ≥ K samples
        # contiguous row gathers (index_select), not advanced indexing over two dims; the
        # reward column is dropped before the arithmetic (the same values, elementwise)
        mean, std = (
            x.reshape(-1, width).index_select(0, flat).view(*choice.shape, width)[..., :-1]
            for x in (mean, std)
        )  # (m, N, o) each
        return obs + (mean + std * noise["normal"][..., :-1])  # (m, N, o)

    def _own_elite_forward(self, obs: Tensor, act: Tensor, choice: Tensor) -> tuple[Tensor, Tensor]:
        """Each row through its own elite only, in one forward over a (K, cap, ·) grouped batch.

        Rows are sorted by elite and padded to the largest group (cap ≈ N/K), so a step costs about
        one member's forward on N rows instead of K members' (``benchmarks/bench_dynamics.py``,
        its "model step" part, measures it against gathering from every elite).

        Args: obs (N, o), act (N, a), choice (N,) elite slot per row.
        Returns: mean, logvar (N, o + 1).
        """
        k, n = len(self.elites), obs.shape[0]
        counts = torch.bincount(choice, minlength=k)  # (K,)
        cap = int(counts.max())  # the one host sync of a step
        order = torch.argsort(choice, stable=True)  # (N,) rows grouped by elite
        group = choice[order]  # (N,)
        slot = (
            torch.arange(n, device=self.device) - (torch.cumsum(counts, 0) - counts)[group]
        )  # (N,)
        rows = torch.zeros(k, cap, dtype=torch.long, device=self.device)  # padding repeats row 0
        rows[group, slot] = order
        mean, logvar = self.model(obs[rows], act[rows], members=self.elites)  # (K, cap, o + 1) each
        out_mean, out_logvar = (
            mean.new_empty(n, mean.shape[-1]),
            logvar.new_empty(n, logvar.shape[-1]),
        )
        out_mean[order], out_logvar[order] = mean[group, slot], logvar[group, slot]
        return out_mean, out_logvar

    @torch.no_grad()
    def step(
        self, obs: Tensor, act: Tensor, generator: torch.Generator
    ) -> tuple[Tensor, Tensor, Tensor]:
        """One model step; each row from one uniformly random elite (only that elite is evaluated).

        Args: obs (N, o), act (N, a) on the model's device; generator for the elite choice and
        noise.

        Returns: next_obs (N, o), reward (N,), done (N,) bool (the true termination of next_obs).
        """
        choice = self._randint(len(self.elites), (obs.shape[0],), generator)  # (N,)
        mean, logvar = self._own_elite_forward(obs, act, choice)  # (N, o + 1) each
        sample = mean + torch.exp(0.5 * logvar) * self._randn(
            tuple(mean.shape), generator
        )  # (N, o + 1)
        next_obs = obs + sample[:, :-1]  # (N, o)
        return next_obs, sample[:, -1], self.terminated(next_obs)

    def sample_next_states(
        self, obs: Tensor, act: Tensor, m: int, generator: torch.Generator
    ) -> Tensor:
        """m next-state samples per row (DOMAIN's KL estimate), a fresh random elite per row and
        sample: ``next_states`` on draws of ``next_state_noise``.

        Args: obs (N, o), act (N, a); m samples; generator. Returns: (m, N, o).
        """
        return self.next_states(obs, act, self.next_state_noise(obs.shape[0], m, generator))

    @torch.no_grad()
    def rollout(
        self, policy: Policy, start_obs: Tensor, horizon: int, generator: torch.Generator
    ) -> dict[str, Tensor]:
        """H-step rollouts from N start states with fixed shapes and an alive mask.

        Args:
            policy: obs (N, o) -> action (N, a), e.g. ``lambda o: sac.actor(o, gen)[0]``.
            start_obs: (N, o) on the model's device.
            horizon: H.
            generator: RNG of the model noise and elite choice (the policy brings its own).

        Returns (all on the model's device):
            observations, next_observations (H, N, o); actions (H, N, a); rewards (H, N);
            terminals (H, N) bool; alive (H, N) bool — transition t of row n is real iff
            alive[t, n]; a row that terminates at step t has terminals[t] and alive[t+1:] False.
            Masked-out entries are finite filler (a dead row keeps stepping from its last valid
            state), never data.
        """
        obs, alive = (
            start_obs,
            torch.ones(start_obs.shape[0], dtype=torch.bool, device=start_obs.device),
        )
        keys = ("observations", "actions", "rewards", "next_observations", "terminals", "alive")
        out: dict[str, list[Tensor]] = {k: [] for k in keys}
        for _ in range(horizon):
            act = policy(obs)  # (N, a)
            next_obs, reward, done = self.step(obs, act, generator)
            for key, value in zip(out, (obs, act, reward, next_obs, done & alive, alive)):
                out[key].append(value)
            alive = alive & ~done
            obs = torch.where(alive.unsqueeze(-1), next_obs, obs)  # (N, o) dead rows stay put
        return {key: torch.stack(values) for key, values in out.items()}
