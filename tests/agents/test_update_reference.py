"""Today's update, pinned: issue 20 rewrites the engine, and at fp32 and one seed the new one must
compute what this one does (1e-5 relative; ω's diagnostics 1e-4, see ``METRIC_RTOL``).
``update_reference.pt`` holds, for each penalty reading, the agent's state before and after two
``train_step``s on fixed buffers, a fixed generator and a small real ensemble, and the metrics of
both steps. It was written by this engine
(``python tests/agents/test_update_reference.py --write``); the rewrite keeps the draw order of
one step (batch, discriminator rows, discriminator noise, penalty actions, the g draws, SAC's two
action noises) or maps its own onto these states.
"""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import pytest
import torch

from domain_pipe.agents.model_based import ModelBasedAgent
from domain_pipe.agents.model_based_config import ModelBasedConfig
from domain_pipe.agents.replay import ReplayBuffer
from domain_pipe.agents.sac_config import SACConfig
from domain_pipe.dynamics.ensemble import GaussianEnsemble
from domain_pipe.dynamics.ensemble_config import EnsembleConfig
from domain_pipe.dynamics.model_env import ModelEnv

REFERENCE = Path(__file__).with_name("update_reference.pt")
OBS_DIM, ACT_DIM, STEPS = 11, 3, 2  # hopper's dims: its termination function applies
# the reference was written on another CPU: its floats are compared within these tolerances
# (docs/design.md §10), since vector units (AVX2, AVX-512, AMX) round the last bits differently
RTOL, ATOL = 1e-5, 1e-6
# ω's max and entropy need more: a small ω entry is a g near the clip's floor, the mean of
# log-ratios that nearly cancel (domain-state, step 2: the mean of -0.18, 0.12, 0.29, -0.22 is
# 0.0027), so it carries ~3e-5 relative error from float32 rounding of its terms, and the entropy
# 0.05 of the nearly one-hot ω inherits it (measured 3e-5 with ATEN_CPU_CAPABILITY=default)
METRIC_RTOL = {"omega_max": 1e-4, "omega_entropy": 1e-4}
CASES: dict[str, dict] = {  # name -> ModelBasedConfig fields besides the small sizes
    "domain": {},  # kl ω, one LSE over the batch's pairs
    "domain-action": {"omega_at": "action"},
    "domain-state": {"omega_at": "state"},
    "domain-ratio": {"omega": "ratio"},
    "domain-kl3": {"omega": "kl3"},
    "domain-td-ratio": {"td_weight": "ratio", "omega_at": "state"},
    "domain-normalised": {"disc_normalize": True},
    "combo": {"algo": "combo"},
    "combo-mix": {"algo": "combo", "penalty_states": "mix"},
    "mopo": {"algo": "mopo"},
    "domain-deterministic-backup": {"sac": {"backup_entropy": False}},
}


def small_config(fields: dict) -> ModelBasedConfig:
    """The case's config at sizes a test runs in milliseconds."""
    fields = dict(fields)
    sac = SACConfig(
        actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=16, **fields.pop("sac", {})
    )
    return ModelBasedConfig(
        **fields,
        sac=sac,
        num_random_actions=3,
        num_policy_actions=3,
        kl_samples=4,
        disc_hidden=16,
        disc_batch_size=8,
    )


def _buffer(seed: int) -> ReplayBuffer:
    g = torch.Generator().manual_seed(seed)
    rows = 64
    buffer = ReplayBuffer(rows, OBS_DIM, ACT_DIM, "cpu")
    buffer.add_batch(
        observations=torch.randn(rows, OBS_DIM, generator=g),
        actions=torch.rand(rows, ACT_DIM, generator=g) * 2 - 1,
        rewards=torch.randn(rows, generator=g),
        next_observations=torch.randn(rows, OBS_DIM, generator=g),
        terminals=torch.rand(rows, generator=g) < 0.1,
        timeouts=torch.zeros(rows, dtype=torch.bool),
    )
    return buffer


def _model_env() -> ModelEnv:
    config = EnsembleConfig(
        num_members=3, num_elites=2, hidden=(16, 16), weight_decay=(0.0, 0.0, 0.0)
    )
    ensemble = GaussianEnsemble(OBS_DIM, ACT_DIM, config, torch.Generator().manual_seed(3), "cpu")
    return ModelEnv(ensemble, elites=[0, 2], env_name="hopper")


