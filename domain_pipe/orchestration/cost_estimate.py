"""What a build will cost, said before it starts (issue 44 item 1; docs/design.md §7.2).

Each node a plan must build gets the wall time of the runs like it that were already built:
the same stage, the same node family (its graph name without the ``-sSEED`` suffix, so
``t2-domain-hopper-medium-replay-s2`` is like ``…-s0``) and the same resolved params but the
seed, found in the store and in the committed results bundles (``reports/runs`` beside the
graph file). Walls measured on this CPU are preferred; where only another CPU's exist, the
estimate says whose they are (a Zen 3 without bf16 units runs the cpu profile's bf16 several
times slower). Where no run like it exists at the node's step count (``method.total_steps``),
runs like it at another step count are scaled by the ratio of steps (updates, rollouts and
evaluations all grow with it; the model fit upstream is its own node), and the estimate says
how many nodes were scaled. The median of the like walls is the node's estimate; the sum over
nodes is core-seconds (one torch thread a node), and ``--jobs J`` needs at least sum / J of
wall. A node nothing like has been built is counted as unknown, never guessed. A resumable
(partial) node is counted whole: the estimate is an upper bound there.
"""

from __future__ import annotations

import re
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from domain_pipe.core.errors import UserError
from domain_pipe.orchestration import results
from domain_pipe.store.provenance import cpu_model
from domain_pipe.store.store import ArtifactRef

SEED_SUFFIX = re.compile(r"-s\d+$")
BUNDLES = Path("reports") / "runs"  # the committed bundles, beside the graph file


def family(node: str) -> str:
    """A node's name without its seed suffix."""
    return SEED_SUFFIX.sub("", node)


def _without_seed(params: object) -> object:
    return {k: v for k, v in params.items() if k != "seed"} if isinstance(params, dict) else params


def _steps(params: object) -> int | None:
    """A run's gradient steps (``method.total_steps``), None where it has none."""
    method = params.get("method") if isinstance(params, dict) else None
    steps = method.get("total_steps") if isinstance(method, dict) else None
    return steps if isinstance(steps, int) and steps > 0 else None


def _without_steps(params: object) -> object:
    """``params`` but the seed and ``method.total_steps``."""
    rest = _without_seed(params)
    if _steps(params) is None:
        return rest
    return rest | {"method": {k: v for k, v in rest["method"].items() if k != "total_steps"}}


def _wall(ref: ArtifactRef) -> float | None:
    wall = (ref.manifest.get("timing") or {}).get("wall_s")
    return float(wall) if isinstance(wall, (int, float)) and wall > 0 else None


@dataclass
class Estimate:
    """The plan's cost: nodes to build, their summed estimate and where it came from."""

    to_build: int = 0
    core_s: float = 0.0  # the summed estimates of the nodes with like runs
    measured: int = 0  # nodes with like runs
    scaled: int = 0  # of them, estimated from like runs at another step count
    cpus: dict[str, int] = field(default_factory=dict)  # CPU of the like runs -> nodes
    unknown: list[str] = field(default_factory=list)  # nodes with no like run
    here: str = ""  # this CPU, as provenance names it

    def line(self, jobs: int, here: str | None = None) -> str:
        """One sentence: the core-hours, the wall at ``jobs`` and whose walls they are (on
        ``here``, this CPU by default: the one the estimate was made on)."""
        here = here or self.here
        if not self.to_build:
            return "cost estimate: nothing to build"
        hours = self.core_s / 3600
        where = "; ".join(
            f"{n} from walls on {cpu}{' (this CPU)' if cpu == here else ' (not this CPU)'}"
            for cpu, n in sorted(self.cpus.items())
        )
        text = (
            f"cost estimate: {self.to_build} node(s) to build, about {hours:.2f} core-hours "
            f"for the {self.measured} with like runs built before ({where or 'none'}): at "
            f"--jobs {jobs} at least {hours / max(jobs, 1):.2f} h wall"
        )
        if self.scaled:
            text += f"; {self.scaled} scaled by steps from like runs at another step count"
        if self.unknown:
            text += f"; {len(self.unknown)} with no like run, not counted ({self.unknown[0]}, …)"
        return text

    def as_json(self) -> dict:
        return {"to_build": self.to_build, "core_hours": round(self.core_s / 3600, 3),
                "measured": self.measured, "scaled": self.scaled, "cpus": self.cpus,
                "unknown": self.unknown}  # fmt: skip


def estimate(plan: Sequence, states: Sequence, records: Iterable[ArtifactRef],
             here: str | None = None) -> Estimate:  # fmt: skip
    """The cost of the plan's nodes that are not cached.

    Args:
        plan: ``PlannedNode``s (``node``, ``stage.name``, ``material["params"]``).
        states: their ``NodeStatus`` (``state``), in plan order.
        records: the artifacts already built (the store's, the bundles').
        here: this CPU as provenance names it (``cpu_model()`` when None).
    """
    here = here or cpu_model()
    by_family: dict[tuple[str, str], list[ArtifactRef]] = {}
    for ref in records:
        node = ref.manifest.get("node")
        if node and _wall(ref) is not None:
            by_family.setdefault((ref.stage, family(node)), []).append(ref)
    out = Estimate(here=here)
    for planned, state in zip(plan, states, strict=True):
        if state.state == "cached":
            continue
        out.to_build += 1
        params = planned.material["params"]
        kin = by_family.get((planned.stage.name, family(planned.node)), [])
        like = [r for r in kin if _without_seed(r.manifest.get("params")) == _without_seed(params)]
        steps = _steps(params)
        if not like and steps is not None:
            rest = _without_steps(params)
            like = [r for r in kin if _steps(r.manifest.get("params"))
                    and _without_steps(r.manifest.get("params")) == rest]  # fmt: skip
            out.scaled += bool(like)
        if not like:
            out.unknown.append(planned.node)
            continue
        cpus = {results.cpu_of(r) for r in like}
        cpu = here if here in cpus else sorted(cpus)[0]
        out.core_s += statistics.median(
            _wall(r) * (steps or 1) / (_steps(r.manifest.get("params")) or steps or 1)
            for r in like
            if results.cpu_of(r) == cpu
        )
        out.measured += 1
        out.cpus[cpu] = out.cpus.get(cpu, 0) + 1
    return out


def built_records(store_artifacts: Iterable[ArtifactRef], graph_file: Path) -> list[ArtifactRef]:
    """The store's artifacts and the committed bundles' records (``reports/runs`` beside the
    graph file, where there is one; an unreadable bundle is skipped: the estimate is advice)."""
    refs = list(store_artifacts)
    bundles = graph_file.resolve().parent / BUNDLES
    if bundles.is_dir():
        try:
            refs += results.load([bundles]).refs
        except UserError:
            pass
    return refs
