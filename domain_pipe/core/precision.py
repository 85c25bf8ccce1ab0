"""The precision of a training run's matrix multiplications: ``fp32`` or ``bf16``.

``bf16`` runs the forward passes of an update under ``torch.autocast`` in bfloat16 (AMX tiles on
CPUs that have them, tensor cores on GPUs); every network casts its output back to float32, so
losses, log-probabilities, the penalty's log-sum-exp and the targets stay float32, and so do the
parameters, their gradients and the optimiser state. Backward passes run outside the autocast
region, as torch recommends. A CPU without native bf16 matmuls (no AMX, no AVX512-BF16) emulates
them and runs slower than fp32: ``benchmarks/bench_update.py`` measures both side by side.
"""

from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

PRECISIONS = ("fp32", "bf16")


def autocast(precision: str, device: torch.device | str) -> contextlib.AbstractContextManager:
    """The context an update's forward passes run in: nothing for fp32, bf16 autocast on the
    device's type for bf16. Raises ValueError for another precision."""
    if precision == "fp32":
        return contextlib.nullcontext()
    if precision != "bf16":
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    import torch

    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)
