"""Shared helpers for the agent tests: exact comparison of nested state dicts."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch
from torch import Tensor


def _flat(state: object, prefix: str = "") -> dict[str, object]:
    """Nested state dict → {dotted path: leaf}."""
    if isinstance(state, dict):
        out: dict[str, object] = {}
        for key, value in state.items():
            out.update(_flat(value, f"{prefix}.{key}" if prefix else str(key)))
        return out
    return {prefix: state}


def _assert_states_equal(a: dict, b: dict) -> None:
    """Every leaf equal: tensors with torch.equal (bit-exact), others with ==."""
    flat_a, flat_b = _flat(a), _flat(b)
    assert flat_a.keys() == flat_b.keys()
    for key, value in flat_a.items():
        if isinstance(value, Tensor):
            assert torch.equal(value, flat_b[key]), key
        else:
            assert value == flat_b[key], key


@pytest.fixture
def flat_state() -> Callable[[object], dict[str, object]]:
    return _flat


@pytest.fixture
def assert_states_equal() -> Callable[[dict, dict], None]:
    return _assert_states_equal
