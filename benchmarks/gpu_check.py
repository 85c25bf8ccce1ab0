"""The GPU check: one command for the short window a GPU is lent, writing everything it measured
as one JSON (``gpu_check.json``) and its log (``gpu_check.log``) under ``--out DIR``.

1. **reference**: the pinned update (``tests/agents/test_update_reference.py``, every reading)
   on ``--device`` against this machine's CPU: the same two steps from the same draws (made on
   the CPU from the case's generator, then moved, so both sides see the same numbers), every
   network, optimiser moment and metric compared (max relative and absolute error, pass at
   rtol 1e-4 / atol 1e-5: fp32 kernels of another device, no TF32), and the CPU side against
   the pinned file at the reference test's own tolerance.
2. **bench**: ``bench_update.py --device DEVICE --compile --stacked`` (eager, the compiled
   update, 5 stacked seeds) at the paper's and the smoke profile's sizes (``--quick``: smoke
   sizes, 2 updates a row, nothing compiled).
3. **end to end**: a DOMAIN run on smoke hopper data through the CLI: ``make-dataset hopper
   medium-replay``, ``fit-model``, ``train-policy --steps 20000``, ``report --runs``, each
   command's wall time and the run's final score.

``--device cpu --quick`` runs every part small (the reference on CPU against CPU, a few
updates per bench row at smoke sizes, 200 steps on hopper-random smoke data) in under a minute:
the suite runs it (``tests/test_benchmarks.py``), so the script cannot rot before a GPU comes.

Usage: python benchmarks/gpu_check.py --out DIR [--device cuda|cpu] [--quick] [--steps N]
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import io
import json
import platform
import sys
import time
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path[:0] = [str(HERE), str(REPO / "tests" / "agents")]

import bench_update  # noqa: E402
import test_update_reference as ref  # noqa: E402

from domain_pipe.agents.model_based import ModelBasedAgent  # noqa: E402
from domain_pipe.agents.seed_stack import stack_trees  # noqa: E402

DEVICE_RTOL, DEVICE_ATOL = 1e-4, 1e-5  # another device's fp32 kernels against the CPU's


def _to(tree, device: torch.device):
    """Every tensor of a (nested) dict / list / tuple moved to ``device``."""
    if isinstance(tree, torch.Tensor):
        return tree.to(device)
    if isinstance(tree, dict):
        return {key: _to(value, device) for key, value in tree.items()}
    if isinstance(tree, (list, tuple)):
        return type(tree)(_to(value, device) for value in tree)
    return tree


def _agents(fields: dict, device: torch.device) -> tuple:
    """The case's CPU agent (built from seed 0, as ``run_case`` builds it) and its copy on
    ``device``; the buffers, the model env on both, the CPU generator."""
    generator = torch.Generator().manual_seed(0)
    offline, model_buffer = ref._buffer(1), ref._buffer(2)
    config = ref.small_config(fields)
    stats = ref._disc_stats(offline)
    cpu = ModelBasedAgent(ref.OBS_DIM, ref.ACT_DIM, config, generator, "cpu", stats)
    other = ModelBasedAgent(
        ref.OBS_DIM,
        ref.ACT_DIM,
        config,
        torch.Generator(device=device).manual_seed(0),
        device,
        _to(stats, device),
    )
    other.load_state_dict(_to(copy.deepcopy(cpu.state_dict()), device))
    cpu_env = ref._model_env()
    other_env = copy.deepcopy(cpu_env)
    other_env.model = other_env.model.to(device)
    other_env.device, other_env.elites = device, other_env.elites.to(device)
    return cpu, other, (offline, model_buffer), (cpu_env, other_env), generator


def _compare(got: dict, want: dict, rtol: float, atol: float) -> dict:
    """Max |got − want| and max relative error over matching tensors; whether all are close."""
    worst_abs = worst_rel = 0.0
    close = sorted(got) == sorted(want)
    for key, expected in want.items():
        actual = got[key].detach().to("cpu", torch.float64)
        expected = expected.detach().to("cpu", torch.float64)
        diff = (actual - expected).abs()
        worst_abs = max(worst_abs, float(diff.max()) if diff.numel() else 0.0)
        rel = diff / expected.abs().clamp_min(1e-12)
        worst_rel = max(worst_rel, float(rel.max()) if rel.numel() else 0.0)
        close = close and bool((diff <= atol + rtol * expected.abs()).all())
    return {"max_abs": worst_abs, "max_rel": worst_rel, "close": close}


def check_reference(device: torch.device) -> dict:
    """Part 1: each reading's two pinned steps on ``device`` against the CPU (module doc)."""
    pinned = torch.load(ref.REFERENCE, weights_only=True)
    cases = {}
    for name, fields in ref.CASES.items():
        cpu, other, (offline, model_buffer), (cpu_env, other_env), generator = _agents(
            fields, device
        )
        metrics = {"cpu": [], "device": []}
        for _ in range(ref.STEPS):
            draws = stack_trees([cpu.draw_step(offline, model_buffer, cpu_env, generator)])
            metrics["cpu"].append(cpu.stack.apply_step(draws, cpu_env))
            metrics["device"].append(other.stack.apply_step(_to(draws, device), other_env))
        cpu_state, device_state = ref.tensors(cpu.state_dict()), ref.tensors(other.state_dict())
        step_metrics = {
            f"{step}.{key}": value[0]
            for step, values in enumerate(metrics["device"])
            for key, value in values.items()
        }
        cpu_metrics = {
            f"{step}.{key}": value[0]
            for step, values in enumerate(metrics["cpu"])
            for key, value in values.items()
        }
        cases[name] = {
            "state": _compare(device_state, cpu_state, DEVICE_RTOL, DEVICE_ATOL),
            "metrics": _compare(step_metrics, cpu_metrics, DEVICE_RTOL, DEVICE_ATOL),
            "cpu_vs_pinned": _compare(
                cpu_state, ref.tensors(pinned[name]["after"]), ref.RTOL, ref.ATOL
            ),
        }
    passed = all(c["state"]["close"] and c["metrics"]["close"] for c in cases.values())
    return {"rtol": DEVICE_RTOL, "atol": DEVICE_ATOL, "passed": passed, "cases": cases}


