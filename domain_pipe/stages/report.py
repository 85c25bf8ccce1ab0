"""Stage ``report``: the paper's tables and figures from whatever the store holds.

Inputs ``in_<target>/<node>`` (any number, none included): the artifacts of the report's
targets that exist, each under the target it serves (``workflows.report_inputs`` picks them).
``missing`` names the nodes that do not exist yet, so the key changes when one is built and a
rerun with nothing new is a cache hit. ``report/paper_report.py`` writes the files.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from domain_pipe.data.checks import require_nonnegative, require_positive
from domain_pipe.store.stage import RunContext, StageResult, StageSpec
from domain_pipe.store.store import ArtifactRef

INPUT_PREFIX = "in_"


@dataclass(frozen=True)
class ReportParams:
    profile: str = "cpu"  # the profile whose targets the report shows (named in the report)
    missing: tuple[str, ...] = ()  # "<target>/<node>" of every node not in the store
    bootstrap: int = 2000  # rliable's stratified-bootstrap resamples per interval
    seed: int = 0  # seeds rliable's bootstrap

    def __post_init__(self) -> None:
        require_positive(self, "bootstrap")
        require_nonnegative(self, "seed")


def input_name(target: str, node: str) -> str:
    return f"{INPUT_PREFIX}{target}/{node}"


def run(ctx: RunContext) -> StageResult:
    params: ReportParams = ctx.params
    results = write_report(ctx.out_dir, params, ctx.inputs)
    outputs = {
        p.relative_to(ctx.out_dir).as_posix(): p.relative_to(ctx.out_dir).as_posix()
        for p in sorted(ctx.out_dir.rglob("*"))
        if p.is_file()
    }
    ctx.log(f"report: {len(ctx.inputs)} artifacts, {len(params.missing)} missing")
    return StageResult(
        outputs=outputs,
        metrics={
            "artifacts": len(ctx.inputs),
            "missing": len(params.missing),
            "sections": sorted(results["tables"]),
        },
    )


def write_report(
    out_dir: Path,
    params: ReportParams,
    inputs: Mapping[str, ArtifactRef],
    checks: Mapping[str, list[Path]] | None = None,
) -> dict:
    """The report's files in ``out_dir`` from ``inputs`` (``in_<target>/<node>`` -> artifact,
    from a store or from results bundles alike) and ``checks`` (the bundles' side folders ->
    their files, ``ReportContext.checks``). Returns: results.json's content."""
    from domain_pipe.report.paper_report import ReportContext, build_report

    found: dict[str, dict] = {}
    for name, ref in inputs.items():
        target, _, node = name[len(INPUT_PREFIX) :].partition("/")
        found.setdefault(target, {})[node] = ref
    missing: dict[str, list[str]] = {}
    for item in params.missing:
        target, _, node = item.partition("/")
        missing.setdefault(target, []).append(node)
    report = ReportContext(
        params.profile, out_dir, found, missing, params.bootstrap, params.seed, checks or {}
    )
    return build_report(report)


STAGE = StageSpec(
    name="report",
    params_type=ReportParams,
    inputs=("in_*?",),
    run=run,
    module=__name__,
)
