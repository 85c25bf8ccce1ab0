"""The one model-based offline engine: DOMAIN, COMBO and MOPO on SAC (SPEC §6).

They share every line but these:

- **DOMAIN** (``algo="domain"``): discriminators D_sa / D_sas give ℓ = log T̂/T; ω over the model
  half of the batch from the Monte-Carlo KL g (``omega="kl"``) or the literal ratio
  (``omega="ratio"``); critic penalty λ·(Σ_i ω_i LSE_k Q(s_i, a_ik) − mean offline Q).
- **COMBO** (``algo="combo"``): the same penalty with ω = 1/B (no discriminator).
- **MOPO** (``algo="mopo"``): rewards of model transitions are penalised at rollout time
  (r − c·max_elites ‖σ‖, stored in the model buffer); no critic penalty, no discriminator.

Batch layout of every gradient step: rows ``[0, num_offline)`` are offline, the rest model data.
``train_offline`` runs the loop (rollouts, updates, evaluation, JSONL log, checkpoints with full
resume state); files in ``workdir``: ``checkpoint.pt``, ``eval.jsonl``, ``agent.pt``, ``result.json``.
"""

from __future__ import annotations

import json
import random
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from domain_pipe.agents.discriminator import DynamicsDiscriminator
from domain_pipe.agents.evaluation import evaluate_policy, evaluation_seeds
from domain_pipe.agents.checkpoint import atomic_torch_save, atomic_write_text, check_resumable, write_jsonl
from domain_pipe.agents.penalties import (
    RATIO_CLIP, kl_weights, mopo_reward, omega_entropy, omega_from_g, ratio_weights,
    uniform_omega, weighted_cql_penalty,
)
from domain_pipe.agents.replay import ReplayBuffer
from domain_pipe.agents.sac import SAC, Metrics, SACConfig
from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.scores import normalized_score
from domain_pipe.errors import StageError

ALGOS = ("domain", "combo", "mopo")
OMEGA_MODES = ("kl", "ratio", "uniform")
TD_WEIGHT_MODES = ("none", "ratio")
CHECKPOINT_NAME = "checkpoint.pt"
EVAL_LOG_NAME = "eval.jsonl"
AGENT_NAME = "agent.pt"
RESULT_NAME = "result.json"
_CHECKPOINT_FORMAT = 1
_RESUME_FREE_FIELDS = frozenset({"total_steps", "checkpoint_every"})
_MOPO_CHUNK = 50_000  # rows per ensemble forward when penalising a rollout's rewards
# Update metrics averaged over each evaluation window and written to the JSONL log (None if absent).
LOGGED_METRICS = ("q_mean", "target_mean", "td_loss", "alpha", "entropy", "actor_loss", "penalty",
                  "omega_mean", "omega_max", "omega_entropy", "model_error_mean", "td_weight_mean",
                  "disc_accuracy", "disc_accuracy_sa", "disc_loss_sas")
ProgressCallback = Callable[[int, int, dict], None]
RolloutPolicy = Callable[[Tensor], Tensor]  # obs (N, o) -> action (N, a); brings its own generator


class ModelEnvLike(Protocol):
    """What the engine needs from the learned dynamics (``domain_pipe.dynamics``)."""

    elites: Tensor | list[int]  # (M,) indices of the elite members

    def step(self, obs: Tensor, act: Tensor, generator: torch.Generator) -> tuple[Tensor, Tensor, Tensor]:
        """(N, o), (N, a) → next_obs (N, o), reward (N,), done (N,) bool; one random elite per row."""

    def rollout(self, policy: RolloutPolicy, start_obs: Tensor, horizon: int,
                generator: torch.Generator) -> dict[str, Tensor]:
        """H steps from (N, o): observations, actions, rewards, next_observations, terminals (H, N, ·);
        alive (H, N) bool, True where step t is a real transition (the row had not terminated before)."""

    def sample_next_states(self, obs: Tensor, act: Tensor, num_samples: int, generator: torch.Generator) -> Tensor:
        """m next states from the ensemble Gaussian: (N, o), (N, a) → (m, N, o)."""

    def model(self, obs: Tensor, act: Tensor) -> tuple[Tensor, Tensor]:
        """Every member's mean and log-variance of [Δs, r]: each (E, N, o+1)."""


