"""FIFO replay buffer: order, wrap, sampling, state round trip."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from domain_pipe.agents.replay import ReplayBuffer


def _rows(start: int, count: int) -> dict[str, np.ndarray]:
    index = np.arange(start, start + count, dtype=np.float32)
    return {
        "observations": np.stack([index, -index], 1),
        "actions": index[:, None],
        "rewards": index,
        "next_observations": np.stack([index + 1, -index - 1], 1),
        "terminals": index % 5 == 4,
        "timeouts": index % 7 == 6,
    }


def test_insertion_order_and_transition_batch() -> None:
    replay = ReplayBuffer(100, 2, 1)
    replay.add_batch(**_rows(0, 10))
    replay.add_batch(**_rows(10, 1))
    assert len(replay) == 11 and replay.total_added == 11
    ordered = replay.ordered(8)
    assert torch.equal(ordered["rewards"], torch.arange(8.0))
    batch = replay.to_transition_batch(11)
    assert batch.rewards.dtype == np.float32 and batch.terminals.dtype == bool
    assert list(batch.episode_starts) == [0, 5, 7, 10]


def test_fifo_wrap_overwrites_oldest() -> None:
    replay = ReplayBuffer(8, 2, 1)
    replay.add_batch(**_rows(0, 6))
    replay.add_batch(**_rows(6, 5))  # wraps: rows 0..2 overwritten by 8..10
    assert len(replay) == 8 and replay.pointer == 3 and replay.total_added == 11
    assert sorted(replay.data["rewards"].tolist()) == list(range(3, 11))
    with pytest.raises(ValueError, match="wrapped"):
        replay.ordered()
    replay.add_batch(**_rows(11, 20))  # more than capacity at once: newest 8 survive
    assert sorted(replay.data["rewards"].tolist()) == list(range(23, 31))


def test_sample_shapes_and_determinism() -> None:
    replay = ReplayBuffer(50, 2, 1)
    replay.add_batch(**_rows(0, 20))
    a = replay.sample(16, torch.Generator().manual_seed(0))
    b = replay.sample(16, torch.Generator().manual_seed(0))
    assert a["observations"].shape == (16, 2) and a["rewards"].shape == (16,)
    assert a["terminals"].dtype == torch.float32 and a["rewards"].max() < 20
    for key in a:
        assert torch.equal(a[key], b[key])


@pytest.mark.parametrize("added", [5, 13])
def test_state_dict_round_trip(added: int) -> None:
    replay = ReplayBuffer(10, 2, 1)
    replay.add_batch(**_rows(0, added))
    buffer = io.BytesIO()
    torch.save(replay.state_dict(), buffer)
    buffer.seek(0)
    restored = ReplayBuffer(10, 2, 1)
    restored.load_state_dict(torch.load(buffer, weights_only=True))
    assert (restored.pointer, restored.size, restored.total_added) == (
        replay.pointer,
        replay.size,
        added,
    )
    for key in replay.data:
        assert torch.equal(restored.data[key], replay.data[key])


def test_load_into_larger_buffer_only_if_never_wrapped() -> None:
    small = ReplayBuffer(10, 2, 1)
    small.add_batch(**_rows(0, 6))
    larger = ReplayBuffer(30, 2, 1)
    larger.load_state_dict(small.state_dict())
    larger.add_batch(**_rows(6, 3))
    assert torch.equal(larger.ordered()["rewards"], torch.arange(9.0))
    small.add_batch(**_rows(6, 6))
    with pytest.raises(ValueError, match="does not fit"):
        larger.load_state_dict(small.state_dict())
