"""Commands on targets of stages.yaml: repro, status, dag, report."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import Annotated, Optional

import typer

from domain_pipe.cli import ui
from domain_pipe.cli.options import (
    Common,
    Given,
    JobsOpt,
    SeedOpt,
    SetOpt,
    StackOpt,
    command,
    set_overrides,
    stack_seeds,
)
from domain_pipe.cli.show import final_outputs, print_status, toy_claims
from domain_pipe.core.errors import UserError
from domain_pipe.core.runtime import available_cores
from domain_pipe.orchestration import executors, workflows
from domain_pipe.orchestration.parallel import run_parallel

TargetArg = Annotated[
    str,
    typer.Argument(help="A target or node of stages.yaml (e.g. toy, fig4)."),
]
ReproExecutorOpt = Annotated[
    str,
    typer.Option(
        "--executor",
        help="Where nodes build: local (worker processes here, --jobs) | ray (Ray tasks on a "
        "cluster: one CPU per --threads thread each, and one GPU with --device cuda; --store "
        "and the graph file must be at the same path on every node, e.g. a shared "
        "filesystem).",
    ),
]
ReproAddressOpt = Annotated[
    Optional[str],
    typer.Option(
        "--address",
        help="ray: the cluster to run on: auto (the one `ray start` runs on this machine, or "
        "$RAY_ADDRESS) | HOST:PORT (its head node) [default: start a local Ray instance on "
        "this machine's cores, shut down after].",
        show_default=False,
    ),
]


@command(
    dry_run=Annotated[bool, typer.Option("--dry-run", help="Show what would run; run nothing.")]
)
def repro(
    target: TargetArg,
    set_: SetOpt = None,
    seed: Annotated[
        Optional[int], typer.Option("--seed", help="Seed (>= 0) of every stage that has one.")
    ] = None,
    stack: StackOpt = None,
    jobs: JobsOpt = None,
    executor: ReproExecutorOpt = "local",
    address: ReproAddressOpt = None,
    *,
    common: Common,
) -> None:
    """Build a target: run every stale or missing stage upstream first, reuse the rest; then
    say where its figures and tables are (and, for the toy, whether the paper's claims held).

    Independent nodes build side by side (--jobs, one process and one torch thread each; the
    log says which run beside which), or as Ray tasks on a cluster (--executor ray, each
    node as soon as its inputs are published). A failing node stops the nodes that need it,
    the others go on; the error names both (exit 1, or 2 for bad input). Ctrl-C stops them
    all and a rerun resumes each.

    \b
    Examples:
      domain-pipe repro toy
      domain-pipe repro toy --jobs 1 --threads 2
      domain-pipe repro fig4 --profile smoke --dry-run
      domain-pipe repro toy --set toy-domain-s0.method.cql_lambda=1
      domain-pipe repro paper --executor ray --address auto --device cuda --store /shared/artifacts
    """
    if jobs is not None and jobs < 1:
        raise UserError(f"--jobs: must be > 0, got {jobs}")
    if executor not in executors.EXECUTORS:
        raise UserError(
            f"--executor: must be one of {', '.join(executors.EXECUTORS)}, got {executor!r}"
        )
    if address is not None and executor != "ray":
        raise UserError("--address: a Ray cluster's address, only with --executor ray")
    if executor == "ray":
        executors.require_ray()
    pipeline, prof = common.open()
    overrides = set_overrides(set_)
    with Given({"seed": ("--seed", seed)}).named():
        plan = pipeline.plan(target, prof, overrides, seed)
    from domain_pipe.orchestration import cost_estimate  # numpy, via the bundles: not for --help

    statuses = pipeline.status(plan, prof)
    records = cost_estimate.built_records(pipeline.store.artifacts(), pipeline.runner.stages_file)
    cost = cost_estimate.estimate(plan, statuses, records)
    if common.dry_run:
        ui.note_if_no_store(pipeline)
        extra = {"estimate": cost.as_json()}
        print_status(target, prof, statuses, common.json_out, True, plan, extra)
        if not common.json_out:
            print(cost.line(jobs or (1 if executor == "ray" else available_cores())))
        return
    said = None if common.json_out or not cost.to_build else cost  # said once the build starts
    # a variant no target reaches is the user's: keep it
    user = "repro" if overrides or seed is not None else None
    if executor == "ray":
        outcomes = build_on_ray(pipeline, plan, prof, common, jobs, user, stack, address, said)
    else:
        outcomes = build(pipeline, plan, prof, common, jobs, user, stack, said)
    ran = sum(not o.cached for o in outcomes)
    outputs, claims = final_outputs(plan, outcomes), toy_claims(outcomes)
    if common.json_out:
        ui.emit_json(
            {
                "target": target,
                "profile": prof,
                "ran": ran,
                "stages": [o.as_json() for o in outcomes],
                "outputs": dict(outputs),
                "claims": claims,
            }
        )
        return
    for o in outcomes:
        print(f"{'cached' if o.cached else 'built ':<6}  {o.node:<24} {o.ref.stage}/{o.ref.key}")
    verdict = (
        "up to date, nothing ran (all cached)"
        if ran == 0
        else f"{ran} stage(s) ran, {len(outcomes) - ran} cached"
    )
    print(f"{target} [{prof}]: {verdict}")
    if outputs:
        print("figures and tables:")
        for name, path in outputs:
            print(f"  {name:<32} {path}")
    for line in claims:
        print(line)


def build(
    pipeline: ui.Pipeline,
    plan: list,
    prof: str,
    common: Common,
    jobs: int | None,
    user: str | None,
    stack: bool | None,
    cost: object | None = None,
) -> list:
    """Make a plan's nodes: ``jobs`` at a time in worker processes (``run_parallel``) where
    more than one node is to be built, else here, one after another with all the threads.
    ``cost`` (a ``cost_estimate.Estimate``) is said as the build starts."""
    jobs = jobs or available_cores()
    missing = sum(pipeline.store.get(p.stage.name, p.key) is None for p in plan)
    if jobs == 1 or missing < 2:
        device = common.compute()
        ui.warn_emulated_bf16(pipeline, plan, device)
        _say_cost(cost, 1)
        stacked = stack_seeds(stack, device)
        return pipeline.run(plan, prof, device, ui.RichHooks(), user=user, stack=stacked)
    threads = common.threads or 1
    if jobs * threads > available_cores():
        ui.err_console.print(
            f"warning: {jobs} jobs × {threads} threads > {available_cores()} cores: OpenMP "
            "threads will spin-wait on shared cores (10-40x slower)",
            markup=False,
            highlight=False,
        )
    device = ui.setup_compute(common.device, 1)  # the driver only plans and checks the cache
    ui.warn_emulated_bf16(pipeline, plan, device)
    ui.err_console.print(
        f"{len(plan)} node(s), {missing} to build: up to {jobs} at a time, {threads} torch "
        "thread(s) each",
        markup=False,
        highlight=False,
    )
    _say_cost(cost, jobs)
    stacked = stack_seeds(stack, device)
    return run_parallel(pipeline, plan, prof, device, jobs, threads, ui.RichHooks(), user, stacked)


def _say_cost(cost, jobs: int) -> None:
    """The plan's cost estimate on stderr (nothing when ``cost`` is None)."""
    if cost is not None:
        ui.err_console.print(cost.line(jobs), markup=False, highlight=False)


def build_on_ray(
    pipeline: ui.Pipeline,
    plan: list,
    prof: str,
    common: Common,
    jobs: int | None,
    user: str | None,
    stack: bool | None,
    address: str | None,
    cost: object | None = None,
) -> list:
    """Make a plan's missing nodes as Ray tasks (``run_parallel`` on a ``RayPool``): each holds
    --threads CPUs (default 1) and, on CUDA, one GPU; at most --jobs out at once [default: as
    many as the cluster holds]. With nothing to build, no cluster is needed."""
    ui.setup_compute("cpu", 1)  # the driver only plans and checks the cache: no torch
    missing = sum(pipeline.store.get(p.stage.name, p.key) is None for p in plan)
    if missing == 0:
        return pipeline.run(plan, prof, "cpu", ui.RichHooks(), user=user)
    threads = common.threads or 1
    with executors.ray_cluster(address) as cluster:
        device = cluster.device(common.device)
        gpus = 1.0 if device == "cuda" else 0.0
        slots = jobs or cluster.slots(threads, gpus)
        ui.warn_emulated_bf16(pipeline, plan, device)
        gpu = ", 1 GPU" if gpus else ""
        ui.err_console.print(
            f"{len(plan)} node(s), {missing} to build on Ray ({cluster.where}: "
            f"{cluster.cpus:g} CPUs, {cluster.gpus:g} GPUs): up to {slots} at a time, "
            f"{threads} CPU(s){gpu} and {threads} torch thread(s) each; store "
            f"{pipeline.store.root} (every node must see it at this path)",
            markup=False,
            highlight=False,
        )
        _say_cost(cost, slots)
        stacked = stack_seeds(stack, device)

        def pool(n: int) -> executors.RayPool:
            return executors.RayPool(n, cpus=float(threads), gpus=gpus)

        return run_parallel(
            pipeline, plan, prof, device, slots, threads, ui.RichHooks(), user, stacked, pool
        )


@command(omit=("dry_run", "device", "threads"))
def status(
    target: TargetArg,
    why: Annotated[
        bool, typer.Option("--why", help="Name the first field that differs from the cached run.")
    ] = False,
    set_: SetOpt = None,
    seed: SeedOpt = None,
    *,
    common: Common,
) -> None:
    """Each stage of a target: cached, stale or missing (and why, with --why). Runs nothing
    and writes nothing (works on a read-only store).

    \b
    Example:
      domain-pipe status toy --why
    """
    pipeline, prof = common.open(existing=True)
    with Given({"seed": ("--seed", seed)}).named():
        plan = pipeline.plan(target, prof, set_overrides(set_), seed)
    print_status(target, prof, pipeline.status(plan, prof), common.json_out, why, plan)


@command(omit=("dry_run", "device", "threads", "json_out"))
def dag(target: TargetArg, *, common: Common) -> None:
    """Print a target's graph as a mermaid flowchart, with each node's state.

    \b
    Example:
      domain-pipe dag toy > toy.mmd
    """
    pipeline, prof = common.open()
    plan = pipeline.plan(target, prof)
    ui.note_if_no_store(pipeline)
    print(pipeline.mermaid(plan, pipeline.status(plan, prof)))


@command(omit=("dry_run", "device", "threads"))
def report(
    out: Annotated[
        Optional[Path],
        typer.Option(
            "--out",
            help="Where the report's files go [default: reports; with --runs or --all-runs: "
            "STORE-runs-report beside the store].",
            show_default=False,
        ),
    ] = None,
    runs: Annotated[
        Optional[list[str]],
        typer.Option(
            "--runs",
            help="A report of your own runs instead: train-policy runs and sweep tables, by "
            "key, unique prefix or STAGE/KEY (repeatable).",
        ),
    ] = None,
    all_runs: Annotated[
        bool,
        typer.Option("--all-runs", help="A report of every run and sweep your commands made."),
    ] = False,
    results: Annotated[
        Optional[list[Path]],
        typer.Option(
            "--results",
            help="Results bundles (from export-results) to build the report from (repeatable), "
            "or a directory of bundles whose index.json orders them (reports/runs); alone, or "
            "with --store beside them. Each bundle is checked first (its index, each file's "
            "size and sha256): a damaged one refuses. A run in several counts once, by key, "
            "read from the first; a bundle's record of a node built by other code is taken by "
            "node and params.",
        ),
    ] = None,
    *,
    common: Common,
) -> None:
    """Rebuild the paper's tables and figures (Tables 2, 5, 44, cost; Figures 4, 6, 7, 8) from
    whatever the store holds, beside the paper's own numbers; missing cells are marked with
    the repro command that builds them. The report is itself a cached artifact (a rerun with
    no new artifacts is a cache hit); its files are copied to --out. With --runs or
    --all-runs: your own runs instead (a params × score table, the learning curves of each
    dataset overlaid, the sweeps' summaries).

    \b
    Examples:
      domain-pipe report --profile smoke
      domain-pipe repro paper --profile cpu && domain-pipe report --profile cpu
      domain-pipe report --profile cpu --results reports/runs --out reports
      domain-pipe report --profile cpu --results reports/runs/toy --out /tmp/toy-report
      domain-pipe report --runs 6e5b --runs 3c76
    """
    if out is not None and out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: not a directory")
    if results and (runs or all_runs):
        raise UserError("--results builds the paper's report; --runs and --all-runs read a store")
    pipeline, prof = common.open()
    if results:
        use_store = common.store is not None or bool(os.environ.get(ui.STORE_ENV))
        report_from_results(pipeline, prof, results, use_store, out, common.json_out)
        return
    if not any(True for _ in pipeline.store.artifacts()):
        raise UserError(no_store_message(pipeline.store.root, prof))
    if runs or all_runs:
        report_runs(pipeline, runs or [], all_runs, out, common.json_out)
        return
    out = out or Path("reports")
    planned, inputs = workflows.plan_report(pipeline, prof)
    ui.setup_compute("cpu", None)
    outcome = pipeline.execute(planned, inputs, prof, "cpu", ui.RichHooks(), user="report")
    ref = outcome.ref
    prov = ref.manifest["provenance"]
    used = list({r.key: r for r in inputs.values()}.values())
    source = (
        f"{len(used)} artifacts of store `{store_label(pipeline.store.root)}` (report artifact "
        f"`{ref.key}`)"
    )
    head = report_head(prof, pipeline.spec.profiles[prof], prov, source)
    provenance = provenance_block(results_commits(used), [], {}, [])
    written = publish_report(ref.path, ref.manifest["outputs"].values(), out, head, provenance)
    if common.json_out:
        ui.emit_json(
            {**outcome.as_json(), "out": str(out), "files": [str(out / f) for f in written]}
        )
        return
    what = "reused cached report" if outcome.cached else "built report"
    missing = outcome.ref.manifest["metrics"]["missing"]
    print(f"{what} {outcome.ref.key}: {len(inputs)} artifacts, {missing} missing")
    print(f"  {out / 'README.md'}")


def report_runs(
    pipeline: ui.Pipeline, names: list[str], all_runs: bool, out: Path | None, json_out: bool
) -> None:
    """``report --runs`` / ``--all-runs``: ``compare.runs_report`` of the named runs (or of
    every user run) into --out, by default ``STORE-runs-report`` beside the store."""
    from domain_pipe.orchestration import compare

    store = pipeline.store
    named = [*names, *(compare.user_runs(store) if all_runs else [])]
    if not named:
        raise UserError(f"--all-runs: no train-policy run or sweep of yours in {store.root}")
    comparison = compare.resolve_runs(store, named)
    out = out or store.root.parent / f"{store.root.name}-runs-report"
    written = compare.runs_report(comparison, out)
    if json_out:
        ui.emit_json({"out": str(out), "files": [str(out / f) for f in written]})
        return
    print(f"report of {len(comparison.runs)} runs, {len(comparison.tables)} sweep(s):")
    print(f"  {out / 'README.md'}")


REPORT_INDEX = ".report-files"  # in --out: what the last report wrote there


def store_label(root: Path) -> str:
    """The store as a reader can find it: relative to the working directory where it lies
    under it (``artifacts``), else its absolute path."""
    try:
        return str(root.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(root.resolve())


def report_from_results(
    pipeline: ui.Pipeline,
    profile: str,
    bundles: list[Path],
    use_store: bool,
    out: Path | None,
    json_out: bool,
) -> None:
    """``report --results``: the paper's report from results bundles (and the store, when one
    was named), written straight to --out (not cached: the bundles are not store artifacts);
    the header lists the commits and machines the artifacts were built at."""
    import tempfile

    from domain_pipe.orchestration import results
    from domain_pipe.stages.report import write_report

    loaded = results.load(bundles)
    inputs, missing = workflows.report_inputs(pipeline, profile, loaded.refs, use_store)
    planned = pipeline.plan_stage(
        "report", profile, {"profile": profile, "missing": missing}, inputs
    )
    used = list({ref.key: ref for ref in inputs.values()}.values())
    not_read = {
        path / name: why for path in bundles for name, why in results.expand(path).not_read.items()
    }
    names = ", ".join(f"`{store_label(b)}`" for b in bundles)
    store = f" and store `{store_label(pipeline.store.root)}`" if use_store else ""
    source = f"{len(used)} artifacts of {len(loaded.bundles)} results bundle(s) in {names}{store}"
    provenance = provenance_block(
        results.commits(used), [store_label(b) for b in loaded.bundles], not_read,
        loaded.conflicts,
    )  # fmt: skip
    out = out or Path("reports")
    with tempfile.TemporaryDirectory(prefix="domain-pipe-report-") as tmp:
        write_report(Path(tmp), planned.params, inputs, results.side_files(loaded.bundles))
        add_peer_checks(Path(tmp), loaded.bundles)
        files = sorted(p.relative_to(tmp).as_posix() for p in Path(tmp).rglob("*") if p.is_file())
        command = " ".join(f"--results {store_label(b)}" for b in bundles)
        head = report_head(
            profile,
            pipeline.spec.profiles[profile],
            pipeline.runner.provenance("cpu"),
            source,
            command,
        )
        written = publish_report(Path(tmp), files, out, head, provenance)
    if json_out:
        ui.emit_json(
            {
                "out": str(out),
                "files": [str(out / f) for f in written],
                "artifacts": len(used),
                "missing": len(missing),
                "commits": results.commits(used),
            }
        )
        return
    print(
        f"built report from {len(loaded.bundles)} bundle(s): {len(used)} artifacts, "
        f"{len(missing)} missing"
    )
    print(f"  {out / 'README.md'}")


def add_peer_checks(report_dir: Path, bundles: list[Path]) -> None:
    """The bundles' peer checks (``report/peer_checks.py``) as the report's last section, and
    their numbers in results.json; nothing when the bundles hold none."""
    from domain_pipe.report.paper_report import add_section
    from domain_pipe.report.peer_checks import peer_checks, peer_section, peer_summary

    checks = peer_checks(bundles)
    if not checks:
        return
    text, numbers = peer_section(checks, report_dir)
    readme = report_dir / "README.md"
    readme.write_text(add_section(readme.read_text(), "Peer checks", text, peer_summary(checks)))
    results_json = report_dir / "results.json"
    results = json.loads(results_json.read_text()) | {"peer_checks": numbers}
    results_json.write_text(json.dumps(results, indent=2))


COMMITTED_REPORT = "domain-pipe report --profile cpu --results reports/runs --out reports"


def no_store_message(root: Path, profile: str) -> str:
    """``report`` on an empty store, in one line: where a clone's bundles are (reports/runs
    under the working directory), the command that rebuilds the committed report from them."""
    if (Path("reports/runs") / "index.json").is_file():
        return (
            f"--store {store_label(root)}: no artifacts there, nothing to report; the committed "
            f"report rebuilds from its results bundles in seconds: {COMMITTED_REPORT}"
        )
    return (
        f"--store {root}: no artifacts there, nothing to report (build something first, e.g. "
        f"domain-pipe repro toy --profile {profile}, give the store that holds them, or "
        "--results DIR for results bundles)"
    )


def results_commits(refs) -> list[dict]:
    from domain_pipe.orchestration import results

    return results.commits(refs)


def report_head(profile: str, budget: str, prov: dict, source: str, results_flags: str = "") -> str:
    """The lines under the report's title: the command, the commit and CPU it ran at, how many
    artifacts it read from where (``source``; the details are in ``provenance_block``), and the
    profile's budget."""
    dirty = " (with uncommitted changes)" if prov.get("dirty") else ""
    flags = f" {results_flags}" if results_flags else ""
    return (
        f"<!-- generated by `domain-pipe report --profile {profile}`: do not edit -->\n"
        f"Generated by `domain-pipe report --profile {profile}{flags}` at commit "
        f"`{prov.get('commit')}`{dirty} on {prov.get('cpu') or 'an unknown CPU'}, from "
        f"{source} (Provenance, below the summary, says where and when each was built).\n\n"
        f"Profile `{profile}`: {budget}. Each section names the artifacts it read; "
        "each of our rows its data and budget.\n\n"
    )


def provenance_block(
    commits: list[dict], bundles: list[str], not_read: dict, conflicts: list[dict]
) -> str:
    """A collapsed block: the bundles read (in order) and those not read with why, one row per
    commit the artifacts were built at (CPUs, count, dates), and the keys two bundles hold with
    other bytes (which was read)."""
    lines = ["<details><summary>Provenance</summary>", ""]
    if bundles:
        lines += [
            "Results bundles read, in this order (a key in two is read from the first): "
            + ", ".join(f"`{b}`" for b in bundles)
            + ".",
            "",
        ]
    if not_read:
        lines += [
            "Present, not read: "
            + "; ".join(f"`{store_label(Path(p))}` ({why})" for p, why in not_read.items())
            + ".",
            "",
        ]
    lines += [
        "| built at commit | CPU | artifacts | first finished | last finished |",
        "|---|---|---|---|---|",
        *(
            f"| `{(c['commit'] or 'unknown')[:12]}` | {', '.join(c['cpus'])} | {c['artifacts']} "
            f"| {c['first'] or '?'} | {c['last'] or '?'} |"
            for c in commits
        ),
        "",
    ]
    if conflicts:
        lines += [
            "Keys two bundles hold with other bytes (a key names the code and the inputs, not "
            "the bytes: a build on another CPU rounds otherwise); the report reads the first:",
            "",
            "| artifact | node | read from (built on) | also in (built on) |",
            "|---|---|---|---|",
            *(
                f"| `{c['stage']}/{c['key'][:8]}` | {c['node'] or '-'} | "
                f"`{store_label(c['read'])}` ({c['read_cpu']}) | `{store_label(c['other'])}` "
                f"({c['other_cpu']}) |"
                for c in conflicts
            ),
            "",
        ]
    lines += ["</details>", ""]
    return "\n".join(lines)


def publish_report(
    src: Path, files: Iterable[str], out: Path, head: str, provenance: str = ""
) -> list[str]:
    """Copy a report's ``files`` (relative paths under ``src``) to ``out``, README.md with
    ``head`` under its title and ``provenance`` after its summary (the first section); files
    the previous report wrote there and this one does not are removed, nothing else."""
    files = list(files)
    out.mkdir(parents=True, exist_ok=True)
    index = out / REPORT_INDEX
    previous = index.read_text().split("\n") if index.exists() else []
    for rel in previous:
        if rel and rel not in files:
            (out / rel).unlink(missing_ok=True)
    written = []
    for rel in files:
        target = out / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        if rel == "README.md":
            title, _, rest = (src / rel).read_text().partition("\n")
            rest = rest.lstrip()
            if provenance:
                cut = rest.find("\n## ", 1) + 1 if rest.startswith("## Summary") else 0
                rest = rest[:cut] + provenance + "\n" + rest[cut:]
            target.write_text(f"{title}\n\n{head}{rest}")
        else:
            shutil.copyfile(src / rel, target)
        written.append(str(target))
    index.write_text("\n".join(files) + "\n")
    return written
