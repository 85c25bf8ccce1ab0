"""The trainers' scaffold: RNG state round trips, checked checkpoint loads, atomic run files."""

from __future__ import annotations

import json
import os
import pickle

import numpy as np
import pytest
import torch

from domain_pipe.agents.checkpoint import (
    atomic_torch_save,
    atomic_write_text,
    check_resumable,
    write_jsonl,
)
from domain_pipe.agents.trainer import (
    CHECKPOINT_NAME,
    EVAL_LOG_NAME,
    RESULT_NAME,
    Checkpointer,
    EvalLog,
    RunRNG,
    write_result,
)
from domain_pipe.core.errors import StageError

CONFIG = {"algo": "domain", "lr": 0.0003, "hidden": [64, 64], "seed": 0, "total_steps": 100}
FMT = 3


def _draws(rng: RunRNG) -> tuple:
    """One draw from each of the three generators."""
    return (
        torch.rand(4, generator=rng.torch).tolist(),
        rng.numpy.normal(size=4).tolist(),
        [rng.python.random() for _ in range(4)],
    )


def _checkpointer(
    workdir, config: dict | None = None, fmt: int = FMT, free=frozenset({"total_steps"})
):
    return Checkpointer(workdir, dict(CONFIG if config is None else config), fmt, frozenset(free))


def _leftovers(directory) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".tmp"))


# -- RunRNG -------------------------------------------------------------------------------------
def test_rng_restore_continues_every_generator_identically() -> None:
    rng = RunRNG.seeded(7, "cpu")
    _draws(rng)  # advance past the seed
    saved = rng.state_dict()
    expected = _draws(rng)
    _draws(rng)  # move on again, then go back
    rng.load_state_dict(saved)
    assert _draws(rng) == expected


def test_rng_state_loads_into_fresh_generators_of_another_seed() -> None:
    source = RunRNG.seeded(1, "cpu")
    _draws(source)
    state = source.state_dict()
    target = RunRNG.seeded(2, "cpu")
    target.load_state_dict(state)
    assert _draws(target) == _draws(source)


def test_rng_state_survives_a_weights_only_file(tmp_path) -> None:
    rng = RunRNG.seeded(3, "cpu")
    atomic_torch_save(rng.state_dict(), tmp_path / "rng.pt")
    expected = _draws(rng)
    restored = RunRNG.seeded(0, "cpu")
    restored.load_state_dict(torch.load(tmp_path / "rng.pt", weights_only=True))
    assert _draws(restored) == expected


def test_rng_seeding_is_deterministic_and_seed_dependent() -> None:
    assert _draws(RunRNG.seeded(5, "cpu")) == _draws(RunRNG.seeded(5, "cpu"))
    a, b = _draws(RunRNG.seeded(5, "cpu")), _draws(RunRNG.seeded(6, "cpu"))
    assert all(x != y for x, y in zip(a, b))


# -- Checkpointer -------------------------------------------------------------------------------
def test_load_without_a_checkpoint_is_none(tmp_path) -> None:
    assert _checkpointer(tmp_path).load(100, "cpu") is None


def test_save_then_load_round_trips(tmp_path) -> None:
    ckpt = _checkpointer(tmp_path)
    weights = torch.arange(6.0).reshape(2, 3)
    ckpt.save({"step": 40, "weights": weights, "rng": RunRNG.seeded(0, "cpu").state_dict()})
    assert ckpt.path == tmp_path / CHECKPOINT_NAME and ckpt.path.is_file()
    loaded = ckpt.load(100, "cpu")
    assert loaded["step"] == 40 and loaded["format"] == FMT and loaded["config"] == CONFIG
    assert torch.equal(loaded["weights"], weights)
    assert _leftovers(tmp_path) == []


def test_save_overwrites_the_previous_checkpoint(tmp_path) -> None:
    ckpt = _checkpointer(tmp_path)
    ckpt.save({"step": 10})
    ckpt.save({"step": 20})
    assert ckpt.load(100, "cpu")["step"] == 20


def test_a_checkpoint_leaves_the_stores_progress_note(tmp_path) -> None:
    """Beside each checkpoint: how far the run got (``status`` shows it without torch)."""
    from domain_pipe.store.store import PROGRESS_FILE

    _checkpointer(tmp_path).save({"step": 40})
    note = json.loads((tmp_path / PROGRESS_FILE).read_text())
    assert note == {"done": 40, "total": 100, "unit": "step"}
    assert _leftovers(tmp_path) == []


@pytest.mark.parametrize("field, value", [("lr", 0.001), ("hidden", [32, 32]), ("seed", 1)])
def test_another_runs_checkpoint_is_refused_naming_the_field(tmp_path, field, value) -> None:
    _checkpointer(tmp_path).save({"step": 10})
    other = _checkpointer(tmp_path, {**CONFIG, field: value})
    with pytest.raises(StageError, match=rf"fields differ: {field}\)$"):
        other.load(100, "cpu")


