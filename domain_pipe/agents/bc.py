"""Behaviour cloning as a policy-level reference of Table 2 (issue 44 item 2): a deterministic
policy a = tanh(MLP(s)) regressed (mean squared error) on the dataset's actions, trained for the
same gradient steps as the offline methods and evaluated by their protocol (``eval_every``,
``eval_episodes`` deterministic episodes with ``evaluation_seeds``, final score = mean of the
last ``score_last_evals`` evaluations, one ``eval.jsonl`` record per evaluation).

No dynamics model, no critic: the stage ``train-bc`` runs it on a dataset alone
(docs/design.md §5.6). ``probes/bc.py`` keeps its own copy of the network for Fig. 4's
behaviour policy (moving it here would re-key every eval-model-error artifact).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from domain_pipe.agents.bc_config import BCConfig
from domain_pipe.agents.evaluation import evaluate_policy, evaluation_seeds
from domain_pipe.agents.trainer import EvalLog
from domain_pipe.core.layers import linear_init_
from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.scores import normalized_score


class BCActor(nn.Module):
    """a = tanh(MLP(s)) with ``hidden`` ReLU layers, U(±1/sqrt(fan_in)) init from
    ``generator``; ``act`` as the agents' (``evaluate_policy`` calls it)."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], generator: torch.Generator
    ):
        super().__init__()
        layers: list[nn.Module] = []
        width = obs_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers += [nn.Linear(width, act_dim), nn.Tanh()]
        self.net = nn.Sequential(*layers)
        for layer in self.net:
            if isinstance(layer, nn.Linear):
                linear_init_(layer, generator)

    def forward(self, obs: Tensor) -> Tensor:
        return self.net(obs)  # (N, act_dim)

    @torch.no_grad()
    def act(self, obs: np.ndarray | Tensor, deterministic: bool = True) -> np.ndarray:
        """The action(s) for (o,) or (N, o) observations; deterministic either way."""
        x = torch.as_tensor(obs, dtype=torch.float32)
        out = self(x.unsqueeze(0) if x.dim() == 1 else x)
        out = out[0] if x.dim() == 1 else out
        return out.cpu().numpy()


@dataclass
class BCResult:
    """What ``train_bc`` produced."""

    steps: int  # gradient steps done
    eval_log: list[dict]  # one record per evaluation
    final_score: float | None  # mean normalised score of the last ``score_last_evals`` evals
    final_return: float | None  # mean return of the same evaluations
    losses: list[float]  # the MSE of every gradient step, in order
    policy: BCActor


def train_bc(
    config: BCConfig,
    dataset: TransitionBatch,
    make_eval_env: Callable[[], object] | None,
    workdir: Path,
    seed: int,
    device: str = "cpu",
    progress: Callable[[int, int, dict], None] | None = None,
    env_name: str | None = None,
) -> BCResult:
    """MSE behaviour cloning for ``config.total_steps`` Adam steps, evaluated every
    ``eval_every`` steps in the env ``make_eval_env`` makes (None: no episodes, records
    without returns); ``eval.jsonl`` in ``workdir`` is rewritten after every evaluation.
    Actions are clamped to [-1, 1] (the tanh's range, every env's action box here)."""
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    obs = torch.as_tensor(np.asarray(dataset.observations, np.float32), device=device)
    act = torch.as_tensor(np.asarray(dataset.actions, np.float32), device=device).clamp(-1, 1)
    policy = BCActor(dataset.obs_dim, dataset.act_dim, tuple(config.hidden), generator).to(device)
    optimizer = torch.optim.Adam(policy.parameters(), lr=config.lr)
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    log = EvalLog(workdir)
    eval_env = make_eval_env() if make_eval_env is not None else None
    losses: list[float] = []
    window: list[float] = []
    for step in range(1, config.total_steps + 1):
        rows = torch.randint(len(obs), (config.batch_size,), generator=generator).to(device)
        loss = (policy(obs[rows]) - act[rows]).square().mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
        window.append(losses[-1])
        if step % config.eval_every == 0:
            record = _evaluate(config, policy, eval_env, env_name, seed, step, window)
            log.append(record)
            window = []
            if progress is not None:
                progress(step, config.total_steps, record)
    score = last_mean(log.records, "normalized_score", config.score_last_evals)
    mean_return = last_mean(log.records, "return_mean", config.score_last_evals)
    return BCResult(config.total_steps, log.records, score, mean_return, losses, policy.eval())


def last_mean(eval_log: list[dict], name: str, last: int) -> float | None:
    """The mean of a logged value over the last ``last`` evaluations (never the best); None where
    none of them logged one. ``model_based_trainer.final_metric``'s rule, kept here so that this
    module's key does not follow the model-based engine's code."""
    values = [r[name] for r in eval_log[-last:] if r.get(name) is not None]
    values = [v for v in values if np.isfinite(v)]
    return float(np.mean(values)) if values else None


def _evaluate(
    config: BCConfig,
    policy: BCActor,
    eval_env,
    env_name: str | None,
    seed: int,
    step: int,
    losses: list[float],
) -> dict:
    """One evaluation record, the offline methods' fields (``model_based_trainer._evaluate``)
    plus ``bc_loss``, the mean MSE since the previous evaluation."""
    returns: list[float] = []
    if eval_env is not None:
        policy.eval()
        seeds = evaluation_seeds(seed, step // config.eval_every, config.eval_episodes)
        returns, _ = evaluate_policy(policy, eval_env, seeds)  # type: ignore[arg-type]
        policy.train()
    return_mean = float(np.mean(returns)) if returns else None
    score = normalized_score(env_name, return_mean) if env_name and returns else None
    return {
        "step": step,
        "return_mean": return_mean,
        "return_std": float(np.std(returns)) if returns else None,
        "returns": returns,
        "normalized_score": score,
        "bc_loss": float(np.mean(losses)) if losses else None,
    }
