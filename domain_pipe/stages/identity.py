"""Which env and level a dataset artifact holds, read from the stage and params that make it
(known before it is built, so planning can derive per-dataset defaults from it)."""

from __future__ import annotations


def dataset_identity(stage: str, params: dict) -> tuple[str | None, str | None]:
    """(env, level) of the data made by ``stage`` with ``params`` (None where unknown).

    Args:
        stage: a dataset-making stage (``make-dataset-*``, ``import-dataset``).
        params: its parameters as a plain dict (a node's params or a manifest's).
    """
    if stage == "make-dataset-toy":
        return "toy", None
    if stage == "make-dataset-random":
        return params.get("env") or None, "random"
    return params.get("env") or None, params.get("level") or None
