"""The scaffold every resumable trainer shares (online SAC, the model-based offline engine).

A run owns three things besides its networks: its random generators (``RunRNG``), its resume
file (``Checkpointer``: atomic save, a checked load) and its evaluation log (``EvalLog``,
rewritten as JSONL after every evaluation). Files in a run's workdir: ``checkpoint.pt``,
``eval.jsonl`` and, at the end, ``result.json``.
"""

from __future__ import annotations

import json
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from domain_pipe.agents.checkpoint import (
    atomic_torch_save,
    atomic_write_text,
    check_resumable,
    write_jsonl,
)
from domain_pipe.store.store import PROGRESS_FILE

CHECKPOINT_NAME = "checkpoint.pt"
# PROGRESS_FILE (the store's): {"done": step, "total": total_steps, "unit": "step"}
EVAL_LOG_NAME = "eval.jsonl"
RESULT_NAME = "result.json"
ProgressCallback = Callable[[int, int, dict], None]  # (step, total_steps, latest info)


@dataclass
class RunRNG:
    """Every random generator of one run, seeded once and checkpointed together."""

    torch: torch.Generator  # network init, sampling, minibatches (on the run's device)
    numpy: np.random.Generator  # numpy-side draws (e.g. uniform warm-up actions)
    python: random.Random  # episode reset seeds

    @classmethod
    def seeded(cls, seed: int, device: torch.device | str) -> RunRNG:
        """Fresh generators, all from ``seed``."""
        return cls(
            torch=torch.Generator(device=torch.device(device)).manual_seed(seed),
            numpy=np.random.Generator(np.random.PCG64(seed)),
            python=random.Random(seed),
        )

    def state_dict(self) -> dict:
        """The generators' states (``weights_only``-loadable)."""
        return {
            "torch_rng": self.torch.get_state(),
            "numpy_rng": self.numpy.bit_generator.state,
            "python_rng": self.python.getstate(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore the states saved by ``state_dict``."""
        self.torch.set_state(state["torch_rng"].cpu())
        self.numpy.bit_generator.state = state["numpy_rng"]
        self.python.setstate(state["python_rng"])


@dataclass
class Checkpointer:
    """One run's resume file: atomic writes, and loads that refuse another run's checkpoint.

    Args:
        workdir: the run's directory.
        run_config: what identifies the run (config fields and seed, JSON-able).
        fmt: the checkpoint format version of the trainer.
        free_fields: ``run_config`` fields that may differ on resume (budget fields).
    """

    workdir: Path
    run_config: dict
    fmt: int
    free_fields: frozenset[str] = frozenset()

    @property
    def path(self) -> Path:
        return Path(self.workdir) / CHECKPOINT_NAME

    def save(self, state: dict) -> None:
        """Write ``state`` (plus format and run config) atomically, then the store's progress
        note beside it (``PROGRESS_FILE``: the step of a state that has one, of total_steps),
        which ``status`` reads without loading the checkpoint."""
        if {"format", "config"} & state.keys():
            raise ValueError("'format' and 'config' are the checkpoint's header, not state keys")
        atomic_torch_save({"format": self.fmt, "config": self.run_config, **state}, self.path)
        if "step" in state:
            note = {"done": int(state["step"]), "total": self.run_config.get("total_steps"),
                    "unit": "step"}  # fmt: skip
            atomic_write_text(json.dumps(note), Path(self.workdir) / PROGRESS_FILE)

    def load(self, total_steps: int, map_location: torch.device | str) -> dict | None:
        """The saved state, or None without a checkpoint; StageError if it is another run's
        or past ``total_steps``."""
        if not self.path.exists():
            return None
        saved = torch.load(self.path, weights_only=True, map_location=map_location)
        check_resumable(saved, self.run_config, self.fmt, self.free_fields, total_steps)
        return saved


@dataclass
class EvalLog:
    """The run's evaluation records, mirrored to ``eval.jsonl`` after every change."""

    workdir: Path
    records: list[dict] = field(default_factory=list)

    def append(self, record: dict) -> None:
        self.records.append(record)
        self.write()

    def write(self) -> None:
        write_jsonl(self.records, Path(self.workdir) / EVAL_LOG_NAME)


def write_result(workdir: Path, summary: dict) -> None:
    """The run's ``result.json`` (written once, at the end)."""
    atomic_write_text(json.dumps(summary, indent=2), Path(workdir) / RESULT_NAME)
