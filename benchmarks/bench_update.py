"""Updates/s of DOMAIN (each ``omega_at``) vs COMBO vs MOPO on the same batches, side by side, at
the paper's network sizes and at the ``cpu`` and ``smoke`` profiles' (``--sizes``), with how
close each comes to the machine's own matmul rate.

COMBO and MOPO run as published (``published_config``: COMBO's penalty on all 256 rows with 30
actions each and one more hidden layer than the others, MOPO's 5 % real rows);
``domain-omega-uniform`` is COMBO's penalty on DOMAIN's settings. Batch 256 = 128 offline + 128
model, hopper dims (o=11, a=3). A size set is the networks of a profile as ``stages.yaml`` gives
them (critic / actor hidden, discriminator hidden, the dynamics ensemble's hidden layers): the
model env is the real ``ModelEnv`` around an untrained 7-member ensemble of those sizes. Rollouts
are not timed (they happen once per 1000 steps); the buffers hold random transitions.
``sac-online`` is the loop of ``train-sac-online`` (``agents/online.py``): one hopper env step
(the actor acts, MuJoCo steps, the replay takes the row) and one SAC update per row; its rate is
env steps/s.

Per row: ``updates_per_s`` (median of interleaved rounds D, C, M, D, C, M, ..., so load from other
processes hits every method alike), ``gflop_per_update`` (matmul FLOP, forward and backward,
torch's FlopCounterMode), ``fraction_of_bare_matmul`` (GFLOP/update × updates/s over the same
run's bare 8064×256×256 matmul) and ``matmul_share`` (matmul self time / every op's self time
under torch.profiler; aten::addmm / mm / bmm / baddbmm). bf16 rows (``NAME-bf16``: the update
under ``--precision bf16``) are timed only where the CPU has bf16 matmul units (``amx_bf16`` or
``avx512_bf16`` in /proc/cpuinfo), on a GPU, or with ``--bf16``: elsewhere torch emulates bf16
and it is 16–24× slower than fp32. ``*-seeds5`` rows (5 seeds as one ``SeedStack``; their
updates/s counts stack steps, so a seed's throughput is 5× it) are timed on CUDA or with
``--stacked``, at the paper's sizes; ``domain-compiled`` (``torch.compile``d update) with
``--compile``. ``--flops-only`` counts each row's GFLOP per update (one update each) and times
nothing: the work per update at the paper's sizes in seconds, on any CPU.

Usage: python benchmarks/bench_update.py [--sizes paper,cpu,smoke] [--threads N] [--json]
       [--device cpu|cuda] [--bf16] [--stacked] [--compile] [--quick] [--updates N] [--rounds N]
       [--flops-only]
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import tempfile
import time
from pathlib import Path

import torch
import yaml

from domain_pipe.agents.model_based import ModelBasedAgent
from domain_pipe.agents.model_based_config import PUBLISHED_SETTINGS, published_config
from domain_pipe.agents.replay import ReplayBuffer
from domain_pipe.agents.seed_stack import SeedStack

OBS_DIM, ACT_DIM = 11, 3  # hopper
METHODS: dict[str, dict] = {  # name -> ModelBasedConfig fields
    "domain": {"algo": "domain"},  # omega_at batch, the default
    "domain-state": {"algo": "domain", "omega_at": "state"},
    "domain-action": {"algo": "domain", "omega_at": "action"},
    "domain-omega-uniform": {"algo": "domain", "omega": "uniform"},  # COMBO's penalty
    "combo": {"algo": "combo"},  # as published
    "mopo": {"algo": "mopo"},  # as published
}
BF16 = ("domain", "combo", "mopo")  # also timed with --precision bf16, as NAME-bf16
STACKED = ("domain", "combo", "mopo")  # also 5 seeds as one SeedStack, as NAME-seeds5
STACK_SEEDS = 5
MATMUL_OPS = ("aten::addmm", "aten::mm", "aten::bmm", "aten::baddbmm")
BF16_FLAGS = ("amx_bf16", "avx512_bf16")
GRAPH = Path(__file__).resolve().parents[1] / "stages.yaml"
PAPER_SIZES = {"hidden": 256, "disc_hidden": 256, "ensemble": (200, 200, 200, 200)}


# ----------------------------------------------------------------------------- the machine
def cpu_info() -> dict:
    """``{"model", "flags"}``: the CPU's model name and which of avx512f / amx_bf16 /
    avx512_bf16 it has (/proc/cpuinfo; empty off Linux). Read here, not through
    ``store/provenance.py: cpu_model``, so that the script also runs against older checkouts
    (``PYTHONPATH=<worktree>``, the before/after runs of docs/design.md §5.5)."""
    model, flags = "unknown", set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and model == "unknown":
                model = value.strip()
            elif key.strip() == "flags" and not flags:
                flags = set(value.split())
    except OSError:
        pass
    return {"model": model, "flags": [f for f in ("avx512f", *BF16_FLAGS) if f in flags]}


def device_name(device: torch.device) -> str:
    """``cpu`` or the GPU's name."""
    return torch.cuda.get_device_name(device) if device.type == "cuda" else str(device)


