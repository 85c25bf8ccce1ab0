"""Dynamics tests run torch on one thread (restored afterwards).

These tests do many small matmuls (batches of 64–256, width ≤ 200). On the shared 2-core test
machine, two OpenMP threads with a busy second core made every op ~7× slower than one thread
(measured: one ensemble gradient step 178 ms vs 25 ms); one thread keeps the suite fast and
its timing stable. No assertion depends on the thread count.
"""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True, scope="module")
def _single_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
