"""Dynamics-ensemble speed, measured side by side in one run.

1. fit-model: seconds per epoch of ``EnsembleTrainer`` on synthetic hopper-sized data (o=11, a=3;
   100 000 transitions, so 99 000 train rows = 387 steps of 7 × 256), paper config
   (7 × 4×200 Swish);
2. model rollouts: transitions/s of ``ModelEnv.rollout`` for 50 000 start states × H=5 with a
   uniform random policy (5 elites, true hopper termination, fixed shapes);
3. model step: ``ModelEnv.step`` (rows grouped by their elite, each row through its own elite only)
   against gathering from all 5 elites' outputs (``sample_next_states(m=1)``), 50 000 rows;
4. batched vs loop: the one-baddbmm-per-layer forward against a Python loop over the 7 members
   (addmm per member on the same [E, in, out] weights), at a training batch (256) and a rollout
   batch (50 000); timed in interleaved rounds, medians reported, so background load hits both.

Usage: python benchmarks/bench_dynamics.py [--quick] [--threads N] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch
from torch import Tensor
from torch.nn import functional as F

from domain_pipe.data.batch import TransitionBatch
from domain_pipe.dynamics.ensemble import GaussianEnsemble
from domain_pipe.dynamics.ensemble_config import EnsembleConfig
from domain_pipe.dynamics.model_env import ModelEnv, uniform_random_policy
from domain_pipe.dynamics.train import EnsembleTrainer

OBS_DIM, ACT_DIM = 11, 3  # hopper


def synthetic_batch(n: int, seed: int = 0) -> TransitionBatch:
    """n hopper-sized transitions: s' = s + 0.1·tanh(s W + a V) + noise, r = s_0 + noise."""
    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((n, OBS_DIM)).astype(np.float32)
    act = rng.uniform(-1, 1, (n, ACT_DIM)).astype(np.float32)
    w, v = rng.standard_normal((OBS_DIM, OBS_DIM)), rng.standard_normal((ACT_DIM, OBS_DIM))
    next_obs = (
        obs + 0.1 * np.tanh(obs @ w + act @ v) + 0.01 * rng.standard_normal((n, OBS_DIM))
    ).astype(np.float32)
    rewards = (obs[:, 0] + 0.01 * rng.standard_normal(n)).astype(np.float32)
    return TransitionBatch(
        obs, act, rewards, next_obs, np.zeros(n, bool), np.zeros(n, bool), np.array([0])
    )


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def bench_fit(transitions: int, epochs: int, device: torch.device) -> tuple[float, int]:
    """Median seconds per epoch and gradient steps per epoch."""
    trainer = EnsembleTrainer(
        synthetic_batch(transitions), EnsembleConfig(), torch.Generator().manual_seed(0), device
    )
    times = []
    for _ in range(epochs):
        sync(device)
        began = time.perf_counter()
        trainer.step_epoch()
        sync(device)
        times.append(time.perf_counter() - began)
    steps = -(-trainer.member_rows.shape[1] // trainer.config.batch_size)
    return statistics.median(times), steps


def paper_model(device: torch.device) -> GaussianEnsemble:
    """An untrained paper-sized ensemble with a scaler fitted on synthetic inputs."""
    model = GaussianEnsemble(
        OBS_DIM, ACT_DIM, EnsembleConfig(), torch.Generator().manual_seed(0), device
    )
    model.fit_scaler(
        torch.randn(1000, OBS_DIM + ACT_DIM, generator=torch.Generator().manual_seed(1)).to(device)
    )
    return model.eval()


def bench_rollout(model: GaussianEnsemble, starts: int, horizon: int, rounds: int) -> float:
    """Median transitions/s (N·H per rollout, dead rows included: the shapes are fixed)."""
    env = ModelEnv(model, elites=range(5), env_name="hopper")
    device = model.device
    gen = torch.Generator(device=device).manual_seed(2)
    start = torch.randn(starts, OBS_DIM, generator=gen, device=device) * 0.1
    start[:, 0] += 1.25
    policy = uniform_random_policy(ACT_DIM, gen)
    times = []
    for _ in range(rounds):
        sync(device)
        began = time.perf_counter()
        env.rollout(policy, start, horizon, gen)
        sync(device)
        times.append(time.perf_counter() - began)
    return starts * horizon / statistics.median(times)


@torch.no_grad()
def bench_step_variants(model: GaussianEnsemble, rows: int, rounds: int) -> tuple[float, float]:
    """(grouped, gather) seconds per model step: ``step`` runs each row through its own elite only;
    the gather variant (``sample_next_states(m=1)``) runs all 5 elites on every row and picks
    one."""
    env = ModelEnv(model, elites=range(5), env_name="hopper")
    gen = torch.Generator(device=model.device).manual_seed(4)
    obs = torch.randn(rows, OBS_DIM, generator=gen, device=model.device)
    act = torch.rand(rows, ACT_DIM, generator=gen, device=model.device)
    result = _time_interleaved(
        {
            "grouped": lambda: env.step(obs, act, gen),
            "gather": lambda: env.sample_next_states(obs, act, 1, gen),
        },
        rounds,
        model.device,
    )
    return result["grouped"], result["gather"]


def loop_forward(model: GaussianEnsemble, obs: Tensor, act: Tensor) -> tuple[Tensor, Tensor]:
    """The same forward with a Python loop over members (the baseline the batched form replaces)."""
    x = (torch.cat([obs, act], -1) - model.input_mean) / model.input_std  # (B, in)
    means, logvars = [], []
    for e in range(model.num_members):
        h = x
        for i, layer in enumerate(model.net.layers):
            h = torch.addmm(layer.bias[e], h, layer.weight[e])  # (B, width)
            h = F.silu(h) if i < len(model.net.layers) - 1 else h
        mean, raw = h.split(model.out_dim, dim=-1)
        logvar = model.max_logvar - F.softplus(model.max_logvar - raw)
        means.append(mean)
        logvars.append(model.min_logvar + F.softplus(logvar - model.min_logvar))
    return torch.stack(means), torch.stack(logvars)  # (E, B, out) each


def _time_interleaved(
    fns: dict[str, Callable[[], object]], rounds: int, device: torch.device
) -> dict[str, float]:
    """Median seconds per call of each function, rounds interleaved (A, B, A, B, ...)."""
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            sync(device)
            began = time.perf_counter()
            fn()
            sync(device)
            times[name].append(time.perf_counter() - began)
    return {name: statistics.median(values) for name, values in times.items()}


@torch.no_grad()
def bench_forward(model: GaussianEnsemble, batch: int, rounds: int) -> tuple[float, float]:
    """(batched seconds, loop seconds) per forward of all members on a shared batch."""
    gen = torch.Generator().manual_seed(3)
    obs = torch.randn(batch, OBS_DIM, generator=gen).to(model.device)
    act = torch.rand(batch, ACT_DIM, generator=gen).to(model.device)
    torch.testing.assert_close(model(obs, act), loop_forward(model, obs, act), rtol=1e-4, atol=1e-4)
    result = _time_interleaved(
        {"batched": lambda: model(obs, act), "loop": lambda: loop_forward(model, obs, act)},
        rounds,
        model.device,
    )
    return result["batched"], result["loop"]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--quick", action="store_true", help="smaller sizes, fewer rounds (a smoke run)"
    )
    parser.add_argument(
        "--threads", type=int, default=None, help="torch intra-op threads (default: torch's)"
    )
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    transitions, epochs, starts, rounds = (
        (10_000, 1, 5_000, 3) if args.quick else (100_000, 2, 50_000, 5)
    )
    print(f"device {device}, torch threads {torch.get_num_threads()}, torch {torch.__version__}")
    per_epoch, steps = bench_fit(transitions, epochs, device)
    print(
        f"fit-model: {per_epoch:.2f} s/epoch on {transitions} transitions ({steps} steps of 7x256, "
        f"{steps / per_epoch:.0f} steps/s)"
    )
    model = paper_model(device)
    rate = bench_rollout(model, starts, 5, rounds)
    print(
        f"rollout: {rate:,.0f} transitions/s ({starts} start states x H=5, random policy, 5 elites)"
    )
    grouped, gather = bench_step_variants(model, starts, rounds)
    print(
        f"model step N={starts}: own-elite grouped {grouped * 1e3:.0f} ms, "
        f"all-elites gather {gather * 1e3:.0f} ms, "
        f"gather/grouped = {gather / grouped:.2f}x"
    )
    for batch in (256, starts):
        batched, loop = bench_forward(model, batch, rounds * 4 if batch == 256 else rounds)
        print(
            f"forward B={batch}: batched {batched * 1e3:.2f} ms, "
            f"loop over members {loop * 1e3:.2f} ms, "
            f"loop/batched = {loop / batched:.2f}x"
        )


if __name__ == "__main__":
    main()