def run_bench(device: str, quick: bool) -> dict:
    """Part 2: ``bench_update.py`` (eager, compiled, 5 stacked seeds) as one JSON."""
    argv = ["--device", device, "--stacked", "--json"]
    # quick: a few updates at smoke sizes and no compiling (tens of seconds on a CPU; the
    # compiled update's own tests are in the slow suite)
    argv += ["--sizes", "smoke", "--updates", "2", "--rounds", "1"] if quick else []
    argv += [] if quick else ["--compile", "--sizes", "paper,smoke"]
    with contextlib.redirect_stdout(io.StringIO()):
        return bench_update.main(argv)


def run_end_to_end(device: str, quick: bool, steps: int, workdir: Path, log) -> dict:
    """Part 3: data, model, policy and report through the CLI (``main(argv)``, in process)."""
    from domain_pipe.cli import main

    store = workdir / "store"
    level = "random" if quick else "medium-replay"
    common = ["--profile", "smoke", "--store", str(store), "--device", device, "--json"]
    dataset = f"hopper-{level}-v2"
    commands = {
        "make-dataset": ["make-dataset", "hopper", level, *common],
        "fit-model": ["fit-model", "--dataset", dataset, *common],
        "train-policy": ["train-policy", "--dataset", dataset, "--steps", str(steps), *common],
    }
    out: dict = {"dataset": dataset, "steps": steps, "wall_s": {}}
    for name, argv in commands.items():
        out[name] = _cli(main, argv, log)
        out["wall_s"][name] = out[name].pop("wall_s")
    key = out["train-policy"]["key"]
    report = _cli(
        main,
        ["report", "--runs", key, "--store", str(store), "--out", str(workdir / "report")],
        log,
        json_out=False,
    )
    out["wall_s"]["report"] = report.pop("wall_s")
    out["final_score"] = out["train-policy"].get("metrics", {}).get("final_score")
    out["report"] = str(workdir / "report")
    return out


