"""What every dataset-making stage publishes: ``dataset.hdf5`` (D4RL layout) and its summary."""

from __future__ import annotations

from domain_pipe.data.batch import TransitionBatch
from domain_pipe.data.d4rl import write_d4rl
from domain_pipe.data.validate import describe
from domain_pipe.store.stage import RunContext, StageResult

DATASET_FILE = "dataset.hdf5"


def publish_dataset(
    ctx: RunContext,
    batch: TransitionBatch,
    env: str,
    level: str | None,
    metadata: dict | None = None,
    behaviour: dict | None = None,
) -> StageResult:
    """Write ``batch`` into the artifact; metrics = ``dataset info``'s summary (behaviour
    returns and normalised score), manifest ``dataset`` = env, level, source, the behaviour
    score (normalised; None without D4RL reference returns) and, for data rolled from a trained
    policy, ``behaviour`` (which run and snapshot, the level it reached)."""
    summary = describe(batch, env)
    write_d4rl(
        ctx.out_dir / DATASET_FILE,
        batch,
        metadata={"env": env, "level": level or "", **(metadata or {})},
    )
    score = summary["normalized_score"]
    scored = f", behaviour score {score:.1f}" if score is not None else ""
    ctx.log(
        f"{env}{'-' + level if level else ''}: {summary['transitions']} transitions, "
        f"{summary['episodes']} episodes{scored}"
    )
    return StageResult(
        outputs={"dataset": DATASET_FILE},
        metrics=summary,
        extra={
            "dataset": {
                "env": env,
                "level": level,
                "source": batch.source,
                "behaviour_score": summary["normalized_score"],
                **({"behaviour": behaviour} if behaviour else {}),
            }
        },
    )
