"""Thread settings: the default never oversubscribes, explicit settings win, torch obeys."""

from __future__ import annotations

import pytest
import torch

from domain_pipe.core import runtime


@pytest.fixture
def clean_env(monkeypatch: pytest.MonkeyPatch) -> pytest.MonkeyPatch:
    monkeypatch.delenv(runtime.THREADS_ENV, raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(runtime, "available_cores", lambda: 8)
    return monkeypatch


def test_default_divides_the_cores_among_workers(clean_env: pytest.MonkeyPatch) -> None:
    assert [runtime.default_threads(w) for w in (1, 2, 3, 8, 16)] == [8, 4, 2, 1, 1]


def test_environment_settings_win_over_the_core_count(clean_env: pytest.MonkeyPatch) -> None:
    clean_env.setenv("OMP_NUM_THREADS", "3")
    assert runtime.default_threads(2) == 3
    clean_env.setenv(runtime.THREADS_ENV, "5")  # ours first
    assert runtime.default_threads(2) == 5
    clean_env.setenv(runtime.THREADS_ENV, "zero")  # not a count: ignored
    assert runtime.default_threads() == 3


def test_set_threads_sets_torch_and_refuses_zero(clean_env: pytest.MonkeyPatch) -> None:
    before = torch.get_num_threads()
    try:
        assert runtime.set_threads(1) == 1 and torch.get_num_threads() == 1
        # recorded for late imports and child processes, so it becomes the process's default
        assert runtime.os.environ["OMP_NUM_THREADS"] == "1" and runtime.default_threads(4) == 1
        clean_env.delenv("OMP_NUM_THREADS")
        assert runtime.set_threads(None, workers=4) == 2 and torch.get_num_threads() == 2
        assert runtime.runtime_info() == {"torch_threads": 2}
        with pytest.raises(ValueError):
            runtime.set_threads(0)
    finally:
        torch.set_num_threads(before)