def _cli(main, argv: list[str], log, json_out: bool = True) -> dict:
    """Run ``domain-pipe ARGV`` in this process; its JSON (or {}) with ``wall_s``."""
    stdout, stderr = io.StringIO(), io.StringIO()
    start = time.perf_counter()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        try:
            main(argv)
        except SystemExit as e:
            code = e.code
    wall = time.perf_counter() - start
    log(f"$ domain-pipe {' '.join(argv)}  ({wall:.1f} s, exit {code})")
    log(stderr.getvalue().rstrip())
    if code not in (0, None):
        raise RuntimeError(f"domain-pipe {argv[0]} exited {code}: {stderr.getvalue()[-500:]}")
    result = json.loads(stdout.getvalue()) if json_out else {}
    return {**result, "wall_s": wall}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="where the JSON and log go")
    parser.add_argument("--device", default="cuda", help="cuda (default) or cpu")
    parser.add_argument("--quick", action="store_true", help="every part small (CPU, < 1 min)")
    parser.add_argument("--steps", type=int, default=None, help="train-policy steps [20000]")
    options = parser.parse_args(argv)
    device = torch.device(options.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("gpu_check: --device cuda, but torch sees no CUDA device here")
    # fp32 matmuls as fp32 (torch's default, made explicit): TF32 would put the reference
    # part's differences at ~1e-3, and the bench would time another precision
    torch.backends.cuda.matmul.allow_tf32 = False
    options.out.mkdir(parents=True, exist_ok=True)
    log_path = options.out / "gpu_check.log"
    log_file = log_path.open("w")

    def log(line: str) -> None:
        if line:
            print(line, file=log_file, flush=True)
            print(line, file=sys.stderr, flush=True)

    steps = options.steps or (200 if options.quick else 20_000)
    result: dict = {
        "device": bench_update.device_name(device),
        "cpu": bench_update.cpu_info(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "quick": options.quick,
        "tf32": torch.backends.cuda.matmul.allow_tf32,
        "wall_s": {},
    }
    parts = {
        "reference": lambda: check_reference(device),
        "bench": lambda: run_bench(options.device, options.quick),
        "end_to_end": lambda: run_end_to_end(
            options.device, options.quick, steps, options.out / "work", log
        ),
    }
    for name, part in parts.items():
        start = time.perf_counter()
        log(f"== {name}")
        try:
            result[name] = part()
        except Exception as e:  # noqa: BLE001 - one part's failure is recorded, the rest run
            result[name] = {"error": f"{type(e).__name__}: {e}"}
        result["wall_s"][name] = time.perf_counter() - start
        log(f"   {name}: {result['wall_s'][name]:.1f} s, {_summary(name, result[name])}")
        (options.out / "gpu_check.json").write_text(json.dumps(result, indent=2))
    log_file.close()
    return result


def _summary(name: str, part: dict) -> str:
    if "error" in part:
        return f"FAILED: {part['error']}"
    if name == "reference":
        worst = max(c["state"]["max_rel"] for c in part["cases"].values())
        return f"{'passed' if part['passed'] else 'NOT within tolerance'} (max rel {worst:.2e})"
    if name == "bench":
        rows = next(iter(s for s in part["sizes"].values() if "methods" in s))["methods"]
        return ", ".join(f"{m} {r['updates_per_s']:.1f}/s" for m, r in list(rows.items())[:4])
    return f"final score {part.get('final_score')}, wall {part['wall_s']}"


if __name__ == "__main__":
    main()
