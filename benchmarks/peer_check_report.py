"""Peer check (``peer_check.py``): what it prints and writes. The table of both curves by step,
each seed's score with Welch's interval, both sides' settings, Kit's quirks (with their line
numbers in the checkout), the plot, the JSON and the results bundle."""

from __future__ import annotations

import json
import math
import shutil
import statistics
from pathlib import Path

import numpy as np
from peer_check_ours import OurRun
from peer_check_settings import CheckError, Curve, KitSettings


# ------------------------------------------------------------------------------ reporting
def by_step(curves: list[Curve]) -> dict[int, list[float]]:
    table: dict[int, list[float]] = {}
    for curve in curves:
        for step, score in curve:
            table.setdefault(step, []).append(score)
    return table


def mean_std(values: list[float]) -> tuple[float, float | None]:
    """Mean and sample std (n − 1; None for one value)."""
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else None


def cell(values: list[float] | None) -> str:
    if not values:
        return "—"
    mean, std = mean_std(values)
    return f"{mean:7.2f}" + (f" ± {std:5.2f}" if std is not None else "")


def print_table(ours: dict[int, list[float]], kit: dict[int, list[float]]) -> dict:
    """step | ours | Kit | ours − Kit; returns the difference at the last common step and of
    the mean over the last 3 common steps (None without common steps)."""
    print(f"\n{'step':>8} | {'ours':>15} | {'Kit':>15} | {'ours - Kit':>10}")
    print("-" * 58)
    for step in sorted(set(ours) | set(kit)):
        o, k = ours.get(step), kit.get(step)
        diff = f"{mean_std(o)[0] - mean_std(k)[0]:10.2f}" if o and k else f"{'—':>10}"
        print(f"{step:8d} | {cell(o):>15} | {cell(k):>15} | {diff}")
    common = sorted(set(ours) & set(kit))
    if not common:
        print("no evaluation step in common")
        return {"last_step": None, "last": None, "last3": None}

    def gap(steps: list[int]) -> float:
        return statistics.fmean(mean_std(ours[s])[0] - mean_std(kit[s])[0] for s in steps)

    result = {"last_step": common[-1], "last": gap(common[-1:]), "last3": gap(common[-3:])}
    print(
        f"\ndifference (ours − Kit) at the last evaluation, step {common[-1]}: "
        f"{result['last']:+.2f}"
    )
    print(
        f"difference of the means over the last {len(common[-3:])} evaluations: "
        f"{result['last3']:+.2f}"
    )
    return result


def print_final(ours: list[Curve], kit: list[Curve]) -> dict:
    """Each seed's score (the mean of its last evaluations, as the report's), each side's mean,
    and ours − Kit with Welch's 95 % interval over seeds and what it supports
    (``report/peer_checks.py: compare``; no interval under 2 seeds a side). Returns them for
    the JSON."""
    from domain_pipe.report.peer_checks import LAST_EVALS, compare, seed_score

    a, b = [seed_score(c) for c in ours if c], [seed_score(c) for c in kit if c]
    result = {"last_evals": LAST_EVALS} | compare(a, b)
    print(f"\nscore per seed (mean of its last {LAST_EVALS} evaluations):")
    print(f"  ours: {', '.join(f'{x:.2f}' for x in a)}   mean {cell(a).strip()}")
    print(f"  Kit:  {', '.join(f'{x:.2f}' for x in b)}   mean {cell(b).strip()}")
    if result["interval_95"] is None:
        print("  ours − Kit: no interval (it needs 2 seeds a side)")
        return result
    low, high = result["interval_95"]
    print(
        f"  ours − Kit: {result['difference']:+.2f}, Welch 95 % interval [{low:+.2f}, "
        f"{high:+.2f}] over {len(a)} and {len(b)} seeds: {result['reads']}"
    )
    return result


def our_settings(run: OurRun) -> dict:
    """What our run had, from its manifest (and its dynamics model's)."""
    m, sac = run.params["method"], run.params["method"]["sac"]
    ens = run.model_params.get("ensemble", {})
    if m["algo"] == "mopo":
        penalty = {
            "mopo_penalty (c)": m["mopo_penalty"],
            "max ‖σ‖ over": m["mopo_members"],
            "target entropy": sac["target_entropy"],
        }
    else:
        penalty = {
            "cql_lambda (β)": m["cql_lambda"],
            "penalty_states": m["penalty_states"],
            "lse actions per state": m["num_random_actions"]
            + m["num_policy_actions"]
            + m["num_next_actions"],
        }
    return {
        "algo": m["algo"],
        **penalty,
        "rollout_length": m["rollout_length"],
        "backup": "entropy" if sac["backup_entropy"] else "deterministic",
        "actor/critic hidden": f"{sac['actor_hidden']} / {sac['critic_hidden']}",
        "lr actor/critic/alpha": f"{sac['lr_actor']} / {sac['lr_critic']} / {sac['lr_alpha']}"
        " (constant)",
        "batch / real_ratio": f"{sac['batch_size']} / {m['real_ratio']}",
        "rollout_batch / every": f"{m['rollout_batch']} / {m['rollout_every']}",
        "model_retain_epochs": m["model_retain_epochs"],
        "steps / eval_every / eval_episodes": f"{m['total_steps']} / {m['eval_every']} / "
        f"{m['eval_episodes']} (deterministic, one reset seed per episode)",
        "dynamics": f"{ens.get('num_members')} members / {ens.get('num_elites')} elites, "
        f"{ens.get('hidden')}, lr {ens.get('lr')}, max_epochs {ens.get('max_epochs')}",
        "precision": run.params.get("precision"),
    }


