"""Sizing check (issue 33, docs/design.md §7.2): do smaller networks and ensembles learn as the
paper's sizes do, on one dataset, at the step count the `cpu` profile can afford?

For each candidate size (policy networks and dynamics ensemble, tried apart) it fits the
dataset's model at that ensemble size (``fit-model --set ensemble.hidden=...``, cached per
size) and trains each method on it (``train-policy --model KEY --set
method.sac.actor_hidden=... critic_hidden=...``), one seed, all through the in-process CLI
into one store, so every run is an ordinary artifact (``export-results`` carries them). It
prints a table (candidate, sizes, method, final score = the mean of the last evaluations, the
gap to the paper-size run, wall time) and draws, per method, the candidates' learning curves
in one figure (``report/runs.py: overlay_figure``: y from 0, n in the legend).

The rule it informs (§7.2): the smallest sizes whose score is not clearly below the paper-size
one. With one seed a gap is not a verdict; a gap within the run-to-run spread of the paper
size (read from the seeds of the build) is not "clearly below".

    OMP_NUM_THREADS=1 python benchmarks/sizing_check.py --store artifacts --steps 30000 \\
        --candidate paper=256x2/200x4 --candidate n128=128x2/200x4 \\
        --candidate n128e64=128x2/64x4 --out docs/sizing

Exit codes: 0 done, 2 a usage error (a malformed candidate) or a CLI input error.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from domain_pipe.agents.model_based_config import ModelBasedConfig

LAST_EVALS = ModelBasedConfig.score_last_evals  # a run's score: mean of its last evaluations
METHODS = {  # name -> train-policy arguments
    "mopo": ["--algo", "mopo"],
    "domain-omega-uniform": ["--algo", "domain", "--omega", "uniform"],
}


@dataclass(frozen=True)
class Candidate:
    name: str
    nets: tuple[int, ...]  # actor and critic hidden layers
    ensemble: tuple[int, ...]  # dynamics ensemble hidden layers
    precision: str = "fp32"  # the policy updates' matmuls (train-policy's precision)

    @property
    def label(self) -> str:
        bf16 = "" if self.precision == "fp32" else f", {self.precision}"
        return f"{self.name}: nets {_dims(self.nets)}, ensemble {_dims(self.ensemble)}{bf16}"


@dataclass
class Run:
    candidate: str
    method: str
    key: str
    model_key: str
    final_score: float | None
    wall_s: float | None
    steps: int
    curve: list[dict]


class CheckError(Exception):
    def __init__(self, message: str, code: int = 2) -> None:
        super().__init__(message)
        self.code = code


def _dims(layers: tuple[int, ...]) -> str:
    return f"{len(layers)} x {layers[0]}" if len(set(layers)) == 1 else "x".join(map(str, layers))


def parse_candidate(text: str) -> Candidate:
    """``NAME=UNITSxLAYERS/UNITSxLAYERS[:bf16]`` (nets / ensemble, the policy's precision),
    e.g. ``n128=128x2/200x4`` or ``paper16=256x2/200x4:bf16``."""
    try:
        name, sizes = text.split("=", 1)
        sizes, _, precision = sizes.partition(":")
        if precision not in ("", "fp32", "bf16"):
            raise ValueError(precision)
        nets, ensemble = (part.split("x") for part in sizes.split("/"))
        n_units, n_layers = int(nets[0]), int(nets[1])
        e_units, e_layers = int(ensemble[0]), int(ensemble[1])
    except (ValueError, IndexError):
        raise argparse.ArgumentTypeError(
            f"a candidate is NAME=UNITSxLAYERS/UNITSxLAYERS[:bf16] (nets/ensemble), got {text!r}"
        ) from None
    if not name or min(n_units, n_layers, e_units, e_layers) <= 0:
        raise argparse.ArgumentTypeError(f"a candidate needs a name and sizes > 0, got {text!r}")
    return Candidate(name, (n_units,) * n_layers, (e_units,) * e_layers, precision or "fp32")


def run_cli(argv: list[str]) -> dict:
    """``domain-pipe ARGV --json`` in this process: its JSON result, or CheckError."""
    from domain_pipe.cli import main

    out, code = io.StringIO(), 0
    with contextlib.redirect_stdout(out):
        try:
            main([*argv, "--json"])
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
    lines = [line for line in out.getvalue().splitlines() if line.strip()]
    result = json.loads(lines[-1]) if lines else {}
    if code != 0:
        raise CheckError(f"domain-pipe {argv[0]}: {result.get('error', 'failed')}", code)
    return result


def run_candidate(args: argparse.Namespace, c: Candidate) -> list[Run]:
    """The candidate's model (cached per ensemble size) and one run per method on it."""
    from domain_pipe.store.store import Store

    where = ["--profile", args.profile, "--store", str(args.store), "--threads", "1"]
    hidden = ",".join(map(str, c.ensemble))
    model = run_cli(["fit-model", "--dataset", args.dataset, "--seed", str(args.seed),
                     "--set", f"ensemble.hidden={hidden}", *where])  # fmt: skip
    nets = ",".join(map(str, c.nets))
    runs = []
    for method in args.methods:
        print(f"sizing: {c.label}: {method}", file=sys.stderr, flush=True)
        argv = ["train-policy", "--dataset", args.dataset, *METHODS[method], "--model",
                model["key"], "--seed", str(args.seed), "--steps", str(args.steps),
                "--set", f"method.sac.actor_hidden={nets}",
                "--set", f"method.sac.critic_hidden={nets}",
                "--set", f"method.eval_every={args.eval_every}",
                "--set", f"precision={c.precision}", *where]  # fmt: skip
        result = run_cli(argv)
        ref = Store(args.store).get("train-policy", result["key"])
        records = [json.loads(x) for x in ref.file("eval_log").read_text().splitlines() if x]
        metrics = ref.manifest["metrics"]
        runs.append(
            Run(c.name, method, ref.key, model["key"], metrics.get("final_score"),
                (ref.manifest.get("timing") or {}).get("wall_s"), metrics.get("steps"), records)
        )  # fmt: skip
    return runs


def score_at(curve: list[dict], step: int) -> float | None:
    """The score a run of ``step`` steps ends with: the mean normalised score of the last
    ``LAST_EVALS`` evaluations up to ``step`` (the trainer's rule); None before ``LAST_EVALS``
    evaluations. A run's updates do not read its total, so its first ``step`` steps are the
    ``step``-step run (``model_based_trainer.py``: total_steps is free on resume)."""
    from domain_pipe.agents.model_based_trainer import final_scores

    upto = [r for r in curve if r["step"] <= step]
    if len(upto) < LAST_EVALS:
        return None
    return final_scores(upto, LAST_EVALS)[0]


def behaviour_line(args: argparse.Namespace) -> tuple[str, float] | None:
    """("behaviour data (23.0)", 23.0): the dataset's own score, as its manifest records it."""
    from domain_pipe.store.store import Store

    for ref in Store(args.store).artifacts():
        data = ref.manifest.get("dataset") or {}
        if ref.manifest.get("node") == args.dataset and data.get("behaviour_score") is not None:
            score = float(data["behaviour_score"])
            return f"behaviour data ({score:.1f})", score
    return None


def report(args: argparse.Namespace, candidates: list[Candidate], runs: list[Run]) -> dict:
    """The table on stdout, a figure per method, and the JSON of everything."""
    from domain_pipe.report.runs import Curve, overlay_figure

    base = {r.method: r.final_score for r in runs if r.candidate == candidates[0].name}
    at = sorted({*(args.at or []), args.steps})
    scores_at = {id(r): {step: score_at(r.curve, step) for step in at} for r in runs}
    print(f"\n{args.dataset}, seed {args.seed}, {args.steps} steps, profile {args.profile}")
    print(f"{'candidate':<34} {'method':<22} {'final':>7} {'vs ' + candidates[0].name:>10} "
          f"{'wall s':>8}")  # fmt: skip
    labels = {c.name: c.label for c in candidates}
    for r in runs:
        gap = None if r.final_score is None or base.get(r.method) is None else (
            r.final_score - base[r.method]
        )  # fmt: skip
        print(f"{labels[r.candidate]:<34} {r.method:<22} {r.final_score or float('nan'):7.2f} "
              f"{'' if gap is None else f'{gap:+.2f}':>10} {r.wall_s or 0:8.0f}")  # fmt: skip
    if len(at) > 1:  # a shorter run is the first steps of a longer one (nothing reads the total)
        print(f"\nscore after S steps (mean of the last {LAST_EVALS} evaluations up to S), "
              f"gap to {candidates[0].name} at S")  # fmt: skip
        print(f"{'candidate':<10} {'method':<22} " + " ".join(f"{s:>14}" for s in at))
        baseline = {r.method: scores_at[id(r)] for r in runs if r.candidate == candidates[0].name}
        for r in runs:
            cells = []
            for step in at:
                score, ref = scores_at[id(r)][step], baseline.get(r.method, {}).get(step)
                gap = "" if score is None or ref is None else f" ({score - ref:+.1f})"
                cells.append(f"{'' if score is None else f'{score:.1f}'}{gap}".rjust(14))
            print(f"{r.candidate:<10} {r.method:<22} " + " ".join(cells))
    args.out.mkdir(parents=True, exist_ok=True)
    figures, behaviour = [], behaviour_line(args)  # one pass over the store's manifests
    for method in args.methods:
        curves = [Curve(labels[r.candidate], r.curve) for r in runs if r.method == method]
        path = args.out / f"sizing-{method}-{args.dataset}.png"
        title = (f"{method} on {args.dataset} (generated), seed {args.seed}, {args.steps} "
                 "steps\nnetwork and ensemble sizes; score: D4RL normalised")  # fmt: skip
        overlay_figure(curves, "normalized_score", title, path, behaviour)
        figures.append(str(path))
    payload = {
        "dataset": args.dataset,
        "seed": args.seed,
        "steps": args.steps,
        "profile": args.profile,
        "candidates": [asdict(c) for c in candidates],
        "runs": [asdict(r) | {"score_at": scores_at[id(r)]} for r in runs],
        "figures": figures,
    }
    (args.out / f"sizing-{args.dataset}.json").write_text(json.dumps(payload, indent=1) + "\n")
    print(f"\nwrote {', '.join(figures)} and {args.out / f'sizing-{args.dataset}.json'}")
    return payload


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", default="halfcheetah-medium-replay")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=30_000, help="gradient steps per run")
    p.add_argument(
        "--eval-every",
        type=int,
        default=2000,
        help="steps between evaluations (the final score is the mean of the last 5)",
    )
    p.add_argument("--profile", default="cpu")
    p.add_argument("--store", type=Path, required=True)
    p.add_argument("--method", dest="methods", action="append", choices=sorted(METHODS),
                   help="repeatable [default: mopo and domain-omega-uniform]")  # fmt: skip
    p.add_argument("--candidate", dest="candidates", action="append", type=parse_candidate,
                   help="NAME=UNITSxLAYERS/UNITSxLAYERS, nets/ensemble (repeatable; the first "
                   "is the baseline) [default: paper=256x2/200x4]")  # fmt: skip
    p.add_argument("--at", type=lambda t: [int(x) for x in t.split(",")], default=None,
                   help="also the scores after these step counts, e.g. 10000,20000 (read from "
                   "the same curves)")  # fmt: skip
    p.add_argument("--out", type=Path, default=Path("docs/sizing"))
    args = p.parse_args(argv)
    args.methods = args.methods or list(METHODS)
    args.candidates = args.candidates or [parse_candidate("paper=256x2/200x4")]
    return args


def main(argv: list[str] | None = None) -> int:
    import torch

    args = parse_args(argv)
    torch.set_num_threads(1)
    try:
        runs = [run for c in args.candidates for run in run_candidate(args, c)]
    except CheckError as e:
        print(f"error: {e}", file=sys.stderr)
        return e.code
    report(args, args.candidates, runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
