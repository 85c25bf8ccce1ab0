"""Seeds trained as one stack compute what each seed computes alone.

The stacked update runs each stage under ``torch.func.vmap``, whose batched matmuls are other
kernels than one seed's (a (S·C)-batched ``baddbmm`` for the critics, a batched matmul instead of
``addmm`` for the actor), so a stacked seed equals its lone run within float tolerance, not bit
for bit: after three steps within ``RTOL`` / ``ATOL`` below (measured: at most ~2e-4 relative on
the smallest Adam moments, ~1e-6 absolute).
"""

from __future__ import annotations

import pytest
import torch
from test_update_reference import (
    ACT_DIM,
    CASES,
    OBS_DIM,
    _buffer,
    _disc_stats,
    _model_env,
    small_config,
    tensors,
)

from domain_pipe.agents.model_based import ModelBasedAgent
from domain_pipe.agents.model_based_config import ModelBasedConfig
from domain_pipe.agents.sac_config import SACConfig
from domain_pipe.agents.seed_stack import (
    SeedStack,
    add_seed_dim,
    drop_seed_dim,
    seed_slice,
    stack_trees,
)

STEPS = 3
RTOL, ATOL = 1e-4, 1e-5


def _agent(fields: dict, seed: int, offline) -> tuple[ModelBasedAgent, torch.Generator]:
    generator = torch.Generator().manual_seed(seed)
    agent = ModelBasedAgent(
        OBS_DIM, ACT_DIM, small_config(fields), generator, "cpu", _disc_stats(offline)
    )
    return agent, generator


def lone_run(fields: dict, seed: int) -> tuple[dict, dict]:
    """``STEPS`` steps of one seed alone. Returns: its state dict tensors, its last metrics."""
    offline, model_env = _buffer(1), _model_env()
    agent, generator = _agent(fields, seed, offline)
    model_buffer = _buffer(10 + seed)  # each seed its own model rows
    for _ in range(STEPS):
        metrics = agent.train_step(offline, model_buffer, model_env, generator)
    return tensors(agent.state_dict()), metrics


def stacked_run(fields: dict, seeds: list[int]) -> tuple[list[dict], dict]:
    """``STEPS`` stacked steps of ``seeds``. Returns: each seed's state tensors, the last
    (S,) metrics."""
    offline, model_env = _buffer(1), _model_env()
    agents, generators = zip(*(_agent(fields, seed, offline) for seed in seeds))
    model_buffers = [_buffer(10 + seed) for seed in seeds]
    stack = SeedStack(agents)
    for _ in range(STEPS):
        metrics = stack.train_step(offline, model_buffers, model_env, generators)
    return [tensors(agent.state_dict()) for agent in agents], metrics


def assert_same_run(got: dict, want: dict, what: str) -> None:
    assert sorted(got) == sorted(want), what
    for key, tensor in want.items():
        torch.testing.assert_close(got[key], tensor, rtol=RTOL, atol=ATOL, msg=f"{what} {key}")


@pytest.mark.parametrize(
    "name", ["domain", "domain-state", "domain-td-ratio", "domain-normalised", "combo", "mopo"]
)
def test_three_stacked_seeds_equal_three_lone_runs(name: str) -> None:
    states, metrics = stacked_run(CASES[name], [0, 1, 2])
    for seed, state in enumerate(states):
        want_state, want_metrics = lone_run(CASES[name], seed)
        assert_same_run(state, want_state, f"{name} seed {seed}")
        assert sorted(metrics) == sorted(want_metrics)
        for key, value in want_metrics.items():
            assert metrics[key].shape == (3,), key
            torch.testing.assert_close(metrics[key][seed], value, rtol=RTOL, atol=ATOL)


def test_a_seed_does_not_depend_on_the_seeds_beside_it() -> None:
    """Seed 1 stacked with 0 and 2, and with 5 alone beside it: the same run."""
    (_, with_0_2, _), _ = stacked_run(CASES["domain"], [0, 1, 2])
    (with_5, _), _ = stacked_run(CASES["domain"], [1, 5])
    assert_same_run(with_5, with_0_2, "seed 1")