def print_settings(title: str, settings: dict) -> None:
    print(f"\n{title}")
    for name, value in settings.items():
        print(f"  {name:<36} {value}")


def kit_settings_text(s: KitSettings, kept: int, total: int) -> dict:
    mean_lr = s.actor_lr * (
        statistics.fmean((1 + math.cos(math.pi * e / s.epoch)) / 2 for e in range(s.epoch))
        if s.lr_schedule == "cosine"
        else 1.0
    )
    if s.algo == "mopo":
        penalty = {
            "algo": "MOPOPolicy (OfflineRL-Kit)",
            "penalty_coef (c)": f"{s.penalty_coef} (max over all {s.n_ensemble} members of ‖σ‖)",
            "target entropy": "-dim(A)",
            "backup": "entropy",
        }
    else:
        penalty = {
            "algo": "COMBOPolicy (OfflineRL-Kit)",
            "cql_weight (β)": s.cql_weight,
            "rho_s": s.rho_s,
            "num_repeat_actions": f"{s.num_repeat_actions} (x3 sets; LSE over 3 per sample)",
            "backup": "deterministic" if s.deterministic_backup else "entropy",
        }
    return {
        **penalty,
        "rollout_length": s.rollout_length,
        "hidden": list(s.hidden_dims),
        "lr actor/critic/alpha": f"{s.actor_lr} / {s.critic_lr} / {s.alpha_lr}",
        "actor lr schedule": f"{s.lr_schedule}"
        + (
            f" over {s.epoch} epochs (mean applied {mean_lr:.3g})"
            if s.lr_schedule == "cosine"
            else ""
        ),
        "batch / real_ratio": f"{s.batch_size} / {s.real_ratio}",
        "rollout_batch / freq": f"{s.rollout_batch_size} / {s.rollout_freq}",
        "model_retain_epochs": f"{s.model_retain_epochs} (buffer "
        f"{s.rollout_batch_size * s.rollout_length * s.model_retain_epochs})",
        "epoch x step_per_epoch / eval_episodes": f"{s.epoch} x {s.step_per_epoch} / "
        f"{s.eval_episodes} (deterministic, env seeded once)",
        "dynamics": f"{s.n_ensemble} members / {s.n_elites} elites, "
        f"{list(s.dynamics_hidden_dims)}, lr {s.dynamics_lr}, max_epochs "
        f"{s.dynamics_max_epochs}, patience {s.max_epochs_since_update}",
        "data": f"Kit's qlearning_dataset kept {kept} of our {total} rows",
    }


def find_line(path: Path, needle: str) -> str:
    """``file:line`` of the first line of ``path`` that holds ``needle`` (``file:?`` if none)."""
    try:
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if needle in line:
                return f"{path.name}:{number}"
    except OSError:
        pass
    return f"{path.name}:?"


def print_quirks(kit_dir: Path, probe: dict | None, s: KitSettings, final_lr: float) -> None:
    src = kit_dir / "offlinerlkit"
    combo, cql = (
        src / "policy" / "model_based" / "combo.py",
        src / "policy" / "model_free" / "cql.py",
    )
    trainer = src / "policy_trainer" / "mb_policy_trainer.py"
    reshape = "value.reshape(batch_size, self._num_repeat_actions, 1)"
    print("\nKit's known quirks")
    if s.algo == "combo":
        print(
            f"  LSE: {find_line(combo, reshape)} and {find_line(cql, reshape)} discard the "
            f"reshape; {find_line(combo, 'cat_q1 = torch.cat')} cats (B*10, 1) values along dim "
            f"1 and {find_line(combo, 'torch.logsumexp(cat_q1')} takes logsumexp(dim=1): over 3 "
            "values per repeated sample (pi(s), pi(s'), uniform), not over 30 actions per state"
        )
    if probe and probe["lse_input_shape"]:
        print(
            f"       measured on Kit's COMBOPolicy.learn: {probe['states']} states x "
            f"{probe['repeats']} repeats -> logsumexp input {tuple(probe['lse_input_shape'])}"
            f", {probe['values_per_lse']} values per LSE (with the reshape it would be "
            f"{tuple(probe['shape_if_reshaped'])})"
        )
    script = kit_dir / "run_example" / f"run_{s.algo}.py"
    print(
        f"  actor LR: {find_line(script, 'CosineAnnealingLR')} CosineAnnealingLR(actor_optim,"
        f" epoch), stepped once per epoch at {find_line(trainer, 'lr_scheduler.step()')}: "
        f"1e-4 -> 0 over the run; this run: {s.lr_schedule}, final actor LR {final_lr:.3g}"
    )