def _disc_stats(offline: ReplayBuffer) -> tuple[torch.Tensor, torch.Tensor]:
    data = offline.sample(64, torch.Generator().manual_seed(4))
    rows = torch.cat([data["observations"], data["actions"], data["next_observations"]], dim=1)
    return rows.mean(0), rows.std(0) + 0.1


def run_case(fields: dict, precision: str = "fp32") -> dict:
    """Build the case's agent from seed 0, take STEPS train steps. Returns: the state before and
    after (``ModelBasedAgent.state_dict``) and each step's metrics as floats."""
    generator = torch.Generator().manual_seed(0)
    offline, model_buffer = _buffer(1), _buffer(2)
    config = small_config(fields)
    agent = ModelBasedAgent(
        OBS_DIM, ACT_DIM, config, generator, "cpu", _disc_stats(offline), precision=precision
    )
    before = copy.deepcopy(agent.state_dict())  # state_dict() shares the live tensors
    model_env = _model_env()
    metrics = [
        {
            k: float(v)
            for k, v in agent.train_step(offline, model_buffer, model_env, generator).items()
        }
        for _ in range(STEPS)
    ]
    return {"before": before, "after": copy.deepcopy(agent.state_dict()), "metrics": metrics}


def tensors(state: object, prefix: str = "") -> dict[str, torch.Tensor]:
    """Every tensor of a nested state dict by its dotted path."""
    if isinstance(state, torch.Tensor):
        return {prefix: state}
    if isinstance(state, dict):
        out: dict[str, torch.Tensor] = {}
        for key, value in state.items():
            out.update(tensors(value, f"{prefix}.{key}" if prefix else str(key)))
        return out
    if isinstance(state, (list, tuple)):
        out = {}
        for i, value in enumerate(state):
            out.update(tensors(value, f"{prefix}.{i}"))
        return out
    return {}


# metrics the engine reports since the reference was pinned (issue 22: where the penalty goes)
DIAGNOSTICS_SINCE = {"penalty_states_effective", "g_floor_share"}


@pytest.fixture(scope="module")
def reference() -> dict:
    return torch.load(REFERENCE, weights_only=True)


def test_the_reference_covers_every_case(reference) -> None:
    assert sorted(reference) == sorted(CASES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_one_update_computes_what_the_pinned_engine_did(reference, name: str) -> None:
    pinned, now = reference[name], run_case(CASES[name])
    for when in ("before", "after"):
        want, got = tensors(pinned[when]), tensors(now[when])
        assert sorted(got) == sorted(want), f"{name} {when}: state keys differ"
        for key, tensor in want.items():
            torch.testing.assert_close(
                got[key], tensor, rtol=RTOL, atol=ATOL, msg=f"{name} {when} {key}"
            )
    for got, want in zip(now["metrics"], pinned["metrics"]):  # the pinned engine's metrics,
        assert set(got) - set(want) <= DIAGNOSTICS_SINCE  # and the diagnostics added since
        assert set(want) <= set(got)
    for step, (got, want) in enumerate(zip(now["metrics"], pinned["metrics"])):
        for key, value in want.items():
            rel = METRIC_RTOL.get(key, RTOL)
            assert got[key] == pytest.approx(value, rel=rel, abs=ATOL), (name, step, key)


def test_the_update_moves_every_trained_tensor(reference) -> None:
    """The pinned states are not two copies of the initial ones: a reference of an update that
    changed nothing would pin nothing."""
    state = reference["domain"]
    before, after = tensors(state["before"]["critic"]), tensors(state["after"]["critic"])
    assert all(not torch.equal(before[k], after[k]) for k in before)
    disc_before = tensors(state["before"]["discriminator"])
    disc_after = tensors(state["after"]["discriminator"])
    moved = [k for k in disc_before if not torch.equal(disc_before[k], disc_after[k])]
    assert moved, "the discriminators did not train"


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit("usage: python tests/agents/test_update_reference.py --write")
    torch.set_num_threads(1)
    torch.save({name: run_case(fields) for name, fields in CASES.items()}, REFERENCE)
    print(f"wrote {REFERENCE} ({REFERENCE.stat().st_size} bytes)")
