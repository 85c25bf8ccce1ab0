"""Stage ``export-minari``: a dataset artifact rewritten as a Minari dataset (``--minari``).

The Minari copy lives inside this artifact, at ``minari/<dataset_id>/``; point
``MINARI_DATASETS_PATH`` at ``<artifact>/minari`` to open it with ``minari.load_dataset``.
"""

from __future__ import annotations

from dataclasses import dataclass

from domain_pipe.data.d4rl import read_d4rl
from domain_pipe.data.minari_io import write_minari
from domain_pipe.envs.registry import ENV_SPECS
from domain_pipe.stages.summaries import dataset_summary
from domain_pipe.store.stage import RunContext, StageResult, StageSpec


@dataclass(frozen=True)
class ExportMinariParams:
    dataset_id: str = "domain-pipe/toy/data-v0"  # Minari id: namespace/name-vN


def run(ctx: RunContext) -> StageResult:
    params: ExportMinariParams = ctx.params
    source = ctx.inputs["dataset"]
    batch = read_d4rl(source.file("dataset"))
    env = (source.manifest.get("dataset") or {}).get("env")
    gym_id = ENV_SPECS[env].gym_id if env in ENV_SPECS else None  # None: the toy, or unknown
    path = write_minari(
        batch,
        params.dataset_id,
        gym_id,
        ctx.out_dir / "minari",
        author="domain-pipe",
        description=f"exported from {source.stage}/{source.key}",
    )
    rel = path.relative_to(ctx.out_dir).as_posix()
    return StageResult(
        outputs={"minari": rel}, metrics={"episodes": batch.num_episodes, "transitions": len(batch)}
    )


STAGE = StageSpec(
    name="export-minari",
    params_type=ExportMinariParams,
    inputs=("dataset",),
    run=run,
    module=__name__,
    summarise=dataset_summary,
)