def plot(
    path: Path,
    ours: dict[int, list[float]],
    kit: dict[int, list[float]],
    title: str,
    labels: tuple[str, str],
    behaviour: float | None = None,
) -> None:
    """Both curves (mean, and a ±1 sample-std band over seeds when there are several), and
    the dataset's behaviour score as a dashed line when it is known."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.8))
    lowest = 0.0
    for table, label, color in (
        (ours, labels[0], "C0"),
        (kit, labels[1], "C3"),
    ):
        if not table:
            continue
        steps = sorted(table)
        stats = [mean_std(table[s]) for s in steps]
        means = np.array([m for m, _ in stats])
        ax.plot(steps, means, marker="o", color=color, label=label)
        if all(sd is not None for _, sd in stats):
            sds = np.array([sd for _, sd in stats])
            ax.fill_between(steps, means - sds, means + sds, color=color, alpha=0.2)
            lowest = min(lowest, float((means - sds).min()))
        lowest = min(lowest, float(means.min()))
    if behaviour is not None:
        ax.axhline(
            behaviour,
            color="0.4",
            ls="--",
            lw=1,
            label=f"the data's mean episode score {behaviour:.1f}",
        )
    ax.set_ylim(bottom=lowest)
    ax.set_xlim(left=0)
    ax.set_xlabel("gradient steps")
    ax.set_ylabel("D4RL normalised score")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def weight_text(s: KitSettings) -> str:
    return f"c {s.penalty_coef}" if s.algo == "mopo" else f"β {s.cql_weight}"


def title_of(
    algo: str, dataset: str, source: str, profile: str, seeds: list[int], s: KitSettings
) -> str:
    origin = "generated by domain-pipe" if source.startswith("generated") else source
    data = f"{dataset} ({origin})"
    n = len(seeds)
    band = ", band ±1 sample std" if n > 1 else ""
    return (
        f"{algo.upper()}, ours vs OfflineRL-Kit, on {data}\nprofile {profile}, "
        f"H {s.rollout_length}, {weight_text(s)}, {s.steps} steps, "
        f"seed{'s' if n > 1 else ''} {','.join(map(str, seeds))}, {s.eval_episodes} eval "
        f"episode{'s' if s.eval_episodes > 1 else ''} per point, n = {n} "
        f"seed{'s' if n > 1 else ''}{band}"
    )


def write_outputs(
    payload_: dict, out: Path, json_out: Path | None, seeds: list[int], s: KitSettings
) -> Path:
    """The PNG of both curves and the JSON beside it."""
    ours = by_step([r["curve"] for r in payload_["ours"]["runs"]])
    kit = by_step([k["curve"] for k in payload_["kit"]["runs"]])
    dataset = payload_["dataset"]
    title = title_of(
        payload_["algo"], dataset["name"], str(dataset.get("source") or ""),
        payload_["profile"], seeds, s,
    )  # fmt: skip
    labels = (
        f"ours (domain-pipe --algo {payload_['algo']})",
        f"OfflineRL-Kit {payload_['kit']['commit']} {payload_['algo'].upper()} "
        f"(actor LR {s.lr_schedule})",
    )
    plot(out, ours, kit, title, labels, dataset.get("behaviour_score"))
    json_path = json_out or out.with_suffix(".json")
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(payload_, indent=1, default=str) + "\n")
    print(f"\nwrote {out} and {json_path}")
    return json_path


def to_bundle(bundle: Path, json_path: Path, png: Path, name: str) -> None:
    """The check's JSON and PNG into a results bundle, as ``peer-checks/NAME.*`` (NAME:
    ``check_name``, ALGO-DATASET[-evidence])
    (``report --results BUNDLE`` shows them: ``domain_pipe/report/peer_checks.py``); a new
    directory becomes a bundle. A later check of the same name (a merge of more seeds)
    replaces the earlier one."""
    from domain_pipe.core.errors import UserError
    from domain_pipe.orchestration import results
    from domain_pipe.report.peer_checks import PEER_DIR

    try:
        results.check_target(bundle)
    except UserError as e:
        raise CheckError(f"--bundle: {e}") from None
    (bundle / PEER_DIR).mkdir(parents=True, exist_ok=True)
    if not (bundle / results.INDEX).is_file():
        results.write_index(bundle)
    for src, suffix in ((json_path, ".json"), (png, ".png")):
        shutil.copyfile(src, bundle / PEER_DIR / f"{name}{suffix}")
    print(f"added to the results bundle {bundle}: {PEER_DIR}/{name}.json and .png")