# ----------------------------------------------------------------------------- sizes
def profile_sizes(profile: str, graph: Path = GRAPH) -> dict:
    """The networks of ``profile`` as stages.yaml sets them over the paper's defaults:
    ``{"hidden": critic/actor width, "disc_hidden", "ensemble": hidden layers}``; or a
    candidate written ``WIDTH/UNITSxLAYERS`` (every network WIDTH wide, discriminators too;
    the ensemble's hidden layers), as ``sizing_check.py`` tries them: ``128/200x4``."""
    if profile == "paper":
        return dict(PAPER_SIZES)
    candidate = re.fullmatch(r"(\d+)/(\d+)x(\d+)", profile)
    if candidate:
        width, units, layers = map(int, candidate.groups())
        return {"hidden": width, "disc_hidden": width, "ensemble": (units,) * layers}
    stages = yaml.safe_load(graph.read_text())["stages"]
    method = stages["train-policy"].get("params", {}).get(profile, {}).get("method", {})
    ensemble = stages["fit-model"].get("params", {}).get(profile, {}).get("ensemble", {})
    critic = method.get("sac", {}).get("critic_hidden")
    return {
        "hidden": critic[0] if critic else PAPER_SIZES["hidden"],
        "disc_hidden": method.get("disc_hidden", PAPER_SIZES["disc_hidden"]),
        "ensemble": tuple(ensemble.get("hidden", PAPER_SIZES["ensemble"])),
    }


def method_config(method: dict, sizes: dict) -> dict:
    """``method``'s fields at ``sizes``: every network ``sizes["hidden"]`` wide, with as many
    hidden layers as its published setting (COMBO keeps its third)."""
    published = PUBLISHED_SETTINGS.get(method["algo"], {}).get("sac", {})
    layers = len(published.get("critic_hidden", (0, 0)))
    width = (sizes["hidden"],) * layers
    return {
        **method,
        "disc_hidden": sizes["disc_hidden"],
        "sac": {"actor_hidden": width, "critic_hidden": width},
    }


# ----------------------------------------------------------------------------- runners
def make_model_env(device: torch.device, hidden: tuple[int, ...]):
    """The real ModelEnv around an untrained 7-member ensemble of ``hidden`` layers."""
    from domain_pipe.dynamics.ensemble import GaussianEnsemble
    from domain_pipe.dynamics.ensemble_config import EnsembleConfig
    from domain_pipe.dynamics.model_env import ModelEnv

    generator = torch.Generator().manual_seed(0)
    ensemble = GaussianEnsemble(
        OBS_DIM, ACT_DIM, EnsembleConfig(hidden=tuple(hidden)), generator, device
    )
    return ModelEnv(ensemble, elites=range(5), env_name="hopper")


def random_buffer(rows: int, device: torch.device, seed: int) -> ReplayBuffer:
    """A buffer of ``rows`` random hopper-sized transitions."""
    g = torch.Generator().manual_seed(seed)
    buffer = ReplayBuffer(rows, OBS_DIM, ACT_DIM, device)
    buffer.add_batch(
        observations=torch.randn(rows, OBS_DIM, generator=g),
        actions=torch.rand(rows, ACT_DIM, generator=g) * 2 - 1,
        rewards=torch.randn(rows, generator=g),
        next_observations=torch.randn(rows, OBS_DIM, generator=g),
        terminals=torch.rand(rows, generator=g) < 0.01,
        timeouts=torch.zeros(rows, dtype=torch.bool),
    )
    return buffer


