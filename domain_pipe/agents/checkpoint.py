"""Atomic files and checkpoint checks shared by the trainers (online SAC, model-based, ensemble)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from domain_pipe.errors import StageError


def atomic_torch_save(obj: object, path: Path) -> None:
    """torch.save to a temp file in the same directory, fsync, then os.replace."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as handle:
        torch.save(obj, handle)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def atomic_write_text(text: str, path: Path) -> None:
    """Write text via a temp file, fsync, then os.replace."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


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
    previous = saved["config"]
    differing = [
        k for k in current_config if k not in free_fields and current_config[k] != previous.get(k)
    ]
    if differing:
        raise StageError(
            f"checkpoint was written by a different run (fields differ: {', '.join(differing)})"
        )
    if int(saved["step"]) > total_steps:
        raise StageError(f"checkpoint is at step {saved['step']}, past total_steps={total_steps}")