def paper_hyperparameters(dataset: str) -> tuple[int, float]:
    """Paper §5.1 (H, λ): H=1 for walker2d, else 5; λ=0.5 for medium-replay and halfcheetah-medium, else 5.

    Args: dataset: a name like ``hopper-medium-replay-v2``. Returns: (rollout_length, cql_lambda).
    """
    name = dataset.lower().replace("_", "-")
    horizon = 1 if "walker" in name else 5
    small_lambda = "medium-replay" in name or ("halfcheetah" in name and "medium" in name and "expert" not in name)
    return horizon, 0.5 if small_lambda else 5.0


@dataclass(frozen=True)
class ModelBasedConfig:
    """One DOMAIN / COMBO / MOPO run; ``sac`` holds the agent's SAC hyper-parameters (incl. batch size)."""

    algo: str = "domain"  # "domain" | "combo" | "mopo"
    omega: str | None = None  # "kl" | "ratio" | "uniform"; None → kl (domain) / uniform (combo); unused by mopo
    td_weight: str = "none"  # "none" | "ratio": H2O weights clamp(exp(−ℓ), 1e-45, 1) on model TD errors
    cql_lambda: float = 5.0  # λ of the conservative critic penalty (domain, combo)
    num_random_actions: int = 10  # uniform actions per model state in the LSE
    num_policy_actions: int = 10  # policy actions per model state in the LSE
    kl_samples: int = 10  # m next states drawn from the ensemble per model pair for g(s, a)
    disc_hidden: int = 256  # hidden width of D_sa and D_sas (one layer each)
    disc_lr: float = 3e-4  # Adam learning rate of the discriminators
    disc_noise: float = 0.1  # std of the Gaussian noise on discriminator inputs during training
    disc_batch_size: int = 256  # fresh offline rows and as many model rows per discriminator step
    mopo_penalty: float = 1.0  # c in MOPO's r − c·max_elites ‖σ‖
    rollout_length: int = 5  # H, model steps per rollout
    rollout_every: int = 1000  # gradient steps between rollouts (one at step 0)
    rollout_batch: int = 50_000  # start states per rollout, drawn from the offline data
    model_retain_epochs: int = 5  # model buffer holds rollout_batch · H · this many transitions
    real_ratio: float = 0.5  # fraction of each SAC batch from offline data (1 − f)
    total_steps: int = 1_000_000  # gradient steps
    eval_every: int = 1000  # gradient steps between evaluations (one epoch)
    eval_episodes: int = 10  # deterministic episodes per evaluation
    score_last_evals: int = 5  # final score = mean normalised score of this many last evaluations
    checkpoint_every: int = 10_000  # gradient steps between resume checkpoints
    seed: int = 0  # seeds every RNG of the run
    device: str = "cpu"  # torch device of networks and buffers
    sac: SACConfig = field(default_factory=SACConfig)  # DOMAIN's SAC defaults (deterministic backup)

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        if self.omega is not None and self.omega not in OMEGA_MODES:
            raise ValueError(f"omega must be one of {OMEGA_MODES}, got {self.omega!r}")
        if self.algo == "combo" and self.omega not in (None, "uniform"):
            raise ValueError("COMBO is ω uniform; use algo='domain' for other ω modes")
        if self.td_weight not in TD_WEIGHT_MODES:
            raise ValueError(f"td_weight must be one of {TD_WEIGHT_MODES}, got {self.td_weight!r}")
        if self.algo == "mopo" and self.td_weight != "none":
            raise ValueError("MOPO has no discriminator: td_weight must be 'none'")
        if not 0 < self.num_offline < self.sac.batch_size:
            raise ValueError(f"real_ratio={self.real_ratio} leaves no offline or no model rows in a batch")

    @property
    def omega_mode(self) -> str | None:
        """The resolved ω mode (None for MOPO)."""
        if self.algo == "mopo":
            return None
        return self.omega or ("uniform" if self.algo == "combo" else "kl")

    @property
    def uses_critic_penalty(self) -> bool:
        """DOMAIN and COMBO penalise the critic; MOPO penalises rewards instead."""
        return self.algo != "mopo"

    @property
    def uses_discriminator(self) -> bool:
        """The discriminators are trained when ω or the TD weights need ℓ."""
        return self.omega_mode in ("kl", "ratio") or self.td_weight == "ratio"

    @property
    def num_offline(self) -> int:
        """Offline rows of each SAC batch (the first ones)."""
        return round(self.real_ratio * self.sac.batch_size)

    @property
    def model_buffer_capacity(self) -> int:
        """rollout_batch · H · model_retain_epochs transitions."""
        return self.rollout_batch * self.rollout_length * self.model_retain_epochs

    @classmethod
    def from_dict(cls, values: dict) -> ModelBasedConfig:
        """Inverse of ``dataclasses.asdict``."""
        values = dict(values)
        sac = SACConfig.from_dict(values.pop("sac")) if "sac" in values else SACConfig()
        return cls(**values, sac=sac)


