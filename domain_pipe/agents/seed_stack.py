"""Seeds trained as one: the update of docs/design.md §5.2, written once, for S ≥ 1 agents.

Every agent (one per seed) keeps its own networks, optimisers and generator, so a seed's
checkpoint and artifact are those of a run of that seed alone. A ``SeedStack`` steps them
together: each stage's per-seed loss (the agent's own method: ``critic_loss``, ``actor_loss``,
…) runs once for all seeds under ``torch.func.vmap``, on the seeds' parameters stacked along a
leading seed dimension (``torch.stack``, so each seed's gradient flows back into that seed's own
parameters), and each seed's Adam then steps its own parameters, which is exactly per-seed Adam.
With one seed (S = 1) the same stages run unbatched, without vmap: one seed's update computes
what it did before seeds could be stacked (``tests/agents/test_update_reference.py``).

Random numbers never enter a stage: every draw of a step is made first, seed by seed from the
seed's own generator (``ModelBasedAgent.draw_step``, ``SAC.draw_noise``), then stacked, so a
seed's numbers do not depend on the seeds stacked beside it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor, nn
from torch.func import functional_call, vmap

from domain_pipe.core.precision import autocast

if TYPE_CHECKING:
    from domain_pipe.agents.protocols import AgentLike, Metrics, ModelEnvLike, SeedLike
    from domain_pipe.agents.replay import ReplayBuffer

Tree = Any  # a tensor, or a dict / tuple / list of them


class _StageModules(nn.Module):
    """The modules a stage reads, under one root for ``functional_call`` (which runs the stage
    with other tensors in their place): the lead seed's networks (``nets.``) and a module the
    seeds share (``shared.``)."""

    def __init__(self, nets: nn.Module, shared: nn.Module | None) -> None:
        super().__init__()
        self.nets = nets
        self.shared = shared

    def forward(self, stage: Callable[..., Tree], *args: Tree) -> Tree:
        return stage(*args)


def stack_trees(trees: Sequence[Tree]) -> Tree:
    """S trees of the same structure → one tree of (S, …) tensors (views for S = 1)."""
    if len(trees) == 1:
        return add_seed_dim(trees[0])
    first = trees[0]
    if isinstance(first, Tensor):
        return torch.stack(list(trees))
    if isinstance(first, dict):
        return {key: stack_trees([tree[key] for tree in trees]) for key in first}
    return type(first)(stack_trees(list(parts)) for parts in zip(*trees))


def _map_tensors(fn: Callable[[Tensor], Tensor], tree: Tree) -> Tree:
    """``tree`` with ``fn`` applied to every tensor (dicts, tuples and lists rebuilt; a plain
    recursion: torch's generic pytree costs ~3 % of a small update)."""
    if isinstance(tree, Tensor):
        return fn(tree)
    if isinstance(tree, dict):
        return {key: _map_tensors(fn, value) for key, value in tree.items()}
    if isinstance(tree, (tuple, list)):
        return type(tree)(_map_tensors(fn, value) for value in tree)
    return tree


def add_seed_dim(tree: Tree) -> Tree:
    """A one-seed tree as a stack of one: every tensor (1, …)."""
    return _map_tensors(lambda x: x.unsqueeze(0), tree)


def drop_seed_dim(tree: Tree) -> Tree:
    """The inverse of ``add_seed_dim``."""
    return _map_tensors(lambda x: x.squeeze(0), tree)


def seed_slice(tree: Tree, seed: int) -> Tree:
    """Seed ``seed``'s part of a stacked tree (its (S, …) tensors indexed at ``seed``)."""
    return _map_tensors(lambda x: x[seed], tree)


class SeedStack:
    """S agents of one configuration, stepped as one.

    Args:
        agents: one per seed, built with the same dims, config, precision and device (their
            parameters differ: each was initialised from its own seed's generator).
    """

    def __init__(self, agents: Sequence[SeedLike]) -> None:
        if not agents:
            raise ValueError("a SeedStack needs at least one agent")
        self.agents = list(agents)
        self.lead = self.agents[0]  # whose methods define the per-seed stages
        self._frozen_params: dict[str, list[nn.Parameter]] = {}  # prefix -> the lead's
        for agent in self.agents[1:]:
            same = (agent.obs_dim, agent.act_dim, agent.config, agent.precision, agent.device)
            lead = self.lead
            if same != (lead.obs_dim, lead.act_dim, lead.config, lead.precision, lead.device):
                raise ValueError("stacked agents must share dims, config, precision and device")

    @property
    def num_seeds(self) -> int:
        """S."""
        return len(self.agents)

    # ----------------------------------------------------------------------------- stages
    def per_seed(
        self,
        stage: Callable[..., Tree],
        *inputs: Tree,
        frozen: str = "",
        shared: nn.Module | None = None,
    ) -> Tree:
        """``stage(*inputs)`` for every seed on that seed's networks.

        Args:
            stage: a method of ``self.lead`` (it reads the networks through ``lead.nets``).
            inputs: trees of (S, …) tensors, seed s's inputs at index s.
            frozen: a parameter-name prefix (e.g. "critic.") whose parameters get no gradient.
            shared: a module the stage reads that all seeds share (the dynamics ensemble, no
                gradient). Under vmap its tensors are expanded along the seed dimension (no
                copy), so that its matmuls batch over seeds as the seeds' own networks do, one
                (S·K)-batched kernel, rather than each seed's rows being moved into its member's
                batch by a transposing copy (measured about 3 % faster for a 5-seed DOMAIN
                stack on this CPU). A model per seed would be passed stacked the same way.

        Returns: the stage's outputs, (S, …) per tensor.
        """
        if self.num_seeds == 1:
            with self._frozen(frozen):
                return add_seed_dim(stage(*drop_seed_dim(inputs)))
        modules = _StageModules(self.lead.nets, shared)
        state = {f"nets.{name}": value for name, value in self._stacked_state(frozen).items()}
        if shared is not None:
            for name, value in (*shared.named_parameters(), *shared.named_buffers()):
                state[f"shared.{name}"] = value.detach().expand(self.num_seeds, *value.shape)

        def one_seed(seed_state: dict[str, Tensor], *args: Tree) -> Tree:
            return functional_call(modules, seed_state, (stage, *args), tie_weights=False)

        return vmap(one_seed)(state, *inputs)

    @contextmanager
    def _frozen(self, prefix: str) -> Iterator[None]:
        """One seed's parameters under ``prefix`` without gradient for the duration (none for
        "")."""
        if prefix not in self._frozen_params:
            named = self.lead.nets.named_parameters()
            self._frozen_params[prefix] = [p for n, p in named if prefix and n.startswith(prefix)]
        params = self._frozen_params[prefix]
        for param in params:
            param.requires_grad_(False)
        try:
            yield
        finally:
            for param in params:
                param.requires_grad_(True)

    def _stacked_state(self, frozen: str) -> dict[str, Tensor]:
        """Every parameter and buffer of the seeds' networks, stacked (S, …); parameters under
        ``frozen`` detached."""
        named = [
            {**dict(agent.nets.named_parameters()), **dict(agent.nets.named_buffers())}
            for agent in self.agents
        ]
        stacked = {name: torch.stack([state[name] for state in named]) for name in named[0]}
        if frozen:
            stacked = {
                name: value.detach() if name.startswith(frozen) else value
                for name, value in stacked.items()
            }
        return stacked

    def step(self, optimizer: str, loss: Tensor) -> None:
        """Each seed's ``optimizer`` (an attribute name) steps on its own loss.

        Args: loss (S,): seed s's loss; the sum's gradient in seed s's parameters is seed s's.
        """
        optimizers = [getattr(agent, optimizer) for agent in self.agents]
        for opt in optimizers:
            opt.zero_grad(set_to_none=True)
        loss.sum().backward()
        for opt in optimizers:
            opt.step()

    # ----------------------------------------------------------------------------- SAC
    def update(self, batch: dict[str, Tensor], noise: dict[str, Tensor]) -> Metrics:
        """SAC's part of a step (§5.2 steps 5–8): critic, actor, α, targets.

        Args:
            batch: (S, B, ·) fields, seed s's batch at index s (``ModelBasedAgent.draw_step``).
            noise: (S, …) draws of each seed's ``draw_noise``.

        Returns: metrics, (S,) each.
        """
        lead = self.lead
        with autocast(lead.precision, lead.device):
            critic_loss, metrics = self.per_seed(lead.critic_loss, batch, noise)  # (S,)
        self.step("critic_optimizer", critic_loss)

        with autocast(lead.precision, lead.device):  # no critic weight gradient from the actor
            actor_loss, log_prob, actor_metrics = self.per_seed(
                lead.actor_loss, batch, noise, frozen="critic."
            )
        self.step("actor_optimizer", actor_loss)
        metrics.update(actor_metrics, critic_loss=critic_loss.detach())

        if lead.sac_config.auto_alpha:
            alpha_loss = self.per_seed(lead.alpha_loss, log_prob)  # (S,)
            self.step("alpha_optimizer", alpha_loss)
            metrics["alpha_loss"] = alpha_loss.detach()
        metrics["alpha"] = torch.stack([agent.alpha for agent in self.agents])  # (S,)
        for agent in self.agents:
            agent.soft_update_target()
        return metrics

    def compile_update(self) -> None:
        """Replace ``update`` by its ``torch.compile`` (on CUDA with CUDA graphs,
        ``mode="reduce-overhead"``). Results equal eager's within float tolerance; the first
        update compiles (tens of seconds)."""
        mode = "reduce-overhead" if self.lead.device.type == "cuda" else "default"
        # static shapes: a second stack compiled in one process (another S, or one seed then
        # a stack as seeds catch up) would otherwise be traced with dynamic shapes, which
        # dynamo cannot run through vmap's batched tensors
        self.update = torch.compile(self.update, mode=mode, dynamic=False)

    # ----------------------------------------------------------------------------- DOMAIN
    def train_step(
        self,
        offline_buffer: ReplayBuffer,
        model_buffers: Sequence[ReplayBuffer],
        model_env: ModelEnvLike,
        generators: Sequence[torch.Generator],
    ) -> Metrics:
        """One gradient step of docs/design.md §5.2 for every seed, in its order (no host sync):

        1. every random number of the step, seed by seed (``draw_step``): the batch's rows
           (offline, then model), the discriminator's rows and input noise, the penalty's draws;
        2. the discriminator step (DOMAIN's ℓ; none for COMBO, MOPO);
        3. the reading's weights on the penalty's states (ω, g at its pairs) and the TD weights;
        4. SAC's update (``update``): critic loss = TD + λ·the reading's penalty, then actor,
           α, targets.

        Args:
            offline_buffer: the offline rows (shared: the seeds read one dataset).
            model_buffers: seed s's model rollouts at index s.
            model_env: the learned dynamics (g's next states).
            generators: seed s's RNG at index s.

        Returns: detached metrics, (S,) each.
        """
        draws = stack_trees(
            [
                agent.draw_step(offline_buffer, model_buffer, model_env, generator)
                for agent, model_buffer, generator in zip(self.agents, model_buffers, generators)
            ]
        )
        return self.apply_step(draws, model_env)

    def apply_step(self, draws: dict[str, dict[str, Tensor]], model_env: ModelEnvLike) -> Metrics:
        """Steps 2–4 of ``train_step`` from the step's draws (``draw_step``'s, stacked (S, …)):
        draws nothing itself.

        Returns: detached metrics, (S,) each.
        """
        lead: AgentLike = self.lead  # type: ignore[assignment]
        batch, metrics = draws["batch"], {}
        if lead.discriminator is not None:
            with autocast(lead.precision, lead.device):
                disc_loss, disc_metrics = self.per_seed(
                    lead.discriminator.loss,
                    draws["disc_offline"],
                    draws["disc_model"],
                    draws["disc_noise"],
                )
            self.step("disc_optimizer", disc_loss)
            metrics.update(disc_metrics)

        def weights(batch: dict[str, Tensor], noise: dict[str, Tensor]) -> Tree:
            return lead.batch_weights(batch, model_env, noise)

        model = getattr(model_env, "model", None)  # the ensemble, where it is a module
        shared = model if isinstance(model, nn.Module) else None
        with torch.no_grad(), autocast(lead.precision, lead.device):
            extra, weight_metrics = self.per_seed(
                weights, batch, draws["weight_noise"], shared=shared
            )
        metrics.update(weight_metrics)
        metrics.update(self.update({**batch, **extra}, draws["noise"]))
        return metrics
