"""Commands on the store itself: list, show, verify, gc. None of them plans or builds anything
except ``verify --repair``; all of them work on a read-only store (but ``--repair`` and
``gc --delete``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from domain_pipe.cli import ui
from domain_pipe.cli.options import Common, command, parse_age
from domain_pipe.core.errors import UserError
from domain_pipe.orchestration import catalog
from domain_pipe.store.gc import remove_garbage


@command(omit=("profile", "dry_run", "device", "threads"))
def list_artifacts(
    stage: Annotated[
        Optional[str], typer.Argument(help="Only this stage (e.g. train-policy, fit-model).")
    ] = None,
    *,
    common: Common,
) -> None:
    """Every artifact of the store, oldest first: key, node or command, main params,
    score or metrics, date, size, and whether it is a user run (kept by gc).

    \b
    Examples:
      domain-pipe list
      domain-pipe list train-policy --json
    """
    pipeline, _ = common.open(existing=True)
    found = catalog.rows(
        pipeline.store, stage, known_stages=pipeline.spec.stages, stages=pipeline.stages
    )
    if common.json_out:
        ui.emit_json({"store": str(pipeline.store.root), "artifacts": [r.as_json() for r in found]})
        return
    for line in catalog.format_rows(found):
        print(line)
    print(f"{len(found)} artifact(s) in {pipeline.store.root}")


@command(omit=("profile", "dry_run", "device", "threads"))
def show(
    key: Annotated[str, typer.Argument(help="A key, a unique key prefix (>= 4), or STAGE/KEY.")],
    *,
    common: Common,
) -> None:
    """One artifact: manifest summary, inputs, files, metrics, and the command that rebuilds it.

    \b
    Example:
      domain-pipe show 3c7602
    """
    pipeline, _ = common.open(existing=True)
    ref = catalog.find(pipeline.store, key)
    info = catalog.describe(ref, pipeline.store, pipeline.spec.nodes, stages=pipeline.stages)
    if common.json_out:
        ui.emit_json(info)
        return
    for line in catalog.format_show(info):
        print(line)


@command(omit=("profile", "dry_run", "device", "threads"))
def compare(
    keys: Annotated[
        Optional[list[str]],
        typer.Argument(help="train-policy runs: keys, unique key prefixes (>= 4) or STAGE/KEY."),
    ] = None,
    sweep: Annotated[
        Optional[str], typer.Option("--sweep", help="A sweep-table's key: compare its cells.")
    ] = None,
    sort: Annotated[
        Optional[str],
        typer.Option("--sort", help="Sort by this column, high first (e.g. final_score)."),
    ] = None,
    plot: Annotated[
        Optional[str],
        typer.Option(
            "--plot",
            help="Also overlay this eval.jsonl metric over training (normalized_score, "
            "return_mean, q_mean, penalty, omega_entropy, ...): mean ± std over each "
            "variant's seeds.",
        ),
    ] = None,
    out: Annotated[
        Optional[Path],
        typer.Option(
            "--out", help="The --plot figure, .png or .svg [default: compare-METRIC.png]."
        ),
    ] = None,
    *,
    common: Common,
) -> None:
    """Runs side by side: the parameters that differ between them and their final metrics
    (the mean of the last evaluations, never the best); with --plot, a metric over training.

    \b
    Examples:
      domain-pipe compare 3c76 9f2a
      domain-pipe compare --sweep 6e5b --sort final_score
      domain-pipe compare 3c76 9f2a --plot penalty --out penalty.svg
    """
    from domain_pipe.orchestration import compare as comparing

    pipeline, _ = common.open(existing=True)
    comparison = comparing.resolve_runs(pipeline.store, keys or [], sweep)
    rows = comparing.sort_rows(comparison.rows(), sort)
    drawn = None
    if plot is not None:
        out = out or Path(f"compare-{plot}.png")
        variants = comparing.plot(comparison, plot, out)
        drawn = {"path": str(out.resolve()), "metric": plot, "variants": variants}
    if common.json_out:
        ui.emit_json({"differing": comparison.differing, "runs": rows, "plot": drawn})
        return
    header = list(rows[0])
    cells = [[catalog.short_value(row[c]) for c in header] for row in rows]
    widths = [max(len(x) for x in column) for column in zip(header, *cells)]
    for line in [header, *cells]:
        print("  ".join(x.ljust(w) for x, w in zip(line, widths)).rstrip())
    if not comparison.differing:
        print("(the runs have the same params)")
    if drawn is not None:
        print(f"{plot} over training: {drawn['path']}")


@command(omit=("profile", "dry_run"))
def verify(
    repair: Annotated[
        bool,
        typer.Option(
            "--repair",
            help="Move each corrupt artifact aside (to .corrupt/) and rebuild it from its own "
            "manifest, to the same key.",
        ),
    ] = False,
    *,
    common: Common,
) -> None:
    """Re-hash every artifact against its manifest; exit 1 if any file is corrupt or missing
    (with --repair: exit 0 once every corrupt artifact was rebuilt).

    \b
    Examples:
      domain-pipe verify
      domain-pipe verify --repair
    """
    pipeline, _ = common.open(existing=True)
    count = sum(1 for _ in pipeline.store.artifacts())
    damaged = pipeline.store.corrupt()  # every file re-hashed
    problems = [f"{ref.stage}/{ref.key}: {line}" for ref, lines in damaged for line in lines]
    repaired = []
    if repair and damaged:
        outcomes = pipeline.repair(common.compute(), ui.RichHooks(), [ref for ref, _ in damaged])
        repaired = [o.ref for o in outcomes]
    if common.json_out:
        ui.emit_json(
            {
                "artifacts": count,
                "problems": problems,
                "repaired": [f"{r.stage}/{r.key}" for r in repaired],
            }
        )
    else:
        for line in problems:
            print(line)
        for ref in repaired:
            print(f"repaired {ref.stage}/{ref.key} (rebuilt to the same key)")
        fixed = f", {len(repaired)} artifact(s) repaired" if repair else ""
        print(f"{count} artifact(s) checked, {len(problems)} problem(s){fixed}")
    if problems and not repair:
        raise SystemExit(1)


@command(
    omit=("profile", "device", "threads"),
    dry_run=Annotated[bool, typer.Option("--dry-run/--delete", help="List (default) or delete.")],
    defaults={"dry_run": True},
)
def gc(
    include_runs: Annotated[
        bool,
        typer.Option(
            "--include-runs", help="Also remove user runs (artifacts built by stage commands)."
        ),
    ] = False,
    older_than: Annotated[
        Optional[str],
        typer.Option(
            "--older-than", help="With --include-runs: only runs at least this old (7d, 12h, 0s)."
        ),
    ] = None,
    *,
    common: Common,
) -> None:
    """Remove what no target of stages.yaml reaches (under any profile), except user runs:
    artifacts, idle scratch of unfinished runs (never one that is locked or was written in the
    last hour), and temp dirs of dead processes. Lists sizes and ages first.

    \b
    Examples:
      domain-pipe gc
      domain-pipe gc --delete
      domain-pipe gc --delete --include-runs --older-than 30d
    """
    if older_than is not None and not include_runs:
        raise UserError("--older-than applies with --include-runs only")
    age = parse_age(older_than, "--older-than") if older_than is not None else None
    pipeline, _ = common.open(existing=True)
    garbage = pipeline.garbage(include_runs=include_runs, older_than_s=age)
    if not common.dry_run:
        remove_garbage(pipeline.store, garbage)
    verb = "would remove" if common.dry_run else "removed"
    if common.json_out:
        ui.emit_json(
            {
                "dry_run": common.dry_run,
                "items": [
                    {
                        "kind": i.kind,
                        "label": i.label,
                        "path": str(i.path),
                        "bytes": i.bytes,
                        "age_s": i.age_s,
                    }
                    for i in garbage
                ],
                "bytes": garbage.bytes,
            }
        )
        return
    for i in garbage:
        print(
            f"{verb} {i.kind:<8} {i.label:<44} {catalog.human_size(i.bytes):>9}  "
            f"{catalog.human_duration(i.age_s)} old"
        )
    print(
        f"{verb} {len(garbage)} item(s), {catalog.human_size(garbage.bytes)}"
        + (" (dry run: pass --delete to remove)" if common.dry_run else "")
    )


@command(omit=("dry_run", "device", "threads"))
def export_results(
    keys: Annotated[
        Optional[list[str]],
        typer.Argument(help="Artifacts: keys, unique key prefixes (>= 4) or STAGE/KEY."),
    ] = None,
    to: Annotated[
        Optional[Path],
        typer.Option(
            "--to",
            help="The bundle directory: new, empty, or a bundle to add to (merged by key; a "
            "key already there with other bytes refuses).",
        ),
    ] = None,
    target: Annotated[
        Optional[list[str]],
        typer.Option(
            "--target", help="Every built artifact of this target under --profile (repeatable)."
        ),
    ] = None,
    sweep: Annotated[
        Optional[list[str]],
        typer.Option("--sweep", help="A sweep-table's key: the table and its cells (repeatable)."),
    ] = None,
    *,
    common: Common,
) -> None:
    """Write runs as a results bundle: per artifact its manifest (params, dataset and its
    behaviour score, commit, CPU and threads, wall time, metrics), a readable record.json
    and its small files (eval.jsonl, tables, figures), with everything it was made from;
    no weights, checkpoints, replay buffers or datasets. --target takes each node's artifact
    by key, else the newest one of the same node and params (built at another commit).
    `report --results DIR` builds the paper's tables and figures from bundles, so a build can
    span days and machines.

    Into an existing bundle (any target, or keys): the bundle is checked first (a damaged one
    refuses); records merge by key: a key already there with the same file digests is kept as
    it is, one there with other bytes (a rebuild on another CPU) refuses, naming it, since a
    bundle holds one content per key; bundle.json is rewritten from the records.

    \b
    Examples:
      domain-pipe export-results --target table2-hopper --profile cpu --to reports/runs/hopper
      domain-pipe export-results --sweep 6e5b --to my-sweep
      domain-pipe export-results 3c76 9f2a --to shared-runs
    """
    from domain_pipe.orchestration import results

    if to is None:
        raise UserError("--to DIR is required: where the bundle goes")
    if not (keys or target or sweep):
        raise UserError("name what to export: KEY [KEY ...], --target T or --sweep KEY")
    pipeline, prof = common.open(existing=True)
    store = pipeline.store
    roots = [catalog.find(store, key) for key in keys or []]
    for key in sweep or []:
        table = catalog.find(store, key)
        if table.stage != "sweep-table":
            raise UserError(f"--sweep {key}: a {table.stage} artifact, not a sweep-table")
        roots.append(table)
    artifacts, unbuilt = list(store.artifacts()), 0
    for name in target or []:
        plan = pipeline.plan(name, prof)
        built, missing = results.built_nodes(plan, pipeline.status(plan, prof), artifacts)
        roots, unbuilt = roots + built, unbuilt + missing
    if not roots:
        raise UserError(
            f"--target {', '.join(target or [])}: nothing of it is built in {store.root}"
        )
    done = results.export(roots, artifacts, to)
    if common.json_out:
        ui.emit_json({**done.as_json(), "unbuilt": unbuilt})
        return
    print(
        f"exported {len(done.written)} artifact(s) to {to} ({catalog.human_size(done.kept_bytes)}"
        f"; left out {catalog.human_size(done.omitted_bytes)} of weights, buffers and data)"
        + (f"; {len(done.present)} already there" if done.present else "")
        + (f"; {unbuilt} node(s) of the target not built yet" if unbuilt else "")
    )