def _concat_batches(first: dict[str, Tensor], second: dict[str, Tensor]) -> dict[str, Tensor]:
    """Row-wise concatenation of two batches with the same keys."""
    return {name: torch.cat([first[name], second[name]]) for name in first}


class ModelBasedAgent(SAC):
    """SAC plus the method's penalty (``extra_critic_penalty`` hook) and, for DOMAIN, the discriminators.

    Args:
        obs_dim, act_dim: sizes of s and a.
        config: the method; ``config.sac`` the SAC part.
        generator: RNG for every initialisation.
        device: where the networks live.
    """

    def __init__(self, obs_dim: int, act_dim: int, config: ModelBasedConfig, generator: torch.Generator,
                 device: torch.device | str = "cpu") -> None:
        super().__init__(obs_dim, act_dim, config.sac, generator, device)
        self.method = config
        self.num_offline = config.num_offline
        self.discriminator = (DynamicsDiscriminator(obs_dim, act_dim, config.disc_hidden, config.disc_lr,
                                                    config.disc_noise, generator, self.device)
                              if config.uses_discriminator else None)

    # ----------------------------------------------------------------------------- one step
    def train_step(self, offline_buffer: ReplayBuffer, model_buffer: ReplayBuffer, model_env: ModelEnvLike,
                   generator: torch.Generator) -> Metrics:
        """Discriminator step, ω / TD weights on the model half, then the SAC update (no host sync).

        Args:
            offline_buffer, model_buffer: sources of the offline and model rows.
            model_env: draws the m next states for g(s, a).
            generator: RNG of every sample in the step.

        Returns: detached scalar metrics.
        """
        batch = self.sample_batch(offline_buffer, model_buffer, generator)  # (B, ·)
        metrics: Metrics = {}
        if self.discriminator is not None:
            size = self.method.disc_batch_size
            metrics.update(self.discriminator.update(offline_buffer.sample(size, generator),
                                                     model_buffer.sample(size, generator), generator))
        weights, weight_metrics = self.batch_weights(batch, model_env, generator)
        batch.update(weights)
        metrics.update(weight_metrics)
        metrics.update(self.update(batch, generator))
        return metrics

    def sample_batch(self, offline_buffer: ReplayBuffer, model_buffer: ReplayBuffer,
                     generator: torch.Generator) -> dict[str, Tensor]:
        """``num_offline`` offline rows, then ``batch_size − num_offline`` model rows. Returns: (B, ·) fields."""
        return _concat_batches(offline_buffer.sample(self.num_offline, generator),
                               model_buffer.sample(self.config.batch_size - self.num_offline, generator))

    @torch.no_grad()
    def batch_weights(self, batch: dict[str, Tensor], model_env: ModelEnvLike,
                      generator: torch.Generator) -> tuple[dict[str, Tensor], Metrics]:
        """ω (B_model,) over the model rows and, with ``td_weight="ratio"``, td_weights (B,).

        Returns: extra batch entries, their metrics.
        """
        model_obs = batch["observations"][self.num_offline:]  # (Bm, o)
        model_act = batch["actions"][self.num_offline:]  # (Bm, a)
        extra: dict[str, Tensor] = {}
        metrics: Metrics = {}
        if self.method.uses_critic_penalty:
            omega, g = self.model_error_omega(model_obs, model_act, model_env, generator)  # (Bm,), (Bm,) | None
            extra["omega"] = omega
            metrics.update(omega_mean=omega.mean(), omega_max=omega.max(), omega_entropy=omega_entropy(omega))
            if g is not None:
                metrics["model_error_mean"] = g.mean()
        if self.method.td_weight == "ratio":
            log_ratio = self.discriminator.log_ratio(model_obs, model_act, batch["next_observations"][self.num_offline:])
            model_weights = torch.exp(-log_ratio).clamp(*RATIO_CLIP)  # (Bm,)
            extra["td_weights"] = torch.cat([model_weights.new_ones(self.num_offline), model_weights])  # (B,)
            metrics["td_weight_mean"] = model_weights.mean()
        return extra, metrics

    @torch.no_grad()
    def model_error_omega(self, obs: Tensor, act: Tensor, model_env: ModelEnvLike,
                          generator: torch.Generator) -> tuple[Tensor, Tensor | None]:
        """ω = g / Σ g from m ensemble next states per pair (SPEC §6 step 4); uniform for COMBO.

        Args: obs (Bm, o), act (Bm, a). Returns: ω (Bm,), g (Bm,) or None when uniform.
        """
        if self.method.omega_mode == "uniform":
            return uniform_omega(obs.shape[0], obs.device), None
        samples = self.method.kl_samples
        next_obs = model_env.sample_next_states(obs, act, samples, generator)  # (m, Bm, o)
        log_ratio = self.discriminator.log_ratio(obs.expand(samples, *obs.shape), act.expand(samples, *act.shape),
                                                 next_obs)  # (m, Bm)
        g = kl_weights(log_ratio) if self.method.omega_mode == "kl" else ratio_weights(log_ratio)  # (Bm,)
        return omega_from_g(g), g

    # ----------------------------------------------------------------------------- SAC hook
    def extra_critic_penalty(self, batch: dict[str, Tensor], q_pred: Tensor,
                             generator: torch.Generator) -> tuple[Tensor, Metrics]:
        """λ·(Σ_i ω_i LSE_k[Q(s_i, a_ik) − log μ] − mean offline Q), summed over critics; 0 for MOPO.

        Args: batch with ``omega`` (Bm,); q_pred (C, B) on the batch; generator for the CQL actions.
        """
        if not self.method.uses_critic_penalty:
            return super().extra_critic_penalty(batch, q_pred, generator)
        q_rand, q_pi, log_prob_pi = self.cql_action_values(batch["observations"][self.num_offline:], generator)
        penalty = weighted_cql_penalty(q_rand, q_pi, log_prob_pi, self.act_dim, batch["omega"],
                                       q_pred[:, :self.num_offline])
        return self.method.cql_lambda * penalty, {"penalty": penalty.detach()}

    def cql_action_values(self, obs: Tensor, generator: torch.Generator) -> tuple[Tensor, Tensor, Tensor]:
        """Both critics at K1 uniform and K2 policy actions per state, in one critic forward.

        Args: obs (Bm, o). Returns: q_rand (C, Bm, K1), q_pi (C, Bm, K2), log_prob_pi (Bm, K2).
        """
        num_random, num_policy = self.method.num_random_actions, self.method.num_policy_actions
        uniform = torch.rand((obs.shape[0], num_random, self.act_dim), generator=generator,
                             device=obs.device) * 2.0 - 1.0  # (Bm, K1, a)
        with torch.no_grad():
            policy_actions, log_prob_pi = self.actor(obs.unsqueeze(1).expand(-1, num_policy, -1), generator)
        q = self.critic(obs.unsqueeze(1), torch.cat([uniform, policy_actions], dim=1))  # (C, Bm, K1+K2)
        return q[..., :num_random], q[..., num_random:], log_prob_pi

    # ----------------------------------------------------------------------------- rollouts
    def rollout_policy(self, generator: torch.Generator) -> RolloutPolicy:
        """The current stochastic policy for model rollouts, drawing its noise from ``generator``."""
        @torch.no_grad()
        def policy(obs: Tensor) -> Tensor:
            return self.actor(obs, generator)[0]  # (N, a)
        return policy

    # ----------------------------------------------------------------------------- state
    def state_dict(self) -> dict[str, object]:
        """SAC state plus dims, the method config and the discriminators (weights_only-safe)."""
        state = super().state_dict()
        state.update(obs_dim=self.obs_dim, act_dim=self.act_dim, method_config=asdict(self.method))
        if self.discriminator is not None:
            state["discriminator"] = self.discriminator.full_state_dict()
        return state

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore everything saved by ``state_dict()``."""
        super().load_state_dict(state)
        if self.discriminator is not None:
            self.discriminator.load_full_state_dict(state["discriminator"])

    def save(self, path: Path) -> None:
        """Atomically write ``state_dict()`` to ``path``."""
        atomic_torch_save(self.state_dict(), Path(path))

    @classmethod
    def load(cls, path: Path, device: torch.device | str = "cpu") -> ModelBasedAgent:
        """An agent rebuilt from a file written by ``save``."""
        state = torch.load(path, weights_only=True, map_location=device)
        config = ModelBasedConfig.from_dict(state["method_config"])
        agent = cls(int(state["obs_dim"]), int(state["act_dim"]), config,
                    torch.Generator(device=device).manual_seed(0), device)
        agent.load_state_dict(state)
        return agent


# --------------------------------------------------------------------------------- buffers and rollouts
def offline_buffer_from(dataset: TransitionBatch, device: torch.device | str) -> ReplayBuffer:
    """The offline dataset as a (never wrapping) ReplayBuffer on ``device``."""
    buffer = ReplayBuffer(len(dataset), dataset.obs_dim, dataset.act_dim, device)
    buffer.add_batch(observations=dataset.observations, actions=dataset.actions, rewards=dataset.rewards,
                     next_observations=dataset.next_observations, terminals=dataset.terminals,
                     timeouts=dataset.timeouts)
    return buffer


@torch.no_grad()
def mopo_penalised_rewards(model_env: ModelEnvLike, obs: Tensor, act: Tensor, rewards: Tensor,
                           penalty_coef: float) -> Tensor:
    """MOPO rewards r − c·max_elites ‖σ‖, one ensemble forward per ``_MOPO_CHUNK`` rows.

    Args: obs (N, o), act (N, a), rewards (N,). Returns: penalised rewards (N,).
    """
    elites = torch.as_tensor(model_env.elites, dtype=torch.long, device=obs.device)  # (M,)
    penalised = [rewards[:0]]
    for start in range(0, obs.shape[0], _MOPO_CHUNK):
        chunk = slice(start, start + _MOPO_CHUNK)
        _, logvar = model_env.model(obs[chunk], act[chunk])  # (E, n, o+1)
        penalised.append(mopo_reward(rewards[chunk], logvar[elites], penalty_coef))  # (n,)
    return torch.cat(penalised)  # (N,)


@torch.no_grad()
def collect_rollouts(agent: ModelBasedAgent, model_env: ModelEnvLike, offline_buffer: ReplayBuffer,
                     model_buffer: ReplayBuffer, generator: torch.Generator) -> Metrics:
    """H-step rollouts of the current policy from random offline states into the model buffer.

    Rows past a termination are dropped (``alive`` mask); MOPO stores penalised rewards.

    Returns: rollout metrics (detached scalars).
    """
    method = agent.method
    starts = torch.randint(0, len(offline_buffer), (method.rollout_batch,), generator=generator,
                           device=offline_buffer.device)  # (N,)
    rollout = model_env.rollout(agent.rollout_policy(generator), offline_buffer.data["observations"][starts],
                                method.rollout_length, generator)
    alive = rollout["alive"].reshape(-1)  # (H·N,)
    rows = {name: rollout[name].flatten(0, 1)[alive]
            for name in ("observations", "actions", "rewards", "next_observations", "terminals")}
    metrics: Metrics = {"rollout_reward_mean": rows["rewards"].float().mean(),
                        "rollout_terminal_rate": rows["terminals"].float().mean()}
    if method.algo == "mopo":
        penalised = mopo_penalised_rewards(model_env, rows["observations"], rows["actions"], rows["rewards"],
                                           method.mopo_penalty)  # (n,)
        metrics["reward_penalty"] = (rows["rewards"] - penalised).mean()
        rows["rewards"] = penalised
    model_buffer.add_batch(**rows, timeouts=torch.zeros_like(rows["terminals"], dtype=torch.bool))
    return metrics


# --------------------------------------------------------------------------------- training loop
@dataclass
class ModelBasedResult:
    """What ``train_offline`` produced (paths inside the workdir)."""

    workdir: Path
    steps: int  # gradient steps done
    eval_log: list[dict]  # one record per evaluation (see ``LOGGED_METRICS``)
    final_score: float | None  # mean normalised score of the last ``score_last_evals`` evaluations
    final_return: float | None  # mean return of the same evaluations
    agent_path: Path  # ``ModelBasedAgent.load`` reads it
    agent: ModelBasedAgent
    model_buffer: ReplayBuffer


@dataclass
class _RunState:
    """Everything a checkpoint holds (offline training has no env state to lose mid-run)."""

    agent: ModelBasedAgent
    offline_buffer: ReplayBuffer
    model_buffer: ReplayBuffer
    torch_rng: torch.Generator
    numpy_rng: np.random.Generator
    python_rng: random.Random
    step: int = 0
    eval_log: list[dict] = field(default_factory=list)
    metric_sums: dict[str, Tensor] = field(default_factory=dict)  # update metrics summed since the last eval
    metric_count: int = 0
    rollout_metrics: dict[str, Tensor] = field(default_factory=dict)  # of the latest rollout
    info: dict = field(default_factory=dict)  # last progress info (floats)


def train_offline(config: ModelBasedConfig, dataset: TransitionBatch, model_env: ModelEnvLike,
                  eval_env_factory: Callable[[], gym.Env] | None, workdir: Path,
                  progress: ProgressCallback | None = None, env_name: str | None = None) -> ModelBasedResult:
    """Train DOMAIN / COMBO / MOPO on ``dataset`` with ``model_env``, resuming from ``workdir`` when possible.

    Args:
        config: the run.
        dataset: offline transitions (start states of rollouts and the offline half of batches).
        model_env: the learned dynamics (on ``config.device``).
        eval_env_factory: builds the true env for evaluation; None skips the episodes (metrics still logged).
        workdir: scratch directory for checkpoint, log and final agent (created).
        progress: called after every step as ``progress(step, total_steps, info)``.
        env_name: env or dataset name for the normalised score (None or the toy: no normalisation).

    Returns: the finished run.
    """
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    state = _initial_state(config, dataset, workdir)
    eval_env = eval_env_factory() if eval_env_factory is not None else None
    _write_eval_log(workdir, state.eval_log)
    while state.step < config.total_steps:
        if state.step % config.rollout_every == 0:
            state.rollout_metrics = collect_rollouts(state.agent, model_env, state.offline_buffer,
                                                     state.model_buffer, state.torch_rng)
        metrics = state.agent.train_step(state.offline_buffer, state.model_buffer, model_env, state.torch_rng)
        _accumulate(state, metrics)
        state.step += 1
        if state.step % config.eval_every == 0:
            _evaluate(config, state, eval_env, env_name, workdir)
        if state.step % config.checkpoint_every == 0:
            _save_checkpoint(config, state, workdir)
        if progress is not None:
            progress(state.step, config.total_steps, state.info)
    return _finish(config, state, workdir)


def _new_state(config: ModelBasedConfig, dataset: TransitionBatch) -> _RunState:
    """Fresh agent, offline and empty model buffers, RNGs seeded from ``config.seed``."""
    device = torch.device(config.device)
    torch_rng = torch.Generator(device=device).manual_seed(config.seed)
    agent = ModelBasedAgent(dataset.obs_dim, dataset.act_dim, config, torch_rng, device)
    return _RunState(
        agent=agent,
        offline_buffer=offline_buffer_from(dataset, device),
        model_buffer=ReplayBuffer(config.model_buffer_capacity, dataset.obs_dim, dataset.act_dim, device),
        torch_rng=torch_rng,
        numpy_rng=np.random.Generator(np.random.PCG64(config.seed)),
        python_rng=random.Random(config.seed),
    )


def _accumulate(state: _RunState, metrics: Metrics) -> None:
    """Add this step's logged metrics to the window sums (tensor adds, no host sync)."""
    for name in LOGGED_METRICS:
        if name in metrics:
            previous = state.metric_sums.get(name)
            state.metric_sums[name] = metrics[name].detach().clone() if previous is None else previous + metrics[name]
    state.metric_count += 1