def test_every_differing_field_is_named(tmp_path) -> None:
    _checkpointer(tmp_path).save({"step": 10})
    other = _checkpointer(tmp_path, {**CONFIG, "lr": 1.0, "seed": 9})
    with pytest.raises(StageError) as info:
        other.load(100, "cpu")
    assert "lr" in str(info.value) and "seed" in str(info.value) and "algo" not in str(info.value)


def test_a_field_new_to_the_config_counts_as_differing(tmp_path) -> None:
    _checkpointer(tmp_path).save({"step": 10})
    with pytest.raises(StageError, match="extra"):
        _checkpointer(tmp_path, {**CONFIG, "extra": 1}).load(100, "cpu")


def test_free_fields_may_differ(tmp_path) -> None:
    _checkpointer(tmp_path).save({"step": 10})
    longer = _checkpointer(tmp_path, {**CONFIG, "total_steps": 500})
    assert longer.load(500, "cpu")["step"] == 10


def test_free_fields_are_checked_when_not_free(tmp_path) -> None:
    _checkpointer(tmp_path).save({"step": 10})
    strict = _checkpointer(tmp_path, {**CONFIG, "total_steps": 500}, free=frozenset())
    with pytest.raises(StageError, match="total_steps"):
        strict.load(500, "cpu")


def test_a_wrong_format_is_refused(tmp_path) -> None:
    _checkpointer(tmp_path, fmt=FMT - 1).save({"step": 10})
    with pytest.raises(StageError, match="format 2"):
        _checkpointer(tmp_path).load(100, "cpu")


def test_a_checkpoint_past_total_steps_is_refused(tmp_path) -> None:
    _checkpointer(tmp_path).save({"step": 150})
    with pytest.raises(StageError, match="step 150, past total_steps=100"):
        _checkpointer(tmp_path).load(100, "cpu")


def test_a_checkpoint_at_total_steps_loads(tmp_path) -> None:
    _checkpointer(tmp_path).save({"step": 100})
    assert _checkpointer(tmp_path).load(100, "cpu")["step"] == 100


def test_check_resumable_accepts_its_own_run() -> None:
    check_resumable({"format": 1, "config": {"a": 1}, "step": 3}, {"a": 1}, 1, frozenset(), 3)


def test_check_resumable_refuses_a_missing_format() -> None:
    with pytest.raises(StageError, match="None"):
        check_resumable({"config": {"a": 1}, "step": 3}, {"a": 1}, 1, frozenset(), 3)


# -- EvalLog, result.json -------------------------------------------------------------------------
def test_eval_log_rewrites_one_json_line_per_record(tmp_path) -> None:
    log = EvalLog(tmp_path)
    records = [
        {"step": 100, "return_mean": 1.5},
        {"step": 200, "return_mean": -2.0, "lengths": [3, 4]},
    ]
    for i, record in enumerate(records, start=1):
        log.append(record)
        lines = (tmp_path / EVAL_LOG_NAME).read_text().splitlines()
        assert [json.loads(line) for line in lines] == records[:i]
    assert log.records == records
    assert _leftovers(tmp_path) == []


def test_eval_log_write_reflects_replaced_records(tmp_path) -> None:
    log = EvalLog(tmp_path)
    log.append({"step": 1})
    log.append({"step": 2})
    log.records = [{"step": 1}]  # e.g. records restored from a checkpoint
    log.write()
    assert (tmp_path / EVAL_LOG_NAME).read_text() == '{"step": 1}\n'


def test_write_result_is_the_summary_as_json(tmp_path) -> None:
    summary = {"final_score": 42.5, "steps": 100, "eval": [1, 2]}
    write_result(tmp_path, summary)
    assert json.loads((tmp_path / RESULT_NAME).read_text()) == summary
    assert _leftovers(tmp_path) == []


# -- atomic files -------------------------------------------------------------------------------
def test_atomic_write_text_replaces_content_without_temp_files(tmp_path) -> None:
    path = tmp_path / "out.txt"
    path.write_text("old content that is longer than the new one")
    atomic_write_text("new", path)
    assert path.read_text() == "new"
    assert os.listdir(tmp_path) == ["out.txt"]


def test_atomic_torch_save_replaces_content_without_temp_files(tmp_path) -> None:
    path = tmp_path / "state.pt"
    atomic_torch_save({"x": torch.zeros(3)}, path)
    atomic_torch_save({"x": torch.ones(2), "step": np.int64(5).item()}, path)
    loaded = torch.load(path, weights_only=True)
    assert torch.equal(loaded["x"], torch.ones(2)) and loaded["step"] == 5
    assert os.listdir(tmp_path) == ["state.pt"]


def test_a_failed_save_keeps_the_previous_file(tmp_path) -> None:
    path = tmp_path / "state.pt"
    atomic_torch_save({"step": 1}, path)
    with pytest.raises((AttributeError, pickle.PicklingError)):
        atomic_torch_save({"bad": lambda: None}, path)  # not picklable
    assert torch.load(path, weights_only=True) == {"step": 1}


def test_write_jsonl_of_nothing_is_an_empty_file(tmp_path) -> None:
    path = tmp_path / "log.jsonl"
    write_jsonl([{"a": 1}], path)
    write_jsonl([], path)
    assert path.read_text() == ""
