"""The paired test of ℓ on a trained DOMAIN run (issue 43, item 3; docs/design.md §6.4c): does
the run's log-ratio ℓ(s, a, s′) (paper Eqs. 12–13, bounded to ±4) score the learned model's
next state above the simulator's true one from the same (s, a)?

The run's model buffer is not in its artifact, so the pairs are made again as the trainer makes
them (``model_based_trainer.collect_rollouts``): start states drawn from the run's offline
dataset, the trained policy acting (``agent.rollout_policy``, stochastic), the run's model
stepping (``ModelEnv.rollout``, one random elite per row) for the run's H (``rollout_length``),
rows past a termination dropped. Of those rows, N (``--pairs``) are drawn whose observed
velocities are not at the task's clip (there the simulator cannot know the true state:
``envs/true_dynamics.py``); for each, s′_true is the simulator's step from (s, a) and ŝ′ the
model's. Every draw comes from one ``torch.Generator`` seeded by ``--seed``.

Reported (``--json``: one object):

- ``auc``: P(ℓ(s, a, ŝ′) > ℓ(s, a, s′_true)) over every (model, true) couple of the N pairs,
  ties counted half (the Mann–Whitney U / N²): > 0.5 when ℓ is higher on the model's next
  states, as the method needs; ``auc_ci_delong``: 95 % DeLong interval, its variance that of
  paired samples (the two sides share their (s, a): Var ≈ Var(V10_i + V01_i) / N);
  ``auc_ci_bootstrap``: 95 % percentile interval over ``BOOTSTRAP`` resamples of the pairs
  (both sides resampled together);
- ``paired_win_share``: the share of pairs whose own ŝ′ has the larger ℓ (ties half);
- ``log_ratio.model`` / ``log_ratio.true``: ℓ's mean, 10 / 50 / 90 % quantiles, and the shares
  at the bounds (``share_at_plus4``, ``share_at_minus4``: within ``BOUND_TOL`` of ±4);
- ``true_error``: ‖ŝ′ − s′_true‖₂'s mean and 10 / 50 / 90 % quantiles; ``pairs_by_h``: the
  pairs per rollout step h = 1..H; ``velocity_clip_share``: the rollout rows left out.

Usage: python benchmarks/paired_ell.py --store DIR --run KEY [--pairs 1000] [--seed 0] [--json]
(on the CPU, one thread is enough)

A bad input (an unknown key, a run that is not DOMAIN with discriminators, a dataset with no
simulator) is one line on stderr and exit 2. Seconds on a CPU at N = 1000.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

BOUND = 4.0  # |ℓ| ≤ 4 (discriminator.py)
BOUND_TOL = 1e-3  # ℓ within this of ±4 counts as at the bound
QUANTILES = (0.1, 0.5, 0.9)
BOOTSTRAP = 2000  # resamples of the pairs for the percentile interval
LEVEL = 0.95
POOL_FACTOR = 2  # rollout starts: POOL_FACTOR · ceil(N / H), more while too few rows are kept
MAX_POOL_ROUNDS = 8


class BadInput(Exception):
    """An input the tool cannot measure (one line, exit 2)."""


# ----------------------------------------------------------------------------- statistics
def placements(pos: np.ndarray, neg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """DeLong's structural components: V10_i = P(pos_i > neg) and V01_j = P(pos > neg_j), ties
    counted half (by sorting: O(n log n)).

    Args: pos (m,), neg (n,). Returns: V10 (m,), V01 (n,); each one's mean is the AUC.
    """
    pos, neg = np.asarray(pos, np.float64), np.asarray(neg, np.float64)
    neg_sorted, pos_sorted = np.sort(neg), np.sort(pos)
    below = np.searchsorted(neg_sorted, pos, "left")  # negatives < pos_i
    tied = np.searchsorted(neg_sorted, pos, "right") - below
    v10 = (below + 0.5 * tied) / len(neg)
    above = len(pos) - np.searchsorted(pos_sorted, neg, "right")  # positives > neg_j
    tied = np.searchsorted(pos_sorted, neg, "right") - np.searchsorted(pos_sorted, neg, "left")
    v01 = (above + 0.5 * tied) / len(pos)
    return v10, v01


def auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """P(pos > neg) + ½ P(pos = neg) over every couple: the Mann–Whitney U / (m·n)."""
    return float(placements(pos, neg)[0].mean())


def _normal_quantile(p: float) -> float:
    """Φ⁻¹(p) (by bisection on erf: no scipy needed)."""
    lo, hi = -10.0, 10.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if 0.5 * (1.0 + math.erf(mid / math.sqrt(2.0))) < p:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def delong_interval(
    pos: np.ndarray, neg: np.ndarray, paired: bool = True, level: float = LEVEL
) -> tuple[float, float]:
    """The AUC's normal interval with DeLong's variance, clipped to [0, 1].

    Unpaired: Var = Var(V10)/m + Var(V01)/n. Paired (pos_i and neg_i of one unit, m = n): the
    U-statistic's first-order term is (1/n) Σ_i (V10_i + V01_i − 2·AUC), so Var = Var(V10_i +
    V01_i)/n.
    """
    v10, v01 = placements(pos, neg)
    theta = float(v10.mean())
    if paired:
        if len(v10) != len(v01):
            raise ValueError("paired samples need equal sizes")
        var = float(np.var(v10 + v01, ddof=1)) / len(v10) if len(v10) > 1 else float("nan")
    else:
        var = float(np.var(v10, ddof=1)) / len(v10) + float(np.var(v01, ddof=1)) / len(v01)
    half = _normal_quantile(0.5 + level / 2) * math.sqrt(max(var, 0.0))
    return max(0.0, theta - half), min(1.0, theta + half)


def bootstrap_interval(
    pos: np.ndarray, neg: np.ndarray, rng: np.random.Generator, resamples: int = BOOTSTRAP,
    level: float = LEVEL,
) -> tuple[float, float]:  # fmt: skip
    """Percentile interval of the AUC over resamples of the pair indices (pos_i and neg_i
    together, so the pairing is kept)."""
    n = len(pos)
    values = np.empty(resamples)
    for b in range(resamples):
        index = rng.integers(0, n, n)
        values[b] = auc(pos[index], neg[index])
    lo, hi = np.quantile(values, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def win_share(pos: np.ndarray, neg: np.ndarray) -> float:
    """Share of pairs i with pos_i > neg_i, ties half."""
    pos, neg = np.asarray(pos), np.asarray(neg)
    return float(((pos > neg) + 0.5 * (pos == neg)).mean())


def summary(values: np.ndarray) -> dict[str, float]:
    """Mean and the 10 / 50 / 90 % quantiles."""
    values = np.asarray(values, np.float64)
    quantiles = np.quantile(values, QUANTILES)
    return {
        "mean": float(values.mean()),
        **{f"q{round(100 * q)}": float(v) for q, v in zip(QUANTILES, quantiles)},
    }


def log_ratio_summary(values: np.ndarray) -> dict[str, float]:
    """``summary`` plus the shares at the bounds ±4 (within ``BOUND_TOL``)."""
    values = np.asarray(values, np.float64)
    return {
        **summary(values),
        "share_at_plus4": float((values >= BOUND - BOUND_TOL).mean()),
        "share_at_minus4": float((values <= -BOUND + BOUND_TOL).mean()),
    }


def score(
    ell_model: np.ndarray, ell_true: np.ndarray, error: np.ndarray, seed: int = 0,
    resamples: int = BOOTSTRAP,
) -> dict:  # fmt: skip
    """The paired test's numbers from ℓ on both sides and the true error of N pairs.

    Args: ell_model (N,) ℓ(s, a, ŝ′); ell_true (N,) ℓ(s, a, s′_true); error (N,) ‖ŝ′ − s′_true‖.
    """
    ell_model, ell_true = np.asarray(ell_model, np.float64), np.asarray(ell_true, np.float64)
    if ell_model.shape != ell_true.shape or ell_model.ndim != 1 or len(ell_model) < 2:
        raise ValueError("ell_model and ell_true must be (N,) with N ≥ 2")
    rng = np.random.default_rng(seed)
    return {
        "pairs": len(ell_model),
        "auc": auc(ell_model, ell_true),
        "auc_ci_delong": list(delong_interval(ell_model, ell_true, paired=True)),
        "auc_ci_bootstrap": list(bootstrap_interval(ell_model, ell_true, rng, resamples)),
        "bootstrap_resamples": resamples,
        "paired_win_share": win_share(ell_model, ell_true),
        "log_ratio": {"model": log_ratio_summary(ell_model), "true": log_ratio_summary(ell_true)},
        "true_error": summary(error),
    }


# ----------------------------------------------------------------------------- the run
@dataclass
class Run:
    """A trained DOMAIN run and what its pairs are made from."""

    key: str
    agent: object  # ModelBasedAgent
    model_env: object  # ModelEnv
    start_obs: object  # Tensor (N, o): the offline dataset's observations
    env_name: str
    dataset_key: str
    model_key: str


def has_simulator(env_name: str | None) -> bool:
    """Whether ``env_name`` names a task ``envs/true_dynamics.py`` can step (not the toy)."""
    from domain_pipe.core.errors import UserError
    from domain_pipe.envs.registry import get_env_spec
    from domain_pipe.envs.true_dynamics import VELOCITY_CLIP

    try:
        return env_name is not None and get_env_spec(env_name).name in VELOCITY_CLIP
    except UserError:
        return False


def load_run(store_dir: Path, key: str) -> Run:
    """The train-policy artifact ``key`` (a key, a unique prefix or stage/key) of the store at
    ``store_dir``, its agent, model and dataset. BadInput when it is not a DOMAIN run with
    discriminators on a dataset whose env has a simulator (MuJoCo hopper, halfcheetah,
    walker2d)."""
    from domain_pipe.core.errors import UserError
    from domain_pipe.orchestration.catalog import find
    from domain_pipe.store.store import Store

    if not Path(store_dir).is_dir():
        raise BadInput(f"no store at {store_dir}")
    store = Store(Path(store_dir))
    try:
        ref = find(store, key)
    except UserError as err:
        raise BadInput(str(err)) from None
    if ref.stage != "train-policy":
        raise BadInput(f"{ref.stage}/{ref.key} is not a train-policy run")
    inputs = ref.manifest.get("inputs") or {}
    refs = {}
    for name in ("dataset", "model"):
        source = inputs.get(name) or {}
        found = store.get(source.get("stage", ""), source.get("key", ""))
        if found is None:
            raise BadInput(f"{ref.key}: its {name} input is not in the store {store.root}")
        refs[name] = found
    env_name = (refs["dataset"].manifest.get("dataset") or {}).get("env")
    method = (ref.manifest.get("params") or {}).get("method") or {}
    algo = method.get("algo", "domain")
    if algo != "domain":
        raise BadInput(f"{ref.key} is a {algo} run, not DOMAIN: it has no discriminators")
    if not has_simulator(env_name):
        raise BadInput(
            f"{ref.key}: its dataset's env {env_name!r} has no simulator dynamics "
            "(hopper, halfcheetah, walker2d only)"
        )

    import torch

    from domain_pipe.agents.model_based import ModelBasedAgent
    from domain_pipe.agents.true_error_probe import TrueErrorProbe
    from domain_pipe.data.d4rl import read_d4rl
    from domain_pipe.dynamics.model_env import ModelEnv
    from domain_pipe.dynamics.train import load_model

    device = "cpu"
    agent = ModelBasedAgent.load(ref.file("agent"), device)
    if agent.discriminator is None:
        raise BadInput(f"{ref.key}: a DOMAIN run without discriminators (ω {method.get('omega')})")
    if not TrueErrorProbe.applies(env_name, agent.obs_dim):
        raise BadInput(f"{ref.key}: the agent's observations do not fit {env_name!r}")
    model, elites = load_model(refs["model"].file("model"), device)
    data = read_d4rl(refs["dataset"].file("dataset"))
    start_obs = torch.as_tensor(data.observations, dtype=torch.float32, device=device)
    return Run(
        ref.key,
        agent,
        ModelEnv(model, elites, env_name),
        start_obs,
        env_name,
        refs["dataset"].key,
        refs["model"].key,
    )


def make_pairs(run: Run, num_pairs: int, generator) -> dict:
    """N model transitions (s, a, ŝ′) made as the trainer makes them, away from the velocity
    clip, and their true next states. Returns numpy arrays ``observations``, ``actions``,
    ``model_next``, ``true_next`` (N, ·), ``horizon`` (N,) and the pool's counts."""
    import torch

    from domain_pipe.envs.true_dynamics import SimulatorDynamics

    sim = SimulatorDynamics(run.env_name)
    horizon = run.agent.config.rollout_length
    device = run.start_obs.device
    pools, kept, starts_total = [], 0, 0
    rows_total, clipped_total = 0, 0
    starts = POOL_FACTOR * math.ceil(num_pairs / horizon)
    for _ in range(MAX_POOL_ROUNDS):
        index = torch.randint(
            0, len(run.start_obs), (starts,), generator=generator, device=generator.device
        ).to(device)
        rollout = run.model_env.rollout(
            run.agent.rollout_policy(generator), run.start_obs[index], horizon, generator
        )
        alive = rollout["alive"].reshape(-1)  # (H·n,)
        steps = torch.arange(1, horizon + 1, device=alive.device).repeat_interleave(starts)
        rows = {
            name: rollout[name].flatten(0, 1)[alive].cpu().numpy()
            for name in ("observations", "actions", "next_observations")
        }
        rows["horizon"] = steps[alive].cpu().numpy()
        clipped = sim.velocity_clipped(rows["observations"])
        rows_total, clipped_total = rows_total + len(clipped), clipped_total + int(clipped.sum())
        pools.append({name: value[~clipped] for name, value in rows.items()})
        kept, starts_total = kept + int((~clipped).sum()), starts_total + starts
        if kept >= num_pairs:
            break
    else:
        raise BadInput(
            f"{run.key}: only {kept} usable model transitions from {starts_total} starts"
        )
    pool = {name: np.concatenate([p[name] for p in pools]) for name in pools[0]}
    chosen = torch.randperm(kept, generator=generator, device=generator.device)[:num_pairs]
    chosen = np.sort(chosen.cpu().numpy())
    obs, act = pool["observations"][chosen], pool["actions"][chosen]
    return {
        "observations": obs,
        "actions": act,
        "model_next": pool["next_observations"][chosen],
        "true_next": sim.next_states(obs, act).astype(np.float32),
        "horizon": pool["horizon"][chosen],
        "rollout_starts": starts_total,
        "rollout_rows": rows_total,
        "velocity_clip_share": clipped_total / max(rows_total, 1),
    }


