"""What an update costs beside another busy process: each method's ms per update alone and
while a second one-thread process runs another method's updates in a loop, fp32 and bf16,
with the ratio beside / alone measured side by side in one run.

A build on a 2-core machine runs two one-thread train-policy processes at once (§7.2 of
docs/design.md): its core-hours are the walls of runs that share the machine, and ``bench_update``
times one process at a time. This script gives the rates a build plan should use. Rows are
``bench_update``'s (paper sizes by default, hopper dims, the real ModelEnv, random buffers; no
rollouts or evaluations) plus ``matmul`` (the bare 8064×256×256 matmul, ms per multiply), so
the ratio also says whether the two CPUs share their arithmetic units (SMT siblings: bare matmul
slows beside bare matmul) or only their caches and memory.

Usage: python benchmarks/bench_beside.py [--sizes paper] [--beside combo,combo-bf16,mopo]
       [--updates N] [--rounds N] [--json]
A load is a row's name (``combo``, ``domain-bf16``, ``matmul``, ...): its process runs that row
until the phase ends. Each process runs one torch thread.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_update import (  # noqa: E402  (a sibling script, not a package)
    METHODS,
    Runner,
    bare_matmul_gflops,
    cpu_info,
    make_model_env,
    method_config,
    profile_sizes,
    random_buffer,
    time_rows,
)

TIMED = ("domain", "domain-state", "domain-omega-uniform", "combo", "mopo")


class MatmulRunner:
    """The bare 8064×256×256 matmul in ``dtype``; ``run(n)`` does n multiplies."""

    def __init__(self, dtype: torch.dtype) -> None:
        g = torch.Generator().manual_seed(0)
        self.a = torch.randn(8064, 256, generator=g).to(dtype)
        self.b = torch.randn(256, 256, generator=g).to(dtype)

    def run(self, steps: int) -> float:
        start = time.perf_counter()
        for _ in range(steps):
            out = self.a @ self.b
        float(out[0, 0])
        return time.perf_counter() - start


def make_runners(sizes: dict, names: list[str] | None = None) -> dict:
    """name -> runner for the rows ``names`` (default: every timed method at fp32 and bf16,
    and the bare matmul at both)."""
    device = torch.device("cpu")
    names = names or [f"{m}{p}" for p in ("", "-bf16") for m in (*TIMED, "matmul")]
    model_env = make_model_env(device, sizes["ensemble"])
    shared = (random_buffer(20_000, device, 1), random_buffer(50_000, device, 2), model_env, device)
    runners = {}
    for name in names:
        base, bf16 = name.removesuffix("-bf16"), name.endswith("-bf16")
        if base == "matmul":
            runners[name] = MatmulRunner(torch.bfloat16 if bf16 else torch.float32)
        elif base in METHODS:
            fields = method_config(METHODS[base], sizes)
            runners[name] = Runner(fields, *shared, "bf16" if bf16 else "fp32")
        else:
            raise SystemExit(
                f"unknown row {name!r} (rows: {', '.join(METHODS)}, matmul, NAME-bf16)"
            )
    return runners


def run_load(name: str, sizes: str) -> None:
    """The load process: ``name``'s row, forever (the parent kills it)."""
    torch.set_num_threads(1)
    runner = make_runners(profile_sizes(sizes), [name])[name]
    while True:
        runner.run(5)


def start_load(name: str, sizes: str, settle: float) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, __file__, "--load", name, "--sizes", sizes]
    process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL)
    time.sleep(settle)  # imports, buffers and warm-up before the timed rounds
    if process.poll() is not None:
        raise SystemExit(f"the load {name!r} exited with {process.returncode}")
    return process


def measure(options: argparse.Namespace) -> dict:
    """``{"alone": {row: ms}, "beside": {load: {row: ms}}}``: ms per update (matmul: per
    multiply)."""
    runners = make_runners(profile_sizes(options.sizes))
    updates = {n: options.updates * (10 if n.startswith("matmul") else 1) for n in runners}

    def phase() -> dict[str, float]:
        rates = time_rows(runners, updates, options.rounds)
        return {name: 1e3 / rate for name, rate in rates.items()}

    result = {"alone": phase(), "beside": {}}
    for load in options.beside:
        process = start_load(load, options.sizes, options.settle)
        try:
            result["beside"][load] = phase()
        finally:
            process.kill()
            process.wait()
    return result


def print_text(result: dict) -> None:
    loads = list(result["beside"])
    print(
        f"cpu {result['cpu']['model']} ({', '.join(result['cpu']['flags']) or 'no'} flags), "
        f"torch {result['torch']}, 1 thread per process; sizes {result['sizes']}"
    )
    header = f"{'row':26s} {'alone ms':>9s}" + "".join(
        f" {'beside ' + x:>20s} {'ratio':>6s}" for x in loads
    )
    print(header)
    for row, alone in result["alone"].items():
        line = f"{row:26s} {alone:9.2f}"
        for load in loads:
            ms = result["beside"][load][row]
            line += f" {ms:20.2f} {ms / alone:6.2f}"
        print(line)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="paper", help="a size set, as bench_update's --sizes")
    parser.add_argument("--beside", default="combo,combo-bf16,mopo", help="loads, comma-separated")
    parser.add_argument("--updates", type=int, default=20, help="updates per timed round")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved timed rounds")
    parser.add_argument("--settle", type=float, default=8.0, help="seconds a load warms up")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--load", default=None, help=argparse.SUPPRESS)  # the load process
    options = parser.parse_args(argv)
    options.beside = [x.strip() for x in options.beside.split(",") if x.strip()]
    return options


def main(argv: list[str] | None = None) -> dict | None:
    options = parse_args(argv)
    if options.load:
        run_load(options.load, options.sizes)
        return None
    torch.set_num_threads(1)
    result = {
        "cpu": cpu_info(),
        "torch": torch.__version__,
        "sizes": options.sizes,
        "matmul_gflops_alone": bare_matmul_gflops(torch.device("cpu"), options.rounds),
        **measure(options),
    }
    if options.json:
        print(json.dumps(result, indent=2))
    else:
        print_text(result)
    return result


if __name__ == "__main__":
    main()