def _evaluate(config: ModelBasedConfig, state: _RunState, eval_env: gym.Env | None, env_name: str | None,
              workdir: Path) -> None:
    """Deterministic episodes in the true env, one JSONL record, reset of the metric window."""
    returns: list[float] = []
    if eval_env is not None:
        seeds = evaluation_seeds(config.seed, state.step // config.eval_every, config.eval_episodes)
        returns, _ = evaluate_policy(state.agent, eval_env, seeds)
    return_mean = float(np.mean(returns)) if returns else None
    score = normalized_score(env_name, return_mean) if env_name and return_mean is not None else None
    record = {"step": state.step, "return_mean": return_mean,
              "return_std": float(np.std(returns)) if returns else None, "returns": returns,
              "normalized_score": score}
    count = max(state.metric_count, 1)
    record.update({name: float(state.metric_sums[name]) / count if name in state.metric_sums else None
                   for name in LOGGED_METRICS})
    record.update({name: float(value) for name, value in state.rollout_metrics.items()})
    state.eval_log.append(record)
    state.metric_sums, state.metric_count = {}, 0
    state.info.update({k: v for k, v in record.items() if isinstance(v, float)})
    _write_eval_log(workdir, state.eval_log)


def final_scores(eval_log: list[dict], last: int) -> tuple[float | None, float | None]:
    """Mean normalised score and mean return of the last ``last`` evaluations (never the best).

    Returns: (score or None without normalisation, return or None without episodes).
    """
    tail = eval_log[-last:] if last > 0 else []
    scores = [r["normalized_score"] for r in tail if r.get("normalized_score") is not None]
    returns = [r["return_mean"] for r in tail if r.get("return_mean") is not None]
    return (float(np.mean(scores)) if scores else None), (float(np.mean(returns)) if returns else None)


def _finish(config: ModelBasedConfig, state: _RunState, workdir: Path) -> ModelBasedResult:
    """Final checkpoint (so a longer run can continue), agent file and ``result.json``."""
    if state.step % config.checkpoint_every != 0:
        _save_checkpoint(config, state, workdir)
    agent_path = workdir / AGENT_NAME
    state.agent.save(agent_path)
    score, mean_return = final_scores(state.eval_log, config.score_last_evals)
    summary = {"steps": state.step, "config": asdict(config), "final_score": score, "final_return": mean_return,
               "eval_log": EVAL_LOG_NAME, "agent": AGENT_NAME}
    atomic_write_text(json.dumps(summary, indent=2), workdir / RESULT_NAME)
    return ModelBasedResult(workdir, state.step, state.eval_log, score, mean_return, agent_path, state.agent,
                            state.model_buffer)


# --------------------------------------------------------------------------------- checkpoints
def _checkpoint_dict(config: ModelBasedConfig, state: _RunState) -> dict:
    """Plain tensors / ints / floats / lists / dicts (``weights_only``-loadable)."""
    return {
        "format": _CHECKPOINT_FORMAT,
        "config": asdict(config),
        "dataset_size": len(state.offline_buffer),
        "step": state.step,
        "agent": state.agent.state_dict(),
        "model_buffer": state.model_buffer.state_dict(),
        "torch_rng": state.torch_rng.get_state(),
        "numpy_rng": state.numpy_rng.bit_generator.state,
        "python_rng": state.python_rng.getstate(),
        "eval_log": state.eval_log,
        "metric_sums": state.metric_sums,
        "metric_count": state.metric_count,
        "rollout_metrics": state.rollout_metrics,
    }


def _save_checkpoint(config: ModelBasedConfig, state: _RunState, workdir: Path) -> None:
    """Atomically write the full resume state."""
    atomic_torch_save(_checkpoint_dict(config, state), workdir / CHECKPOINT_NAME)


def _initial_state(config: ModelBasedConfig, dataset: TransitionBatch, workdir: Path) -> _RunState:
    """A fresh state, or the one in ``workdir/checkpoint.pt``."""
    state = _new_state(config, dataset)
    path = workdir / CHECKPOINT_NAME
    if not path.exists():
        return state
    saved = torch.load(path, weights_only=True, map_location=state.agent.device)
    _check_resumable(config, saved, len(dataset))
    state.agent.load_state_dict(saved["agent"])
    state.model_buffer.load_state_dict(saved["model_buffer"])
    state.torch_rng.set_state(saved["torch_rng"].cpu())
    state.numpy_rng.bit_generator.state = saved["numpy_rng"]
    state.python_rng.setstate(saved["python_rng"])
    state.step = int(saved["step"])
    state.eval_log = list(saved["eval_log"])
    state.metric_sums, state.metric_count = dict(saved["metric_sums"]), int(saved["metric_count"])
    state.rollout_metrics = dict(saved["rollout_metrics"])
    return state


def _check_resumable(config: ModelBasedConfig, saved: dict, dataset_size: int) -> None:
    """The checkpoint must come from the same run (up to budget fields) and dataset size."""
    check_resumable(saved, asdict(config), _CHECKPOINT_FORMAT, _RESUME_FREE_FIELDS, config.total_steps)
    if int(saved["dataset_size"]) != dataset_size:
        raise StageError(f"checkpoint was written for {saved['dataset_size']} transitions, dataset has {dataset_size}")


def _write_eval_log(workdir: Path, eval_log: list[dict]) -> None:
    """Rewrite ``eval.jsonl`` from the in-memory log (one JSON object per line)."""
    write_jsonl(eval_log, workdir / EVAL_LOG_NAME)
