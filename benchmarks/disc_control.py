"""A positive control for ℓ (issue 43): does the discriminator pair rank a model error whose
size is known?

DOMAIN's ℓ = log T̂/T (paper Eqs. 12–13, ``agents/discriminator.py``) is meant to say where the
model is wrong. On MuJoCo the probe (docs/design.md §6.4c) finds Spearman(ℓ, true error) about
0.03–0.07 at the cpu budget; that could be the estimator or the model. This control removes the
model: it trains the very ``DynamicsDiscriminator`` on the very kind of batches (fresh offline rows
and as many "model" rows per step, ``ReplayBuffer.sample`` then ``update``, the order of
``ModelBasedAgent.draw_step``) for as many steps as a DOMAIN run's discriminators get, where the
"model" rows are dataset pairs whose next state carries an injected error of known size:

    s′_model = s′_true + σ · u(s, a) · ε,   ε ~ N(0, I) per row (drawn once, as a buffer holds it),

with σ per dimension (raw units) and u(s, a) = 2·sigmoid(1.7·q(s, a)) ∈ (0, 2), q a fixed random
projection of the standardised (s, a), standardised over the dataset (u is close to uniform on
(0, 2), mean 1, so σ is the typical error per dimension). u varies smoothly across pairs, so the
error can be ranked: each cell reports Spearman(ℓ(s, a, ŝ′), u(s, a)) over held-out model pairs
(``spearman``; u is the error's size up to the constant σ, and it is defined at σ = 0, the null),
Spearman against the realised ‖ŝ′ − s′‖₂ (``spearman_realised``, the statistic of the §6.4c
probe), the held-out AUC of each classifier (D_sa's logit margin on (s, a), D_sas's on
(s, a, s′); model rows positive), and the share of ℓ within 0.01 of its ±4 bound.

Where the model rows' (s, a) come from (``--model-sa``):

- ``data``: the offline pairs themselves (uniform over the training rows). D_sa has nothing to
  learn (AUC 0.5); the control isolates the s′ error.
- ``shifted``: pairs drawn with weight exp(β·p(s, a)), p another fixed random projection
  (decorrelated from q over the dataset), β = ``--shift`` (1.0). In DOMAIN model rows come from
  rollouts, whose (s, a) differ from the data's; that is why D_sa exists and why ℓ must cancel
  it (ℓ = z_sas − z_sa). The held-out model pairs are drawn with the same weights. Each cell
  also reports Spearman of ℓ and of D_sa's margin against p (``spearman_tilt``,
  ``spearman_tilt_sa``): D_sa's follows the shift, ℓ's should not.

Rows: ``--dataset FILE`` (D4RL-layout HDF5, ``read_d4rl``), ``--store DIR --dataset-key KEY`` (a
dataset artifact, key or unique prefix), or ``--synthetic N`` (hopper dims, deterministic smooth
dynamics s′ = s + 0.1·tanh(W [s, a])). ``--holdout`` rows (2000) are kept out of training: the
offline held-out rows (true s′) and the model held-out rows (ŝ′) the metrics are computed on.

Defaults come from ``ModelBasedConfig`` under a ``stages.yaml`` profile (``--profile cpu``): one
discriminator step per gradient step, so ``total_steps`` steps (16000), ``disc_batch_size``
offline + as many model rows (256 + 256), ``disc_lr``; the model buffer holds the profile's
``model_buffer_capacity`` rows (5000 · 5 · 5 = 125000) from the start (a run's buffer fills over
its first rollouts; not modelled). The grid: σ × input noise × raw / standardised inputs
(``disc_normalize``) × hidden width × depth. The engine's classes have one hidden layer each
(``hidden`` is its width); ``--layers 2`` gives both classifiers of a cell two hidden layers of
that width (``deepen``: the same ``DynamicsDiscriminator`` — its loss, noise, residual and
update — with its two nets rebuilt deeper and its Adam over them; a control of the setting the
paper leaves open, not an option of the engine). Every draw comes from a
``torch.Generator`` seeded from ``--seed`` (data split, u, tilt, ε; the cell's initialisation,
batches and noise from seed + 1); nothing touches the global RNG. ``--seed 0,1,2`` runs the grid
once per seed (each cell carries its seed) and the table adds each cell's mean ± sd over seeds: a
single seed's Spearman at σ = 0 spreads with sd 0.09 at 1000 updates (the test's synthetic rows)
and 0.24 at the cpu budget (smoke hopper-random), far wider than 1/√n (ℓ is a smooth function of
(s, a), so its chance correlation with u has few degrees of freedom): weak cells need seeds. Cost:
30–160 s a cell (35 s when the 2-core machine was quiet) at the cpu budget and hidden 256 on one
core, so the default grid (72 cells) is 0.6–3 hours a seed; ``--quick`` is 3 cells of 1000
updates. With ``--json FILE`` each finished cell is also appended to ``FILE.cells.jsonl``
(removed once FILE is written), so a grid cut short keeps what it measured.

Usage: python benchmarks/disc_control.py (--dataset FILE | --store DIR --dataset-key KEY |
       --synthetic N) [--model-sa data|shifted] [--sigmas 0,0.03,0.1,0.3,1,3]
       [--noises 0,0.01,0.1] [--normalize raw,std] [--hidden 64,256] [--layers 1,2]
       [--steps N] [--batch N]
       [--holdout N] [--seed S[,S…]] [--profile cpu] [--quick] [--threads N] [--json [FILE]]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch
import yaml

from domain_pipe.agents.diagnostics import spearman
from domain_pipe.agents.discriminator import (
    MODEL,
    OFFLINE,
    DynamicsDiscriminator,
    discriminator_input_stats,
    hidden_mlp,
)
from domain_pipe.agents.model_based_config import ModelBasedConfig
from domain_pipe.agents.replay import ReplayBuffer

GRAPH = Path(__file__).resolve().parents[1] / "stages.yaml"
SIGMAS = (0.0, 0.03, 0.1, 0.3, 1.0, 3.0)
NOISES = (0.0, 0.01, 0.1)
NORMALIZE = ("raw", "std")
HIDDEN = (64, 256)
LAYERS = (1,)  # hidden layers per classifier: the engine's one; --layers 1,2 adds the deeper
QUICK = {
    "sigmas": (0.0, 0.3, 3.0),
    "noises": (0.1,),
    "normalize": ("raw",),
    "hidden": (64,),
    "layers": (1,),
}
QUICK_STEPS = 1000
BOUND, BOUND_TOL = 4.0, 0.01  # |ℓ| ≤ 4; "at the bound": |ℓ| ≥ 3.99
U_SLOPE = 1.7  # u = 2·sigmoid(1.7 q): logistic ≈ normal CDF, so u is close to uniform on (0, 2)
SYN_OBS, SYN_ACT = 11, 3  # hopper


# ----------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class Budget:
    """What a DOMAIN run of a profile gives its discriminators."""

    steps: int  # discriminator updates = gradient steps (one per step)
    batch: int  # offline rows per update, and as many model rows
    lr: float
    model_rows: int  # the model buffer's capacity


def profile_budget(profile: str = "cpu", graph: Path = GRAPH) -> Budget:
    """``ModelBasedConfig`` under ``stages.yaml``'s train-policy ``method`` params of ``profile``
    (``paper``: the dataclass defaults)."""
    params = yaml.safe_load(Path(graph).read_text(encoding="utf-8"))
    stage = (params.get("stages", {}).get("train-policy") or {}).get("params") or {}
    method = (stage.get(profile) or {}).get("method", {})
    known = {f.name for f in fields(ModelBasedConfig)} - {"sac"}
    config = ModelBasedConfig(**{k: v for k, v in method.items() if k in known})
    return Budget(
        config.total_steps, config.disc_batch_size, config.disc_lr, config.model_buffer_capacity
    )


# ----------------------------------------------------------------------------- data
def synthetic_rows(n: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
    """``n`` rows of hopper dims: s ~ N(0, I), a ~ U(−1, 1), s′ = s + 0.1·tanh(W [s, a]) with a
    fixed W from ``generator`` (deterministic dynamics, as MuJoCo's). Returns (n, ·) float32."""
    obs = torch.randn(n, SYN_OBS, generator=generator)
    act = torch.rand(n, SYN_ACT, generator=generator) * 2 - 1
    weight = torch.randn(SYN_OBS + SYN_ACT, SYN_OBS, generator=generator) / math.sqrt(SYN_OBS)
    next_obs = obs + 0.1 * torch.tanh(torch.cat([obs, act], dim=-1) @ weight)
    return {"observations": obs, "actions": act, "next_observations": next_obs}


def load_rows(options: argparse.Namespace) -> tuple[dict[str, torch.Tensor], str]:
    """The offline rows of ``--dataset`` / ``--store --dataset-key`` / ``--synthetic`` and a
    label of their source."""
    if options.synthetic:
        generator = torch.Generator().manual_seed(options.seeds[0] + 7919)
        return synthetic_rows(options.synthetic, generator), f"synthetic:{options.synthetic}"
    from domain_pipe.data.d4rl import read_d4rl

    if options.store:
        from domain_pipe.orchestration.catalog import find
        from domain_pipe.store.store import Store

        ref = find(Store(Path(options.store)), options.dataset_key)
        # the artifact and, where its manifest names them, the data's env and level
        data = ref.manifest.get("dataset") or {}
        named = f" ({data['env']}-{data['level']})" if {"env", "level"} <= set(data) else ""
        path, label = ref.file("dataset"), f"{ref.stage}/{ref.key}{named}"
    else:
        path, label = Path(options.dataset), str(options.dataset)
    batch = read_d4rl(path)
    rows = {
        name: torch.as_tensor(np.asarray(getattr(batch, name), np.float32))
        for name in ("observations", "actions", "next_observations")
    }
    return rows, label


def _standardised(x: torch.Tensor) -> torch.Tensor:
    return (x - x.mean(dim=0)) / x.std(dim=0, correction=0).clamp_min(1e-6)


@dataclass
class Control:
    """One seed's fixed parts: the split, u, the model pairs' sampling weights, ε."""

    rows: dict[str, torch.Tensor]  # (N, ·) every offline row
    train: torch.Tensor  # (T,) row indices of the offline buffer
    model_index: torch.Tensor  # (M,) row indices (into rows) of the model buffer's pairs
    model_eps: torch.Tensor  # (M, o) ε of each model buffer row
    eval_offline: torch.Tensor  # (H,) held-out row indices (true s′)
    eval_model: torch.Tensor  # (H,) held-out row indices of the model eval pairs
    eval_eps: torch.Tensor  # (H, o)
    u: torch.Tensor  # (N,) the error's size per pair, in (0, 2)
    tilt: torch.Tensor  # (N,) p(s, a), the projection the shifted pairs are drawn by
    tilt_u_corr: float  # Pearson(p, q) over the rows after decorrelation (0 up to rounding)


def build_control(
    rows: dict[str, torch.Tensor],
    model_sa: str,
    seed: int,
    holdout: int,
    model_rows: int,
    shift: float = 1.0,
) -> Control:
    """The split, u and the model pairs of seed ``seed`` (one generator, fixed order of draws)."""
    generator = torch.Generator().manual_seed(seed)
    n, obs_dim = rows["observations"].shape
    if not 0 < holdout < n // 2:
        raise SystemExit(f"error: --holdout {holdout} must be in (0, {n // 2}) for {n} rows")
    order = torch.randperm(n, generator=generator)
    held, train = order[:holdout], order[holdout:]
    z = _standardised(torch.cat([rows["observations"], rows["actions"]], dim=-1).double())
    q, p = (z @ torch.randn(z.shape[1], 2, generator=generator, dtype=torch.float64)).unbind(-1)
    p, q = _standardised(p[:, None])[:, 0], _standardised(q[:, None])[:, 0]
    q = _standardised((q - (q * p).mean() * p)[:, None])[:, 0]  # decorrelated from the tilt
    u = (2 * torch.sigmoid(U_SLOPE * q)).float()
    weight = torch.exp(shift * p) if model_sa == "shifted" else torch.ones(n, dtype=torch.float64)

    def draw(pool: torch.Tensor, count: int) -> torch.Tensor:
        picks = torch.multinomial(weight[pool], count, replacement=True, generator=generator)
        return pool[picks]

    model_index = draw(train, model_rows)
    model_eps = torch.randn(model_rows, obs_dim, generator=generator)
    eval_model = held if model_sa == "data" else draw(held, holdout)
    eval_eps = torch.randn(holdout, obs_dim, generator=generator)
    corr = float((p * q).mean())
    return Control(
        rows, train, model_index, model_eps, held, eval_model, eval_eps, u, p.float(), corr
    )


def _buffer(obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor) -> ReplayBuffer:
    buffer = ReplayBuffer(len(obs), obs.shape[1], act.shape[1])
    zeros = torch.zeros(len(obs))
    buffer.add_batch(
        observations=obs,
        actions=act,
        rewards=zeros,
        next_observations=next_obs,
        terminals=zeros.bool(),
        timeouts=zeros.bool(),
    )
    return buffer


def model_rows_of(
    control: Control, index: torch.Tensor, eps: torch.Tensor, sigma: float
) -> tuple[torch.Tensor, ...]:
    """(s, a, s′ + σ·u(s, a)·ε) of the pairs ``index``."""
    r = control.rows
    next_obs = r["next_observations"][index] + sigma * control.u[index, None] * eps
    return r["observations"][index], r["actions"][index], next_obs


# ----------------------------------------------------------------------------- one cell
def auc(positive: torch.Tensor, negative: torch.Tensor) -> float:
    """P(score of a positive > a negative's) + ½ P(tie) (Mann–Whitney, average ranks)."""
    scores = torch.cat([positive, negative]).double().numpy()
    _, inverse, counts = np.unique(scores, return_inverse=True, return_counts=True)
    ranks = (np.cumsum(counts) - counts + (counts + 1) / 2.0)[inverse.reshape(-1)]
    n1, n0 = len(positive), len(negative)
    return float((ranks[:n1].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def _number(x: float) -> float | None:
    """``x``, or None where it is undefined (nan: JSON has no nan)."""
    return None if math.isnan(x) else x


@dataclass(frozen=True)
class Cell:
    sigma: float
    noise: float
    normalize: str  # "raw" | "std"
    hidden: int  # width of each hidden layer
    layers: int = 1  # hidden layers per classifier (the engine's: 1)


def deepen(
    disc: DynamicsDiscriminator, hidden: int, layers: int, lr: float, generator: torch.Generator
) -> None:
    """Rebuild ``disc``'s D_sa and D_sas with ``layers`` hidden layers of ``hidden`` units and
    its Adam over them; everything else (inputs, noise, residual logits, loss) stays the class's.
    The engine's ``disc_layers`` builds the same networks with fewer draws (no one-layer pair
    first); the grid keeps this order so that its committed JSON reruns to the digit."""
    obs_dim, act_dim = disc.obs_dim, disc.act_dim
    disc.sa_net = hidden_mlp(obs_dim + act_dim, hidden, layers, generator=generator)
    disc.sas_net = hidden_mlp(2 * obs_dim + act_dim, hidden, layers, generator=generator)
    disc.optimizer = torch.optim.Adam(disc.parameters(), lr=lr, fused=True)


def run_cell(
    control: Control, cell: Cell, budget: Budget, seed: int, precision: str = "fp32"
) -> dict:
    """Train one discriminator pair for ``budget.steps`` updates and measure it on held-out pairs.

    Returns: the cell's fields, spearman, spearman_realised, auc_sa, auc_sas, bound_share,
    ell_model_mean, ell_offline_mean, train accuracies of the last step, seconds.
    """
    start = time.perf_counter()
    r, train = control.rows, control.train
    offline = _buffer(r["observations"][train], r["actions"][train], r["next_observations"][train])
    model = _buffer(*model_rows_of(control, control.model_index, control.model_eps, cell.sigma))
    stats = (
        discriminator_input_stats(
            r["observations"][train], r["actions"][train], r["next_observations"][train]
        )
        if cell.normalize == "std"
        else (None, None)
    )
    generator = torch.Generator().manual_seed(seed)
    obs_dim, act_dim = r["observations"].shape[1], r["actions"].shape[1]
    disc = DynamicsDiscriminator(
        obs_dim,
        act_dim,
        cell.hidden,
        budget.lr,
        cell.noise,
        generator=generator,
        input_mean=stats[0],
        input_std=stats[1],
        precision=precision,
    )
    if cell.layers != 1:
        deepen(disc, cell.hidden, cell.layers, budget.lr, generator)
    metrics: dict = {}
    for _ in range(budget.steps):  # ModelBasedAgent.draw_step's order: offline, model, noise
        offline_rows = offline.sample(budget.batch, generator)
        model_rows = model.sample(budget.batch, generator)
        metrics = disc.update(offline_rows, model_rows, generator)
    held = control.eval_offline
    off_sa = (r["observations"][held], r["actions"][held])
    mod = model_rows_of(control, control.eval_model, control.eval_eps, cell.sigma)
    with torch.no_grad():
        z_sa_off, z_sas_off = disc.logits(*off_sa, r["next_observations"][held])
        z_sa_mod, z_sas_mod = disc.logits(*mod)
        ell = disc.log_ratio(*mod)  # (H,)
        ell_offline = disc.log_ratio(*off_sa, r["next_observations"][held])
    margin = lambda z: z[:, MODEL] - z[:, OFFLINE]  # noqa: E731
    u = control.u[control.eval_model]
    realised = (mod[2] - r["next_observations"][control.eval_model]).norm(dim=-1)
    return {
        **asdict(cell),
        "spearman": _number(spearman(ell, u)),
        "spearman_realised": _number(spearman(ell, realised)) if cell.sigma > 0 else None,
        # ℓ against the shift's projection: D_sa's margin follows it, ℓ should not
        "spearman_tilt": _number(spearman(ell, control.tilt[control.eval_model])),
        "spearman_tilt_sa": _number(spearman(margin(z_sa_mod), control.tilt[control.eval_model])),
        "auc_sa": auc(margin(z_sa_mod), margin(z_sa_off)),
        "auc_sas": auc(margin(z_sas_mod), margin(z_sas_off)),
        "bound_share": float((ell.abs() >= BOUND - BOUND_TOL).float().mean()),
        "ell_model_mean": float(ell.mean()),
        "ell_offline_mean": float(ell_offline.mean()),
        "train_accuracy_sa": float(metrics["disc_accuracy_sa"]),  # the last step's batch
        "train_accuracy_sas": float(metrics["disc_accuracy"]),
        "seconds": round(time.perf_counter() - start, 2),
    }


# ----------------------------------------------------------------------------- the grid
def run_grid(
    rows: dict[str, torch.Tensor], options: argparse.Namespace, budget: Budget, progress=None
) -> dict:
    """Every cell of the grid on each seed's control. Returns the report (settings, data, cells:
    seed-major, each with its ``seed``)."""
    cells = [
        Cell(sigma, noise, normalize, hidden, layers)
        for layers in options.layers
        for hidden in options.hidden
        for normalize in options.normalize
        for noise in options.noises
        for sigma in options.sigmas
    ]
    results, corrs = [], []
    for seed in options.seeds:
        control = build_control(
            rows, options.model_sa, seed, options.holdout, budget.model_rows, options.shift
        )
        corrs.append(control.tilt_u_corr)
        for cell in cells:
            results.append(
                {"seed": seed, **run_cell(control, cell, budget, seed + 1, options.precision)}
            )
            if progress:
                progress(len(results), len(cells) * len(options.seeds), results[-1])
    sa = torch.cat([rows["observations"], rows["actions"]], dim=-1)
    report = {
        "settings": {
            "model_sa": options.model_sa,
            "shift": options.shift if options.model_sa == "shifted" else None,
            "seeds": list(options.seeds),
            "profile": options.profile,
            "steps": budget.steps,
            "batch": budget.batch,
            "lr": budget.lr,
            "model_rows": budget.model_rows,
            "holdout": options.holdout,
            "precision": options.precision,
            "threads": torch.get_num_threads(),
        },
        "data": {
            "source": options.source,
            "rows": len(rows["observations"]),
            "obs_dim": rows["observations"].shape[1],
            "act_dim": rows["actions"].shape[1],
            "next_obs_std_median": float(rows["next_observations"].std(dim=0).median()),
            "sa_std_median": float(sa.std(dim=0).median()),
            "tilt_u_corr": max(corrs, key=abs),  # Pearson(p, q) over the rows: 0 by construction
        },
        "cells": results,
    }
    report["summary"] = summary(report)  # per cell over seeds
    return report


def _fmt(x: float, spec: str = "+.2f") -> str:
    return "-" if x is None else format(x, spec)


CELL_KEYS = ("layers", "hidden", "normalize", "noise", "sigma")


def _cell_key(cell: dict) -> tuple:
    """A cell's grid coordinates (files written before ``layers`` existed are one-layer)."""
    return tuple(cell.get(k, 1) if k == "layers" else cell[k] for k in CELL_KEYS)


def summary(report: dict) -> list[dict]:
    """Per cell of the grid (over seeds): n, mean and sample sd of spearman, mean AUCs and
    bound share (a cell whose spearman is undefined on a seed counts the others)."""
    groups: dict[tuple, list[dict]] = {}
    for c in report["cells"]:
        groups.setdefault(_cell_key(c), []).append(c)
    out = []
    for key, cells in groups.items():
        values = [c["spearman"] for c in cells if c["spearman"] is not None]
        out.append(
            {
                **dict(zip(CELL_KEYS, key)),
                "n": len(values),
                "spearman_mean": float(np.mean(values)) if values else None,
                "spearman_sd": float(np.std(values, ddof=1)) if len(values) > 1 else None,
                **{
                    f"{name}_mean": float(np.mean([c[name] for c in cells]))
                    for name in ("auc_sa", "auc_sas", "bound_share")
                },
            }
        )
    return out


def table(report: dict) -> str:
    """The cells as a text table, a header line of the settings first; with several seeds a
    seed column, then each cell's mean ± sd over seeds."""
    s, d = report["settings"], report["data"]
    seeded = len(s["seeds"]) > 1
    lines = [
        f"control of ℓ: {d['source']} ({d['rows']} rows, o={d['obs_dim']}, a={d['act_dim']}, "
        f"median std of s′ {d['next_obs_std_median']:.3g}); model-sa {s['model_sa']}"
        + (f" (shift {s['shift']})" if s["shift"] is not None else "")
        + f"; {s['steps']} steps of {s['batch']} + {s['batch']} rows, lr {s['lr']:g}, "
        f"{s['model_rows']} model rows, {s['holdout']} held-out pairs, "
        f"seed {','.join(map(str, s['seeds']))}",
        ("seed " if seeded else "")
        + f"{'layers':>6} {'hidden':>6} {'inputs':>6} {'noise':>5} {'sigma':>5}  {'spearman':>8} "
        f"{'sp_real':>7} {'auc_sa':>6} {'auc_sas':>7} {'at±4':>5} {'ℓ_model':>7} "
        f"{'ℓ_off':>6} {'s':>5}",
    ]
    for c in report["cells"]:
        lines.append(
            (f"{c['seed']:>4} " if seeded else "")
            + f"{c.get('layers', 1):>6} {c['hidden']:>6} {c['normalize']:>6} {c['noise']:>5g} "
            f"{c['sigma']:>5g}  {_fmt(c['spearman']):>8} {_fmt(c['spearman_realised']):>7} "
            f"{_fmt(c['auc_sa'], '.3f'):>6} {_fmt(c['auc_sas'], '.3f'):>7} "
            f"{c['bound_share']:>5.2f} {_fmt(c['ell_model_mean']):>7} "
            f"{_fmt(c['ell_offline_mean']):>6} {c['seconds']:>5.0f}"
        )
    if seeded:
        lines.append("over seeds: spearman mean ± sd (n), mean auc_sa, auc_sas, at±4")
        for c in summary(report):
            sd = "" if c["spearman_sd"] is None else f" ± {c['spearman_sd']:.2f}"
            lines.append(
                f"{c['layers']:>6} {c['hidden']:>6} {c['normalize']:>6} {c['noise']:>5g} "
                f"{c['sigma']:>5g}  {_fmt(c['spearman_mean'])}{sd} ({c['n']})  "
                f"{c['auc_sa_mean']:.3f} {c['auc_sas_mean']:.3f} {c['bound_share_mean']:.2f}"
            )
    return "\n".join(lines)


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(x) for x in text.split(",") if x.strip())


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(x) for x in text.split(",") if x.strip())


def _choices(allowed: tuple[str, ...]):
    def parse(text: str) -> tuple[str, ...]:
        values = tuple(x.strip() for x in text.split(",") if x.strip())
        if not values or set(values) - set(allowed):
            raise argparse.ArgumentTypeError(f"choose from {','.join(allowed)}, got {text!r}")
        return values

    return parse


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--dataset", help="a D4RL-layout HDF5 file")
    source.add_argument("--store", help="an artifact store (with --dataset-key)")
    source.add_argument("--synthetic", type=int, help="N synthetic rows of hopper dims")
    parser.add_argument("--dataset-key", help="a dataset artifact's key (or unique prefix)")
    parser.add_argument("--model-sa", choices=("data", "shifted"), default="data")
    parser.add_argument("--shift", type=float, default=1.0, help="β of the shifted pairs")
    parser.add_argument("--sigmas", type=_floats, default=None, help=f"default {SIGMAS}")
    parser.add_argument("--noises", type=_floats, default=None, help=f"default {NOISES}")
    parser.add_argument("--normalize", type=_choices(NORMALIZE), default=None)
    parser.add_argument("--hidden", type=_ints, default=None, help=f"default {HIDDEN}")
    parser.add_argument(
        "--layers", type=_ints, default=None, help=f"hidden layers per classifier, default {LAYERS}"
    )
    parser.add_argument("--profile", default="cpu", help="the stages.yaml profile's budget")
    parser.add_argument("--steps", type=int, default=None, help="updates per cell")
    parser.add_argument("--batch", type=int, default=None, help="offline (= model) rows per step")
    parser.add_argument("--model-rows", type=int, default=None, help="model buffer rows")
    parser.add_argument("--holdout", type=int, default=2000, help="held-out pairs")
    parser.add_argument(
        "--seed", type=_ints, dest="seeds", default=(0,), help="seed, or seeds: 0,1,2"
    )
    parser.add_argument("--precision", choices=("fp32", "bf16"), default="fp32")
    parser.add_argument("--quick", action="store_true", help=f"tiny grid, {QUICK_STEPS} steps")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    parser.add_argument(
        "--json", nargs="?", const="-", default=None, help="write JSON (to FILE, or stdout)"
    )
    options = parser.parse_args(argv)
    if options.store and not options.dataset_key:
        parser.error("--store needs --dataset-key")
    for name, default in (
        ("sigmas", SIGMAS),
        ("noises", NOISES),
        ("normalize", NORMALIZE),
        ("hidden", HIDDEN),
        ("layers", LAYERS),
    ):
        if getattr(options, name) is None:
            setattr(options, name, QUICK[name] if options.quick else default)
    if options.quick and options.steps is None:
        options.steps = QUICK_STEPS
    for name in ("steps", "batch", "model_rows"):
        if getattr(options, name) is not None and getattr(options, name) <= 0:
            parser.error(f"--{name.replace('_', '-')} must be > 0")
    if min(options.layers) < 1:
        parser.error("--layers must be >= 1")
    return options


def budget_of(options: argparse.Namespace) -> Budget:
    """The profile's budget with ``--steps`` / ``--batch`` / ``--model-rows`` over it."""
    budget = profile_budget(options.profile)
    changes = {
        name: value
        for name, value in (
            ("steps", options.steps),
            ("batch", options.batch),
            ("model_rows", options.model_rows),
        )
        if value is not None
    }
    return replace(budget, **changes)


def main(argv: list[str] | None = None) -> dict:
    options = parse_args(argv)
    if options.threads:
        torch.set_num_threads(options.threads)
    from domain_pipe.core.errors import UserError

    try:
        rows, options.source = load_rows(options)
    except UserError as error:  # an unknown key, an unreadable file: one line, exit 1
        raise SystemExit(f"error: {error}") from None
    budget = budget_of(options)
    # each finished cell as a line beside the JSON file, so a grid cut short keeps its cells
    partial = Path(f"{options.json}.cells.jsonl") if options.json not in (None, "-") else None
    if partial:
        partial.write_text("", encoding="utf-8")

    def progress(done: int, total: int, cell: dict) -> None:
        if partial:
            with partial.open("a", encoding="utf-8") as out:
                out.write(json.dumps(cell) + "\n")
        print(
            f"[{done}/{total}] layers {cell['layers']} hidden {cell['hidden']} "
            f"{cell['normalize']} noise "
            f"{cell['noise']:g} sigma {cell['sigma']:g}: spearman {_fmt(cell['spearman'])} "
            f"({cell['seconds']:.0f} s)",
            file=sys.stderr,
        )

    report = run_grid(rows, options, budget, progress)
    if options.json == "-":
        print(json.dumps(report, indent=2))
    else:
        print(table(report))
        if options.json:
            Path(options.json).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
            partial.unlink()
    return report


if __name__ == "__main__":
    main()
