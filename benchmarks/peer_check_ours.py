"""Peer check (``peer_check.py``): our side. ``train-policy`` through the in-process CLI at
Kit's suggested H and weight or at the evidence's settings, its curve, params, model and
dataset read from the store, and Kit's schedule mapped from ours (``kit_settings``)."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from peer_check_settings import (
    KIT_ROLLOUT_BATCH,
    KIT_SUGGESTED,
    KIT_WEIGHT,
    OUR_WEIGHT,
    CheckError,
    Curve,
    KitSettings,
    kit_defaults,
)


# ------------------------------------------------------------------------------ our side
@dataclass
class OurRun:
    seed: int
    key: str
    cached: bool
    curve: Curve
    params: dict  # the train-policy params as run (method, seed, precision, compile)
    model_params: dict  # the fit-model params of its dynamics model
    dataset_path: Path
    dataset_key: str
    dataset_meta: dict
    wall_s: float | None


def run_cli(argv: list[str]) -> dict:
    """``domain-pipe ARGV`` in this process; its one JSON result (--json), or CheckError with
    the CLI's message and exit code."""
    from domain_pipe.cli import main

    out, code = io.StringIO(), 0
    with contextlib.redirect_stdout(out):
        try:
            main(argv)
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    lines = [line for line in out.getvalue().splitlines() if line.strip()]
    try:
        result = json.loads(lines[-1]) if lines else {}
    except ValueError:
        result = {"error": lines[-1]}
    if code != 0:
        name = " ".join(argv[:2]) if argv[0] == "dataset" else argv[0]
        raise CheckError(f"domain-pipe {name}: {result.get('error', 'failed')}", code)
    return result


def store_args(args: argparse.Namespace) -> list[str]:
    return ["--profile", args.profile] + (["--store", str(args.store)] if args.store else [])


def ensure_dataset(args: argparse.Namespace) -> None:
    """``dataset info``; ``make-dataset ENV medium-replay`` (cached) when it is not built, or
    CheckError with --no-build."""
    info = run_cli(["dataset", "info", args.dataset, *store_args(args), "--json"])
    if info.get("built"):
        return
    if args.no_build:
        raise CheckError(f"--no-build: {info.get('message', f'{args.dataset} is not built')}")
    building = ", ".join(info.get("would_build", []))
    print(f"ours: building {args.dataset} ({building})", file=sys.stderr)
    compute = ["--threads", str(args.threads), "--device", args.device]
    env, level = args.dataset.split("-", 1)
    run_cli(["make-dataset", env, level, *store_args(args), *compute, "--json"])


def run_ours(args: argparse.Namespace, seed: int) -> OurRun:
    """Our COMBO or MOPO, one seed, through the CLI: under ``--settings kit`` at Kit's
    suggested H and weight for the dataset (``KIT_SUGGESTED``; a --set of the same field
    wins), under ``--settings evidence`` as the evidence runs it (no --set: the key of the
    graph's ``t2-ALGO-DATASET-sSEED`` node); its curve, params, model and dataset."""
    from domain_pipe.store.store import Store

    argv = ["train-policy", "--dataset", args.dataset, "--algo", args.algo, "--seed", str(seed)]
    if args.settings == "kit":
        horizon, weight = KIT_SUGGESTED[(args.algo, args.dataset)]
        argv += ["--set", f"method.rollout_length={horizon}"]
        argv += ["--set", f"method.{OUR_WEIGHT[args.algo]}={weight}"]
    argv += store_args(args) + ["--threads", str(args.threads), "--device", args.device]
    argv += (["--steps", str(args.steps)] if args.steps else []) + ["--json"]
    for assignment in args.set or []:
        argv += ["--set", assignment]
    result = run_cli(argv)
    store = Store(Path(result["path"]).parent.parent)
    ref = store.get("train-policy", result["key"])
    inputs = ref.manifest["inputs"]
    dataset, model = store.get(**inputs["dataset"]), store.get(**inputs["model"])
    if dataset is None or not dataset.file("dataset").is_file():
        raise CheckError(f"the dataset of train-policy {ref.key} is missing from {store.root}")
    return OurRun(
        seed=seed,
        key=ref.key,
        cached=bool(result.get("cached")),
        curve=read_our_curve(ref.file("eval_log")),
        params=ref.manifest["params"],
        model_params=model.manifest["params"] if model else {},
        dataset_path=dataset.file("dataset"),
        dataset_key=dataset.key,
        dataset_meta=dataset.manifest.get("dataset") or {},
        wall_s=(ref.manifest.get("timing") or {}).get("wall_s"),
    )


def read_our_curve(path: Path) -> Curve:
    """(step, normalised score) from our eval.jsonl."""
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [
        (int(r["step"]), float(r["normalized_score"]))
        for r in records
        if r.get("normalized_score") is not None
    ]


def kit_settings(args: argparse.Namespace, runs: list[OurRun]) -> KitSettings:
    """Kit's schedule from ours (step_per_epoch = eval_every, epoch = steps // eval_every);
    under ``--settings evidence`` also ours's H, weight and rollout batch (an explicit
    --kit-rollout-batch wins), else Kit's suggested H and weight and its 50 000."""
    methods = [r.params["method"] for r in runs]
    schedule = {(m["total_steps"], m["eval_every"], m["eval_episodes"]) for m in methods}
    fields = kit_defaults(args.algo, args.dataset)
    rollout_batch = args.kit_rollout_batch or KIT_ROLLOUT_BATCH
    if args.settings == "evidence":
        ran = {(m["rollout_length"], m[OUR_WEIGHT[args.algo]], m["rollout_batch"]) for m in methods}
        if len(ran) != 1:
            raise CheckError(f"our seeds ran different H, weight or rollout batch: {sorted(ran)}")
        horizon, weight, batch = ran.pop()
        fields |= {"rollout_length": horizon, KIT_WEIGHT[args.algo]: weight}
        rollout_batch = args.kit_rollout_batch or batch
    if len(schedule) != 1 or len({r.dataset_key for r in runs}) != 1:
        raise CheckError(f"our seeds ran different schedules or datasets: {sorted(schedule)}")
    total, every, episodes = schedule.pop()
    if total < every:
        raise CheckError(f"{total} steps < eval_every {every}: no evaluation on either side")
    if total % every:
        print(
            f"note: {total} steps is not a multiple of eval_every {every}; Kit runs "
            f"{total // every * every}",
            file=sys.stderr,
        )
    return KitSettings(
        algo=args.algo,
        dataset=args.dataset,
        **fields,
        epoch=total // every,
        step_per_epoch=every,
        eval_episodes=episodes,
        lr_schedule=args.kit_lr_schedule,
        dynamics_max_epochs=args.dynamics_max_epochs,
        rollout_batch_size=rollout_batch,
        rollout_freq=args.kit_rollout_freq,
    )