def paired_test(run: Run, num_pairs: int = 1000, seed: int = 0) -> dict:
    """The report of the module docstring for ``run``."""
    import torch

    began = time.perf_counter()
    generator = torch.Generator().manual_seed(seed)
    pairs = make_pairs(run, num_pairs, generator)
    device = run.start_obs.device
    obs, act, model_next, true_next = (
        torch.as_tensor(pairs[name], dtype=torch.float32, device=device)
        for name in ("observations", "actions", "model_next", "true_next")
    )
    disc = run.agent.discriminator
    ell_model = disc.log_ratio(obs, act, model_next).float().cpu().numpy()
    ell_true = disc.log_ratio(obs, act, true_next).float().cpu().numpy()
    error = np.linalg.norm(pairs["model_next"] - pairs["true_next"], axis=-1)
    horizon = run.agent.config.rollout_length
    return {
        "run": run.key,
        "env": run.env_name,
        "dataset": run.dataset_key,
        "model": run.model_key,
        "rollout_length": horizon,
        "seed": seed,
        **score(ell_model, ell_true, error, seed),
        "pairs_by_h": [int((pairs["horizon"] == h).sum()) for h in range(1, horizon + 1)],
        "rollout_starts": pairs["rollout_starts"],
        "rollout_rows": pairs["rollout_rows"],
        "velocity_clip_share": pairs["velocity_clip_share"],
        "seconds": round(time.perf_counter() - began, 2),
    }