class Runner:
    """S agents of a method (S = 1: one), each seed with its own generator, trained as one
    ``SeedStack``; the buffers and model env are shared."""

    def __init__(
        self,
        fields: dict,
        offline: ReplayBuffer,
        model_buffer: ReplayBuffer,
        model_env: object,
        device: torch.device,
        precision: str = "fp32",
        seeds: int = 1,
    ) -> None:
        self.generators = [torch.Generator(device=device).manual_seed(s) for s in range(seeds)]
        self.agents = [
            ModelBasedAgent(
                OBS_DIM, ACT_DIM, published_config(**fields), generator, device, precision=precision
            )
            for generator in self.generators
        ]
        self.agent = self.agents[0]
        self.stack = SeedStack(self.agents) if seeds > 1 else self.agent.stack
        self.offline, self.model_buffers, self.model_env, self.device = (
            offline,
            [model_buffer] * seeds,
            model_env,
            device,
        )

    def run(self, updates: int) -> float:
        """``updates`` (stacked) train steps. Returns: wall seconds (device synchronised)."""
        start = time.perf_counter()
        for _ in range(updates):
            metrics = self.stack.train_step(
                self.offline, self.model_buffers, self.model_env, self.generators
            )
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        float(metrics["q_mean"][0])  # one host sync at the end, so queued work is counted
        return time.perf_counter() - start


class OnlineRunner:
    """``train-sac-online``'s loop on hopper (``agents/online.py``): per call of ``run(n)``, n
    env steps, each with one SAC update on a batch of the replay (prefilled with random rows,
    so every step updates)."""

    def __init__(self, hidden: int, device: torch.device) -> None:
        from domain_pipe.agents import online
        from domain_pipe.agents.online_config import OnlineSACConfig
        from domain_pipe.agents.sac_config import SACConfig
        from domain_pipe.envs.make import make_env

        self.online = online
        self.workdir = Path(tempfile.mkdtemp(prefix="bench-online-"))
        sac = SACConfig(actor_hidden=(hidden, hidden), critic_hidden=(hidden, hidden))
        self.config = OnlineSACConfig(
            sac=sac, total_steps=10**9, start_steps=0, eval_every=10**9, replay_capacity=100_000
        )
        self.env = make_env("hopper")
        self.state = online._new_state(self.config, self.env, self.workdir, 0, device, "fp32")
        filler = random_buffer(1000, device, 3)
        self.state.replay.add_batch(**{k: v[:1000] for k, v in filler.state_dict()["data"].items()})
        self.device = device

    def run(self, steps: int) -> float:
        start = time.perf_counter()
        for _ in range(steps):
            self.online._train_step(self.config, self.state, self.env, None, self.workdir, 0)
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        return time.perf_counter() - start


