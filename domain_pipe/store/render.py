"""Drawing a plan: a mermaid flowchart of its nodes, with each node's state."""

from __future__ import annotations

from .plan import NodeStatus, PlannedNode


def mermaid(plan: list[PlannedNode], statuses: list[NodeStatus] | None = None) -> str:
    """The plan as a mermaid flowchart (upstream on top)."""
    state = {s.node: s.state for s in statuses or []}
    lines = ["flowchart TD"]
    for planned in plan:
        label = f"{planned.node}<br/>{planned.stage.name}"
        if planned.node in state:
            label += f"<br/>{state[planned.node]}"
        lines.append(f'    {_mid(planned.node)}["{label}"]')
    for planned in plan:
        for inp, up in planned.inputs.items():
            lines.append(f"    {_mid(up)} -->|{inp}| {_mid(planned.node)}")
    return "\n".join(lines)


def _mid(node: str) -> str:
    """A mermaid node id: the node name with every non-alphanumeric character as ``_``."""
    return "".join(c if c.isalnum() else "_" for c in node)
