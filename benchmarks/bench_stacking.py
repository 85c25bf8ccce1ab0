"""Does stacking S seeds into one set of batched kernels pay on this device? And torch.compile?

A probe, measured before the engine is built either way: a COMBO-shaped SAC update (twin
critics and actor 2×256, batch 256 = 128 offline + 128 model rows, 10 uniform + 10 policy
penalty actions per model state, fused Adam, hopper dims) written once with a leading seed
dimension, every network a ``domain_pipe.core.layers.StackedMLP`` (S·2 critics, S actors), every
random number drawn before the update. It reports ms per update for S = 1, 3, 5 seeds in one
process, timed in interleaved rounds (medians), and the cost of S seeds against one; with
``--compile``, also ``torch.compile`` of the whole update at S = 1 (and its first-call compile
time) against eager, with the largest loss difference over 10 identical updates.

Stacking pays where one seed leaves the device idle (launch-bound: small kernels on a GPU) and
costs nearly S× where the update is already bound by its matmuls (a CPU core).

Usage: python benchmarks/bench_stacking.py [--threads N] [--device cpu|cuda] [--compile]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import torch
from torch import Tensor
from torch.nn import functional as F

from domain_pipe.core.layers import StackedMLP

OBS_DIM, ACT_DIM, BATCH, MODEL_ROWS, ACTIONS = 11, 3, 256, 128, 10  # hopper; 10 + 10 actions
LOG_UNIFORM = ACT_DIM * math.log(0.5)  # log μ of a uniform action in [-1, 1]^A


class StackedSeeds:
    """Critics, target critics, actors and log α of S seeds with their optimisers."""

    def __init__(self, seeds: int, device: torch.device) -> None:
        g = torch.Generator(device=device).manual_seed(0)
        hidden = (256, 256)
        self.seeds = seeds
        self.critic = StackedMLP(
            2 * seeds, OBS_DIM + ACT_DIM, 1, hidden, generator=g, device=device
        )
        self.target = StackedMLP(
            2 * seeds, OBS_DIM + ACT_DIM, 1, hidden, generator=g, device=device
        )
        self.target.load_state_dict(self.critic.state_dict())
        self.target.requires_grad_(False)
        self.actor = StackedMLP(seeds, OBS_DIM, 2 * ACT_DIM, hidden, generator=g, device=device)
        self.log_alpha = torch.zeros(seeds, device=device, requires_grad=True)
        fused = {"fused": True}
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=3e-4, **fused)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=1e-4, **fused)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=1e-4, **fused)

    def q(self, net: StackedMLP, obs: Tensor, act: Tensor) -> Tensor:
        """Args: obs (S, N, o), act (S, N, a). Returns: (S, 2, N)."""
        x = torch.cat([obs, act], dim=-1)
        s, n = x.shape[:2]
        x = x.unsqueeze(1).expand(s, 2, n, x.shape[-1]).reshape(2 * s, n, -1)
        return net(x).reshape(s, 2, n)

    def sample(self, obs: Tensor, noise: Tensor) -> tuple[Tensor, Tensor]:
        """tanh-Gaussian action and log-density. Args: obs, noise (S, N, ·)."""
        mean, log_std = self.actor(obs).chunk(2, dim=-1)
        log_std = log_std.clamp(-5.0, 2.0)
        pre_tanh = mean + log_std.exp() * noise
        log_prob = (-0.5 * noise.square() - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_det = 2.0 * (math.log(2.0) - pre_tanh - F.softplus(-2.0 * pre_tanh))
        return torch.tanh(pre_tanh), log_prob - log_det.sum(-1)

    def update(self, batch: dict[str, Tensor], noise: dict[str, Tensor]) -> Tensor:
        """One critic, actor and α step of every seed. Returns: the summed critic loss."""
        s, obs = self.seeds, batch["obs"]
        model_obs = obs[:, BATCH - MODEL_ROWS :]  # (S, Bm, o)
        with torch.no_grad():
            next_act, next_log_prob = self.sample(batch["next_obs"], noise["next"])
            next_q = self.q(self.target, batch["next_obs"], next_act).min(1).values
            target = batch["rew"] + 0.99 * (next_q - self.log_alpha.exp()[:, None] * next_log_prob)
            policy_obs = model_obs.unsqueeze(2).expand(-1, -1, ACTIONS, -1).reshape(s, -1, OBS_DIM)
            policy_act, policy_log_prob = self.sample(policy_obs, noise["policy"])
            actions = torch.cat(
                [noise["uniform"] * 2 - 1, policy_act.reshape(s, MODEL_ROWS, ACTIONS, ACT_DIM)], 2
            )  # (S, Bm, 20, a)
            log_mu = torch.cat(
                [
                    torch.full_like(policy_log_prob, LOG_UNIFORM).reshape(s, MODEL_ROWS, ACTIONS),
                    policy_log_prob.reshape(s, MODEL_ROWS, ACTIONS),
                ],
                dim=2,
            )  # (S, Bm, 20)
        q = self.q(self.critic, obs, batch["act"])  # (S, 2, B)
        penalty_obs = model_obs.unsqueeze(2).expand(-1, -1, 2 * ACTIONS, -1)
        q_penalty = self.q(
            self.critic, penalty_obs.reshape(s, -1, OBS_DIM), actions.reshape(s, -1, ACT_DIM)
        ).reshape(s, 2, MODEL_ROWS, 2 * ACTIONS)
        penalty = torch.logsumexp(q_penalty - log_mu[:, None], -1).mean(-1)
        penalty = (penalty - q[..., : BATCH - MODEL_ROWS].mean(-1)).sum()
        critic_loss = (q - target[:, None]).square().mean(-1).sum() + 5.0 * penalty
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        act, log_prob = self.sample(obs, noise["actor"])
        self.critic.requires_grad_(False)
        q_min = self.q(self.critic, obs, act).min(1).values
        self.critic.requires_grad_(True)
        alpha = self.log_alpha.exp().detach()[:, None]
        actor_loss = (alpha * log_prob - q_min).mean(-1).sum()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()

        alpha_loss = -(self.log_alpha[:, None] * (log_prob.detach() - ACT_DIM)).mean(-1).sum()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()
        with torch.no_grad():
            for target_param, param in zip(self.target.parameters(), self.critic.parameters()):
                target_param.lerp_(param, 5e-3)
        return critic_loss.detach()


def random_inputs(seeds: int, count: int, device: torch.device) -> list[tuple[dict, dict]]:
    """``count`` (batch, noise) pairs of S seeds, drawn from one generator."""
    g = torch.Generator(device=device).manual_seed(1)

    def randn(*shape: int) -> Tensor:
        return torch.randn(shape, generator=g, device=device)

    out = []
    for _ in range(count):
        batch = {
            "obs": randn(seeds, BATCH, OBS_DIM),
            "act": torch.rand(seeds, BATCH, ACT_DIM, generator=g, device=device) * 2 - 1,
            "rew": randn(seeds, BATCH),
            "next_obs": randn(seeds, BATCH, OBS_DIM),
        }
        noise = {
            "next": randn(seeds, BATCH, ACT_DIM),
            "actor": randn(seeds, BATCH, ACT_DIM),
            "policy": randn(seeds, MODEL_ROWS * ACTIONS, ACT_DIM),
            "uniform": torch.rand(seeds, MODEL_ROWS, ACTIONS, ACT_DIM, generator=g, device=device),
        }
        out.append((batch, noise))
    return out


def timed(update, inputs: list, device: torch.device) -> float:
    """ms per update over ``inputs`` (device synchronised)."""
    start = time.perf_counter()
    for batch, noise in inputs:
        loss = update(batch, noise)
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    float(loss)
    return 1e3 * (time.perf_counter() - start) / len(inputs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--compile", action="store_true", help="also time torch.compile at S=1")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved timed rounds")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    runs = {
        f"S={s}": (StackedSeeds(s, device).update, random_inputs(s, 10, device)) for s in (1, 3, 5)
    }
    if args.compile:
        eager, compiled = StackedSeeds(1, device), StackedSeeds(1, device)
        compiled_update = torch.compile(compiled.update)
        inputs = random_inputs(1, 10, device)
        start = time.perf_counter()
        losses = [compiled_update(*inputs[0])]  # compiles
        compile_s = time.perf_counter() - start
        losses += [compiled_update(*x) for x in inputs[1:]]
        diff = max(abs(float(eager.update(*x) - c)) for x, c in zip(inputs, losses))
        runs["S=1 compiled"] = (compiled_update, inputs)
    for update, inputs in runs.values():
        timed(update, inputs[:3], device)  # warm-up
    times: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(args.rounds):
        for name, (update, inputs) in runs.items():
            times[name].append(timed(update, inputs, device))
    ms = {name: statistics.median(values) for name, values in times.items()}
    print(f"device {device}, torch {torch.__version__}, threads {torch.get_num_threads()}")
    for name, value in ms.items():
        print(f"  {name:13s} {value:8.2f} ms/update  {value / ms['S=1']:5.2f}x one seed")
    print(
        f"S=5 in one process: {ms['S=5'] / 5:.2f} ms per seed-update (one seed alone: "
        f"{ms['S=1']:.2f})"
    )
    if args.compile:
        print(
            f"compiled: first call {compile_s:.1f} s; largest |loss difference| to eager over "
            f"10 updates {diff:.2e}"
        )


if __name__ == "__main__":
    main()
