"""Stage ``toy-ablation``: which reading of the paper reproduces its toy claims, with seeds
enough to say so (or to say it cannot be said).

Inputs ``run_<variant>-s<seed>``: train-policy runs on the toy data and model, several seeds per
variant (DOMAIN with ``omega_at`` state / action / batch / factored, ``omega`` kl / kl3 /
ratio, normalised discriminators, the deterministic backup; the uniform-ω controls; COMBO as
published; a λ = 0 control). Per run, at s = 0 over an action grid (min of the twin critics):

- ``q_accurate`` / ``q_inaccurate``: mean Q over the actions where the *model's measured* error
  |model mean − true mean| is in the lowest / highest ``accurate_fraction`` of the grid (the
  split is by error, not by |a|); ``selective`` = q_accurate − q_inaccurate: how much more the
  penalty pushes down where the model is wrong;
- ``argmax_a``: argmax_a Q(0, a), and whether it lies inside the behaviour region;
- with a discriminator: Spearman(ℓ̄, true model error) overall, in support (|a| < 0.35) and out
  of it, and the share of pairs at the 1e-45 floor under kl and kl3 (``agents/diagnostics.py``).

Per variant: mean and std (ddof = 1) over seeds; against the baseline with the same backup,
Welch's t interval of the difference of means at ``level`` (``report/stats.py:
difference_interval``; its coverage holds at 2–5 seeds, where the percentile bootstrap used
before issue 33 did not); ``comparisons`` in ``claims.json`` says how many were made. The
baseline is COMBO's penalty on DOMAIN's engine (ω uniform at state, model states, no π(·|s′)
actions; ``is_baseline``), so a verdict measures the reading and ω alone. A claim "holds"
when the interval lies above 0, "does not hold" when below, else "inconclusive".
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from domain_pipe.core.errors import UserError
from domain_pipe.data.checks import require_fraction, require_nonnegative, require_positive
from domain_pipe.data.d4rl import read_d4rl
from domain_pipe.report.stats import difference_interval, verdict
from domain_pipe.stages.plot_toy_model import toy_model_table
from domain_pipe.store.stage import RunContext, StageResult, StageSpec

if TYPE_CHECKING:  # torch and pandas: imported where the ablation runs
    import pandas as pd
    import torch

    from domain_pipe.agents.model_based import ModelBasedAgent

RUN = re.compile(r"^run_(?P<variant>.+)-s(?P<seed>\d+)$")


@dataclass(frozen=True)
class ToyAblationParams:
    grid: int = 201  # actions over [-1, 1] where Q(0, a) and the model error are evaluated
    behaviour_halfwidth: float = 0.35  # |a| below this is in the behaviour support (its std)
    accurate_fraction: float = 0.3  # share of grid actions with the lowest (highest) model error
    level: float = 0.95  # two-sided level of the verdicts' Welch t intervals
    disc_states: int = 200  # offline states in the discriminator diagnostics
    disc_actions: int = 41  # grid actions per state in the discriminator diagnostics
    kl_samples: int = 10  # model next states per pair in the diagnostics (m)
    seed: int = 0  # seeds the diagnostics' model samples

    def __post_init__(self) -> None:
        require_positive(self, "grid", "behaviour_halfwidth", "disc_states")
        require_positive(self, "disc_actions", "kl_samples")
        require_fraction(self, "accurate_fraction", high_open=False)
        require_fraction(self, "level")
        require_nonnegative(self, "seed")


def _runs(ctx: RunContext) -> list[tuple[str, int, ModelBasedAgent]]:
    """(variant, seed, agent) per ``run_*`` input."""
    from domain_pipe.agents.model_based import ModelBasedAgent

    out = []
    for name in sorted(n for n in ctx.inputs if n.startswith("run_")):
        match = RUN.match(name)
        if match is None:
            raise UserError(f"toy-ablation: input {name!r} is not run_<variant>-s<seed>")
        agent = ModelBasedAgent.load(ctx.inputs[name].file("agent"))
        out.append((match["variant"], int(match["seed"]), agent))
    return out


def _run_row(agent: ModelBasedAgent, grid: torch.Tensor, masks: dict, halfwidth: float) -> dict:
    import torch

    with torch.no_grad():
        q = agent.critic(torch.zeros_like(grid), grid).min(dim=0).values.numpy()  # (G,)
    argmax = float(grid[int(np.argmax(q)), 0])
    method = agent.config
    return {
        "algo": method.algo,
        "omega": method.omega_mode or "none",
        "omega_at": method.omega_at_mode,
        "penalty_states": method.penalty_states,
        "next_actions": method.num_next_actions,
        "cql_lambda": method.cql_lambda,
        "backup": "entropy" if method.sac.backup_entropy else "deterministic",
        "disc_normalize": method.disc_normalize,
        "q_accurate": float(q[masks["accurate"]].mean()),
        "q_inaccurate": float(q[masks["inaccurate"]].mean()),
        "selective": float(q[masks["accurate"]].mean() - q[masks["inaccurate"]].mean()),
        "q_in_support": float(q[masks["support"]].mean()),
        "argmax_a": argmax,
        "argmax_inside": abs(argmax) < halfwidth,
    }


def _disc_report(agent, model_env, states, params, generator) -> dict:
    import torch

    from domain_pipe.agents.diagnostics import toy_discriminator_report

    if agent.discriminator is None:
        return {}
    actions = torch.linspace(-1, 1, params.disc_actions).unsqueeze(-1)  # (A, 1)
    pairs_s = states.repeat_interleave(params.disc_actions, dim=0)  # (N·A, 1)
    pairs_a = actions.repeat(states.shape[0], 1)  # (N·A, 1)
    report = toy_discriminator_report(
        agent, model_env, pairs_s, pairs_a, generator, params.kl_samples, params.behaviour_halfwidth
    )
    keep = ("spearman", "spearman_in_support", "spearman_out_of_support", "floor_share_kl")
    return {k: report[k] for k in (*keep, "floor_share_k3", "log_ratio_mean")}


METRICS = ("q_accurate", "selective", "argmax_a", "q_in_support")
DISC_METRICS = ("spearman", "spearman_in_support", "spearman_out_of_support")


def summarise(rows: pd.DataFrame, params: ToyAblationParams) -> tuple[pd.DataFrame, dict]:
    """Per-variant mean / std (ddof 1) and, against the same-backup baseline, the claims."""
    import pandas as pd

    summary, claims = [], {}
    for variant, runs in rows.groupby("variant", sort=False):
        entry = {"variant": variant, "seeds": len(runs), **runs.iloc[0][list(_CONFIG)].to_dict()}
        for metric in (*METRICS, *DISC_METRICS, "floor_share_kl", "floor_share_k3"):
            if metric in runs and runs[metric].notna().any():
                entry[f"{metric}_mean"] = float(runs[metric].mean())
                entry[f"{metric}_std"] = float(runs[metric].std(ddof=1))
        entry["argmax_inside_share"] = float(runs["argmax_inside"].mean())
        summary.append(entry)
        baseline = rows[is_baseline(rows) & (rows["backup"] == entry["backup"])]
        if is_baseline(runs).all() or baseline.empty:
            continue
        claims[variant] = _claims_against(runs, baseline, params)
    return pd.DataFrame(summary), claims


_CONFIG = (
    "algo",
    "omega",
    "omega_at",
    "penalty_states",
    "next_actions",
    "cql_lambda",
    "backup",
    "disc_normalize",
)


def is_baseline(rows: pd.DataFrame) -> pd.Series:
    """The rows of COMBO's penalty on DOMAIN's engine: ω uniform at state on the model states,
    10 + 10 actions, λ > 0 (``algo`` domain with ``--omega uniform``, or an old COMBO run)."""
    return (
        (rows["omega"] == "uniform")
        & (rows["omega_at"] == "state")
        & (rows["penalty_states"] == "model")
        & (rows["next_actions"] == 0)
        & (rows["cql_lambda"] > 0)
    )


def _claims_against(runs, baseline, params) -> dict:
    out = {"baseline": str(baseline["variant"].iloc[0])}
    for metric, claim in (
        ("q_accurate", "less conservative than COMBO's penalty on accurate actions"),
        ("selective", "penalty more selective than COMBO's (Q accurate − Q inaccurate)"),
    ):
        low, high = difference_interval(
            runs[metric].to_numpy(), baseline[metric].to_numpy(), params.level
        )
        out[metric] = {
            "claim": claim,
            "difference": float(runs[metric].mean() - baseline[metric].mean()),
            "interval": [low, high],
            "level": params.level,
            "verdict": verdict(low, high),
        }
    inside = runs["argmax_inside"]
    out["argmax_a"] = {
        "claim": "argmax_a Q(0, a) inside the behaviour region",
        "share": float(inside.mean()),
        "baseline_share": float(baseline["argmax_inside"].mean()),
        "verdict": "holds"
        if inside.all()
        else "does not hold"
        if not inside.any()
        else "inconclusive",
    }
    return out


def _error_masks(model, elites, params) -> tuple[dict, dict]:
    table = toy_model_table(model, elites, params.grid)
    a, error = table["action"], np.abs(table["model_mean"] - table["true_mean"])
    cut = max(1, int(round(params.accurate_fraction * params.grid)))
    order = np.argsort(error, kind="stable")
    masks = {k: np.zeros(params.grid, bool) for k in ("accurate", "inaccurate")}
    masks["accurate"][order[:cut]] = True
    masks["inaccurate"][order[-cut:]] = True
    masks["support"] = np.abs(a) < params.behaviour_halfwidth
    inside = float(error[masks["support"]].mean())
    outside = float(error[~masks["support"]].mean())
    model_claim = {
        "claim": "the model is more accurate inside the behaviour region",
        "error_inside": inside,
        "error_outside": outside,
        "verdict": "holds" if inside < outside else "does not hold",
        "accurate_actions_in_support": float(masks["support"][masks["accurate"]].mean()),
    }
    return masks, model_claim


def run(ctx: RunContext) -> StageResult:
    import pandas as pd
    import torch

    from domain_pipe.dynamics.model_env import ModelEnv
    from domain_pipe.dynamics.train import load_model

    params: ToyAblationParams = ctx.params
    grid = torch.linspace(-1, 1, params.grid).unsqueeze(-1)  # (G, 1)
    model, elites = load_model(ctx.inputs["model"].file("model"))
    masks, model_claim = _error_masks(model, elites, params)
    model_env = ModelEnv(model, elites, "toy")
    states = torch.as_tensor(read_d4rl(ctx.inputs["dataset"].file("dataset")).observations)
    states = states[: params.disc_states]
    rows = []
    for variant, seed, agent in _runs(ctx):
        ctx.progress(f"toy-ablation {variant} s{seed}", len(rows), None)
        generator = torch.Generator().manual_seed(params.seed)
        rows.append(
            {
                "variant": variant,
                "seed": seed,
                **_run_row(agent, grid, masks, params.behaviour_halfwidth),
                **_disc_report(agent, model_env, states, params, generator),
            }
        )
    table = pd.DataFrame(rows)
    summary, claims = summarise(table, params)
    result = {"model": model_claim, "variants": claims, "comparisons": comparisons(claims)}
    table.to_csv(ctx.out_dir / "ablation_runs.csv", index=False)
    summary.to_csv(ctx.out_dir / "ablation.csv", index=False)
    (ctx.out_dir / "claims.json").write_text(json.dumps(result, indent=2))
    (ctx.out_dir / "ablation.md").write_text(markdown(summary, claims, model_claim))
    for variant, found in claims.items():
        ctx.log(
            f"{variant}: less conservative {found['q_accurate']['verdict']}, "
            f"selective {found['selective']['verdict']}"
        )
    return StageResult(
        outputs={
            "runs": "ablation_runs.csv",
            "summary": "ablation.csv",
            "claims": "claims.json",
            "table": "ablation.md",
        },
        metrics=result,
    )


def comparisons(claims: dict) -> int:
    """How many difference intervals the verdicts rest on (two claims per variant): each is
    at its own level, with no correction for their number, so among many "inconclusive"
    comparisons about 5 % may come out "holds" or "does not hold" by chance."""
    return sum(1 for found in claims.values() for m in ("q_accurate", "selective") if m in found)


def _pm(entry: dict, metric: str, fmt: str = ".2f") -> str:
    import pandas as pd

    mean = entry.get(f"{metric}_mean")
    if mean is None or pd.isna(mean):
        return "–"
    return f"{mean:{fmt}} ± {entry[f'{metric}_std']:{fmt}}"


def markdown(summary: pd.DataFrame, claims: dict, model_claim: dict) -> str:
    """The ablation as a markdown table (mean ± std over seeds, ddof 1) and the verdicts."""
    import pandas as pd

    from domain_pipe.report.tables import Table, to_markdown

    header = [
        "variant",
        "seeds",
        "Q accurate",
        "selective",
        "argmax a",
        "inside",
        "ρ(ℓ, err) in / out",
        "floor kl / kl3",
        "vs ω uniform at state: less conservative",
        "more selective",
    ]
    rows = []
    for entry in summary.to_dict("records"):
        found = claims.get(entry["variant"])
        verdicts = ["–", "–"]
        if found:
            verdicts = [
                f"{found[m]['verdict']} ({found[m]['difference']:+.2f}, "
                f"[{found[m]['interval'][0]:+.2f}, {found[m]['interval'][1]:+.2f}])"
                for m in ("q_accurate", "selective")
            ]
        floors = (
            f"{entry['floor_share_kl_mean']:.2f} / {entry['floor_share_k3_mean']:.2f}"
            if not pd.isna(entry.get("floor_share_kl_mean", np.nan))
            else "–"
        )
        rows.append(
            [
                str(entry["variant"]),
                int(entry["seeds"]),
                _pm(entry, "q_accurate"),
                _pm(entry, "selective"),
                _pm(entry, "argmax_a"),
                f"{entry['argmax_inside_share']:.0%}",
                f"{_pm(entry, 'spearman_in_support')} / {_pm(entry, 'spearman_out_of_support')}",
                floors,
                verdicts[0],
                verdicts[1],
            ]
        )
    model = (
        f"Model: error inside the behaviour region {model_claim['error_inside']:.3g}, outside "
        f"{model_claim['error_outside']:.3g}: {model_claim['verdict']}; "
        f"{model_claim['accurate_actions_in_support']:.0%} of the accurate actions are in it."
    )
    levels = {found[m]["level"] for found in claims.values() for m in ("q_accurate", "selective")}
    tests = (
        f"Verdicts: Welch's t interval of the difference to ω uniform at state at "
        f"{', '.join(f'{level:.0%}' for level in sorted(levels)) or '95%'}; "
        f"{comparisons(claims)} comparisons, each at its own level (no multiplicity correction)."
    )
    return to_markdown(Table("toy-ablation", header, rows, notes=[model, tests])) + "\n"


STAGE = StageSpec(
    name="toy-ablation",
    params_type=ToyAblationParams,
    inputs=("dataset", "model", "run_*"),
    run=run,
    module=__name__,
)
