"""Atomic files and checkpoint checks shared by the trainers (online SAC, model-based, ensemble)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from domain_pipe.core.errors import StageError


def atomic_torch_save(obj: object, path: Path) -> None:
    """torch.save to a temp file in the same directory, fsync, then os.replace."""
    _atomic_write(path, "wb", lambda handle: torch.save(obj, handle))


def atomic_write_text(text: str, path: Path) -> None:
    """Write text via a temp file, fsync, then os.replace."""
    _atomic_write(path, "w", lambda handle: handle.write(text))


def _atomic_write(path: Path, mode: str, write) -> None:
    """``write(handle)`` into ``.NAME.tmp``, fsync, rename over ``path``; no temp file is left
    behind when writing fails (the old ``path`` stays as it was)."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_jsonl(records: list[dict], path: Path) -> None:
    """Atomically (re)write ``path`` with one JSON object per line."""
    atomic_write_text("".join(json.dumps(record) + "\n" for record in records), path)


def check_resumable(
    saved: dict, current_config: dict, fmt: int, free_fields: frozenset[str], total_steps: int
) -> None:
    """A checkpoint must have format ``fmt``, come from the same run up to ``free_fields``
    (budget fields), and not be past ``total_steps``; StageError otherwise."""
    if saved.get("format") != fmt:
        raise StageError(f"unsupported checkpoint format {saved.get('format')!r}")
    previous = saved.get("config", {})
    fields = [*current_config, *(k for k in previous if k not in current_config)]
    differing = [
        k for k in fields if k not in free_fields and current_config.get(k) != previous.get(k)
    ]
    if differing:
        raise StageError(
            f"checkpoint was written by a different run (fields differ: {', '.join(differing)})"
        )
    if "step" not in saved:
        raise StageError("checkpoint has no step (not written by this trainer)")
    if int(saved["step"]) > total_steps:
        raise StageError(f"checkpoint is at step {saved['step']}, past total_steps={total_steps}")
