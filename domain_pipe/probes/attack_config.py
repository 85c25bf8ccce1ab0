"""The observation attacks' names, apart from their torch implementation (``probes/attacks.py``)
so that planning a robustness cell, which validates its params, imports no torch."""

from __future__ import annotations

ATTACKS = ("none", "ra", "ad")  # no attack | random δ | δ maximising the Jeffreys divergence