def test_stacked_seeds_differ_from_each_other() -> None:
    """The seeds are not copies: each started from its own generator."""
    states, metrics = stacked_run(CASES["domain"], [0, 1])
    assert not torch.equal(
        states[0]["critic.net.layers.0.weight"], states[1]["critic.net.layers.0.weight"]
    )
    assert metrics["q_mean"][0] != metrics["q_mean"][1]


def test_one_seed_runs_without_vmap(monkeypatch: pytest.MonkeyPatch) -> None:
    """S = 1 runs the stages unbatched (what the pinned reference checks), never vmap."""
    import domain_pipe.agents.seed_stack as seed_stack

    def forbidden(*args, **kwargs):
        raise AssertionError("vmap with one seed")

    monkeypatch.setattr(seed_stack, "vmap", forbidden)
    lone_run(CASES["domain"], 0)


def test_agents_of_different_configs_do_not_stack() -> None:
    offline = _buffer(1)
    first, _ = _agent(CASES["domain"], 0, offline)
    other, _ = _agent(CASES["combo"], 1, offline)
    with pytest.raises(ValueError, match="share dims, config"):
        SeedStack([first, other])
    with pytest.raises(ValueError, match="at least one"):
        SeedStack([])


def test_trees_stack_and_slice_back() -> None:
    trees = [
        {"a": torch.full((2,), float(s)), "b": (torch.tensor(s), [torch.ones(1) * s])}
        for s in range(3)
    ]
    stacked = stack_trees(trees)
    assert stacked["a"].shape == (3, 2) and stacked["b"][1][0].shape == (3, 1)
    for s, tree in enumerate(trees):
        back = seed_slice(stacked, s)
        assert torch.equal(back["a"], tree["a"]) and torch.equal(back["b"][0], tree["b"][0])
    one = add_seed_dim(trees[0])
    assert one["a"].shape == (1, 2)
    assert torch.equal(drop_seed_dim(one)["b"][1][0], trees[0]["b"][1][0])


def test_the_actor_step_leaves_the_critics_untouched() -> None:
    """The actor loss runs on frozen critic parameters: no critic gradient from it, stacked or
    not."""
    config = ModelBasedConfig(
        algo="mopo", sac=SACConfig(actor_hidden=(8,), critic_hidden=(8,), batch_size=8)
    )
    for seeds in (1, 2):
        agents = [
            ModelBasedAgent(3, 2, config, torch.Generator().manual_seed(s)) for s in range(seeds)
        ]
        stack = SeedStack(agents)
        batch = {
            "observations": torch.randn(seeds, 8, 3),
            "actions": torch.rand(seeds, 8, 2) * 2 - 1,
        }
        noise = {"action_noise": torch.randn(seeds, 8, 2)}
        loss, _, _ = stack.per_seed(stack.lead.actor_loss, batch, noise, frozen="critic.")
        loss.sum().backward()
        for agent in agents:
            assert all(p.grad is None for p in agent.critic.parameters())
            assert all(p.grad is not None for p in agent.actor.parameters())


@pytest.mark.slow  # torch.compile (inductor) compiles the stacked update: ~1-2 min on 2 cores
def test_the_compiled_stacked_update_equals_the_eager_one() -> None:
    """Two seeds of the state reading (the penalty inside the vmapped critic loss), compiled and
    eager."""
    runs = []
    for compiled in (False, True):
        offline, model_env = _buffer(1), _model_env()
        agents, generators = zip(*(_agent(CASES["domain-state"], s, offline) for s in (0, 1)))
        stack = SeedStack(agents)
        if compiled:
            stack.compile_update()
        buffers = [_buffer(10), _buffer(11)]
        for _ in range(STEPS):
            metrics = stack.train_step(offline, buffers, model_env, generators)
        runs.append(([tensors(agent.state_dict()) for agent in agents], metrics))
    (eager_states, eager_metrics), (compiled_states, compiled_metrics) = runs
    for seed in (0, 1):
        assert_same_run(compiled_states[seed], eager_states[seed], f"compiled seed {seed}")
    for key, value in eager_metrics.items():
        torch.testing.assert_close(compiled_metrics[key], value, rtol=RTOL, atol=ATOL)