# ----------------------------------------------------------------------------- the CLI
def format_report(report: dict) -> str:
    """The report as a few aligned lines."""
    lo, hi = report["auc_ci_delong"]
    blo, bhi = report["auc_ci_bootstrap"]
    lines = [
        f"run {report['run']} ({report['env']}, H={report['rollout_length']}, "
        f"seed {report['seed']}): {report['pairs']} pairs in {report['seconds']} s",
        f"  AUC(ℓ model vs ℓ true)  {report['auc']:.3f}  DeLong [{lo:.3f}, {hi:.3f}]  "
        f"bootstrap [{blo:.3f}, {bhi:.3f}]",
        f"  paired win share        {report['paired_win_share']:.3f}",
    ]
    for side in ("model", "true"):
        s = report["log_ratio"][side]
        lines.append(
            f"  ℓ on {side:<5}  mean {s['mean']:+.3f}  q10 {s['q10']:+.3f}  q50 {s['q50']:+.3f}  "
            f"q90 {s['q90']:+.3f}  at +4 {s['share_at_plus4']:.3f}  "
            f"at -4 {s['share_at_minus4']:.3f}"
        )
    e = report["true_error"]
    lines.append(
        f"  true error ‖ŝ′ − s′‖  mean {e['mean']:.4f}  q10 {e['q10']:.4f}  q50 {e['q50']:.4f}  "
        f"q90 {e['q90']:.4f}"
    )
    lines.append(
        f"  pairs by h {report['pairs_by_h']}; velocity-clipped rows left out "
        f"{report['velocity_clip_share']:.3f}"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from domain_pipe.core.errors import UserError

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--store", type=Path, required=True, help="the artifact store")
    p.add_argument("--run", required=True, help="a train-policy key (or unique prefix)")
    p.add_argument("--pairs", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        if args.pairs < 2:
            raise BadInput(f"--pairs must be at least 2, got {args.pairs}")
        run = load_run(args.store, args.run)
        report = paired_test(run, args.pairs, args.seed)
    except (BadInput, UserError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