# ----------------------------------------------------------------------------- measures
def time_rows(runners: dict, updates: dict[str, int], rounds: int) -> dict[str, float]:
    """Interleaved rounds of ``updates[name]`` steps per row. Returns: median updates/s."""
    for name, runner in runners.items():
        runner.run(max(updates[name] // 5, 2))  # warm-up (allocator, fused Adam state, caches)
    rates: dict[str, list[float]] = {name: [] for name in runners}
    for _ in range(rounds):
        for name, runner in runners.items():
            rates[name].append(updates[name] / runner.run(updates[name]))
    return {name: statistics.median(values) for name, values in rates.items()}


def matmul_share(runner, updates: int) -> float:
    """Matmul self time / every op's self time over ``updates`` profiled steps."""
    from torch.profiler import ProfilerActivity, profile

    activities = [ProfilerActivity.CPU]
    if runner.device.type == "cuda":
        activities.append(ProfilerActivity.CUDA)
    with profile(activities=activities) as prof:
        runner.run(updates)
    events = prof.key_averages()
    if runner.device.type == "cuda":
        total = sum(e.self_device_time_total for e in events)
        matmul = sum(e.self_device_time_total for e in events if e.key in MATMUL_OPS)
    else:
        total = sum(e.self_cpu_time_total for e in events)
        matmul = sum(e.self_cpu_time_total for e in events if e.key in MATMUL_OPS)
    return matmul / total if total else 0.0


def bare_matmul_gflops(
    device: torch.device, repeats: int, dtype: torch.dtype = torch.float32
) -> float:
    """GFLOP/s of one 8064×256 @ 256×256 matmul in ``dtype`` (median of ``repeats`` batches)."""
    g = torch.Generator(device=device).manual_seed(0)
    a = torch.randn(8064, 256, generator=g, device=device).to(dtype)
    b = torch.randn(256, 256, generator=g, device=device).to(dtype)
    flop, inner = 2 * 8064 * 256 * 256, 20
    times = []
    for _ in range(repeats + 1):  # the first batch warms up
        start = time.perf_counter()
        for _ in range(inner):
            out = a @ b
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        float(out[0, 0])
        times.append((time.perf_counter() - start) / inner)
    return flop / statistics.median(times[1:]) / 1e9


def gflop_per_update(runner) -> float:
    """Matmul GFLOP of one train step, forward and backward (torch's FlopCounterMode)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        runner.run(1)
    return counter.get_total_flops() / 1e9


# ----------------------------------------------------------------------------- one size set
def size_runners(sizes: dict, device: torch.device, options: argparse.Namespace) -> dict:
    """The rows of one size set: name -> runner."""
    model_env = make_model_env(device, sizes["ensemble"])
    offline, model_buffer = random_buffer(20_000, device, 1), random_buffer(50_000, device, 2)
    shared = (offline, model_buffer, model_env, device)
    config = {name: method_config(fields, sizes) for name, fields in METHODS.items()}
    runners: dict[str, object] = {name: Runner(config[name], *shared) for name in METHODS}
    if options.bf16_rows:
        for name in BF16:
            runners[f"{name}-bf16"] = Runner(config[name], *shared, "bf16")
    if options.stacked_rows:
        for name in STACKED:
            runners[f"{name}-seeds{STACK_SEEDS}"] = Runner(
                config[name], *shared, "fp32", STACK_SEEDS
            )
    if options.compile:
        runners["domain-compiled"] = Runner(config["domain"], *shared)
        runners["domain-compiled"].agent.compile_update()
        runners["domain-compiled"].run(2)  # compiles (and, on CUDA, records the graphs)
    runners["sac-online"] = OnlineRunner(sizes["hidden"], device)
    return runners


def measure(
    sizes: dict, device: torch.device, options: argparse.Namespace, bare: float | None
) -> dict:
    """Every row of one size set: ``{name: {updates_per_s, ms_per_update, gflop_per_update,
    gflops, fraction_of_bare_matmul, matmul_share}}`` (``--flops-only``: ``gflop_per_update``
    alone)."""
    runners = size_runners(sizes, device, options)
    if options.flops_only:
        return {
            name.replace("-", "_"): {"gflop_per_update": gflop_per_update(runner)}
            for name, runner in runners.items()
        }
    small = sizes["hidden"] < 256
    base = options.updates or (50 if small else 20)
    updates = {name: max(2, base // 5) if "seeds" in name else base for name in runners}
    gflop = {name: gflop_per_update(runner) for name, runner in runners.items()}
    rates = time_rows(runners, updates, options.rounds)
    rows = {}
    for name, runner in runners.items():
        achieved = gflop[name] * rates[name]
        rows[name.replace("-", "_")] = {
            "updates_per_s": rates[name],
            "ms_per_update": 1e3 / rates[name],
            "gflop_per_update": gflop[name],
            "gflops": achieved,
            "fraction_of_bare_matmul": achieved / bare,
            "matmul_share": matmul_share(runner, options.profiled),
        }
    return rows


def report(options: argparse.Namespace, device: torch.device) -> dict:
    """The whole run as one JSON-able dict (module docstring)."""
    bare = None if options.flops_only else bare_matmul_gflops(device, options.rounds)
    out = {
        "cpu": cpu_info(),
        "device": device_name(device),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "matmul_gflops": bare,
        "sizes": {},
    }
    if options.bf16_rows and not options.flops_only:
        out["matmul_gflops_bf16"] = bare_matmul_gflops(device, options.rounds, torch.bfloat16)
    measured: dict[str, str] = {}  # repr of sizes -> the size set first measured with them
    for name in options.sizes:
        sizes = profile_sizes(name)
        same = measured.get(repr(sizes))
        if same is not None:  # the same networks as an earlier set: not timed twice
            out["sizes"][name] = {**out["sizes"][same], "same_as": same}
            continue
        measured[repr(sizes)] = name
        out["sizes"][name] = {
            "networks": {**sizes, "ensemble": list(sizes["ensemble"])},
            "methods": measure(sizes, device, options, bare),
        }
    return out


def print_text(result: dict) -> None:
    cpu = result["cpu"]
    print(
        f"device {result['device']} ({cpu['model']}; flags: {', '.join(cpu['flags']) or 'none'}),"
        f" torch {result['torch']}, threads {result['threads']}"
    )
    if result["matmul_gflops"] is not None:  # None with --flops-only
        line = f"bare matmul 8064x256x256: {result['matmul_gflops']:.1f} GFLOP/s fp32"
        if "matmul_gflops_bf16" in result:
            bf16 = result["matmul_gflops_bf16"]
            line += f", {bf16:.1f} bf16 ({bf16 / result['matmul_gflops']:.2f}x)"
        print(line)
    for name, size in result["sizes"].items():
        if "same_as" in size:
            print(f"[{name}] the same networks as [{size['same_as']}]")
            continue
        nets = size["networks"]
        print(
            f"[{name}] networks {nets['hidden']} wide (COMBO 3 layers, the rest 2), "
            f"discriminators {nets['disc_hidden']}, ensemble {'x'.join(map(str, nets['ensemble']))}"
        )
        for method, row in size["methods"].items():
            if "updates_per_s" not in row:  # --flops-only
                print(f"  {method:22s} {row['gflop_per_update']:6.2f} GFLOP per update")
                continue
            unit = "env steps/s" if method == "sac_online" else "updates/s"
            print(
                f"  {method:22s} {row['updates_per_s']:8.1f} {unit:11s} "
                f"{row['ms_per_update']:7.2f} ms  {row['gflop_per_update']:6.2f} GFLOP  "
                f"{row['fraction_of_bare_matmul']:5.0%} of bare matmul  "
                f"matmul share {row['matmul_share']:4.0%}"
            )


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--sizes",
        default="paper,cpu,smoke",
        help="size sets: paper, a stages.yaml profile, or WIDTH/UNITSxLAYERS (e.g. 128/200x4)",
    )
    parser.add_argument("--quick", action="store_true", help="few updates (noisy numbers)")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--bf16", action="store_true", help="time bf16 rows on any CPU")
    parser.add_argument("--stacked", action="store_true", help="time 5-seed stacks on CPU")
    parser.add_argument("--compile", action="store_true", help="time the compiled DOMAIN update")
    parser.add_argument("--updates", type=int, default=None, help="updates per timed round")
    parser.add_argument("--rounds", type=int, default=None, help="interleaved timed rounds")
    parser.add_argument(
        "--flops-only", action="store_true", help="count GFLOP per update, time nothing"
    )
    options = parser.parse_args(argv)
    options.sizes = [s.strip() for s in options.sizes.split(",") if s.strip()]
    options.rounds = options.rounds or (1 if options.quick else 3)
    if options.quick:
        options.updates = options.updates or 3
    options.profiled = 2 if options.quick else 5
    on_gpu = options.device.startswith("cuda")
    options.bf16_rows = options.bf16 or on_gpu or any(f in cpu_info()["flags"] for f in BF16_FLAGS)
    options.stacked_rows = options.stacked or on_gpu
    return options


def main(argv: list[str] | None = None) -> dict:
    options = parse_args(argv)
    if options.threads:
        torch.set_num_threads(options.threads)
    from domain_pipe.core import runtime

    if hasattr(runtime, "retain_freed_memory"):  # as every building command sets it (an older
        runtime.retain_freed_memory()  # checkout, benchmarked beside this one, has none)
    result = report(options, torch.device(options.device))
    if options.json:
        print(json.dumps(result, indent=2))
    else:
        print_text(result)
    return result


if __name__ == "__main__":
    main()
