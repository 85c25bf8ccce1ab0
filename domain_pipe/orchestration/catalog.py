"""What is in a store: the rows of ``domain-pipe list`` and the details of ``domain-pipe show``.

Pure functions over a :class:`Store` (no printing, no CLI): ``rows`` summarises every finished
artifact, ``find`` resolves a key or a unique key prefix, ``describe`` gathers one artifact's
manifest into a JSON-able dict, and ``format_row`` / ``format_rows`` / ``format_show`` turn them
into aligned plain text.

What a row says of an artifact is its stage's to declare, on its ``StageSpec`` (``main_params``,
``param_labels``, ``resolved_params``, ``summarise``), found through the pipeline's stage
registry; a stage that declares nothing (or is not in the registry) gets the generic summary:
its seed and the few params that differ from their defaults, and no score.
"""

from __future__ import annotations

import dataclasses
import math
import shlex
from collections.abc import Iterable, Iterator, Mapping
from collections.abc import Set as AbstractSet
from dataclasses import dataclass
from datetime import datetime
from functools import cache
from pathlib import Path
from typing import Any, Protocol

from domain_pipe.core.errors import UserError
from domain_pipe.core.graph_file import find_graph
from domain_pipe.store.spec import StageRegistry, load_pipeline
from domain_pipe.store.stage import StageSpec, params_dict
from domain_pipe.store.store import SPECIAL, ArtifactRef, Store

__all__ = [
    "ArtifactRow",
    "StageLookup",
    "default_stages",
    "describe",
    "find",
    "format_row",
    "format_rows",
    "format_show",
    "human_duration",
    "human_size",
    "params_summary",
    "rows",
    "score_summary",
    "stage_spec",
]

MIN_PREFIX = 4  # characters of a key prefix ``find`` accepts
FALLBACK_PARAMS = 3  # params that differ from their defaults a row shows without main_params


class StageLookup(Protocol):
    """Where the catalog finds a stage's StageSpec: the pipeline's ``StageRegistry``
    (``Pipeline.stages``), or a mapping {stage name: StageSpec}."""

    def get(self, name: str, /) -> Any: ...


@dataclass
class ArtifactRow:
    """One line of ``domain-pipe list``; every field is JSON-able (``dataclasses.asdict``)."""

    stage: str
    key: str
    node: str  # graph node name, or the stage name for a stage-command run
    profile: str
    params: str  # the main params, "name=value" separated by spaces
    dataset: str  # env-level of the dataset the artifact is of ("" when none)
    score: str  # a short metrics summary ("" when the stage has none)
    created: str  # ISO 8601 local time of timing.finished ("" when unknown)
    bytes: int  # the artifact's files, manifest excluded
    user: bool  # the index records a user run of this key
    made_by: str = ""  # the user's command that made it (train-policy, sweep, ...; "" if none)
    # the manifest's numeric metrics (final_score, steps, ...) as numbers, for --json readers
    metrics: dict[str, float | int] = dataclasses.field(default_factory=dict)

    def as_json(self) -> dict:
        return dataclasses.asdict(self)


# ----------------------------------------------------------------------------------- values
def human_size(n: int) -> str:
    """Bytes as ``512 B``, ``28.3 kB``, ``1.2 MB`` (powers of 1000)."""
    if n < 1000:
        return f"{n} B"
    value = float(n)
    for unit in ("kB", "MB", "GB", "TB"):
        value /= 1000
        if value < 999.95 or unit == "TB":
            return f"{value:.1f} {unit}"
    raise AssertionError("unreachable")


def human_duration(seconds: float | None) -> str:
    """``4.2 s``, ``12m 05s``, ``3h 02m`` ("" when unknown)."""
    if seconds is None:
        return ""
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, secs = divmod(round(seconds), 60)
    if minutes < 60:
        return f"{minutes}m {secs:02d}s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h {minutes:02d}m"


def _iso(timestamp: Any) -> str:
    if not isinstance(timestamp, (int, float)):
        return ""
    return datetime.fromtimestamp(timestamp).astimezone().isoformat(timespec="seconds")


def short_date(iso: str) -> str:
    """``2026-12-13T14:05:09+01:00`` -> ``2026-12-13 14:05`` ("" stays "")."""
    if not iso:
        return ""
    try:
        return datetime.fromisoformat(iso).strftime("%Y-%m-%d %H:%M")
    except ValueError:
        return iso


def _value(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return ",".join(_value(v) for v in value)
    return str(value)


def _flatten(tree: Mapping, prefix: str = "") -> dict[str, Any]:
    """Nested mappings -> {dotted name: leaf value} (lists are leaves)."""
    out: dict[str, Any] = {}
    for name, value in tree.items():
        dotted = f"{prefix}{name}"
        if isinstance(value, Mapping) and value:
            out.update(_flatten(value, dotted + "."))
        else:
            out[dotted] = value
    return out


def _dig(tree: Mapping, dotted: str) -> tuple[bool, Any]:
    node: Any = tree
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return False, None
        node = node[part]
    return True, node


# ------------------------------------------------------------------------------ row fields
def dataset_label(manifest: dict) -> str:
    """``hopper-medium`` (env, then level when there is one) of an artifact's dataset; "" when
    its manifest names none."""
    meta = manifest.get("dataset")
    if not isinstance(meta, Mapping) or not meta.get("env"):
        return ""
    level = meta.get("level")
    return f"{meta['env']}-{level}" if level else str(meta["env"])


def stage_spec(stages: StageLookup | None, name: str) -> StageSpec | None:
    """The StageSpec of ``name`` in ``stages``; None when it is not there or does not load (a
    store may hold artifacts of stages the graph no longer declares)."""
    if stages is None:
        return None
    try:
        spec = stages.get(name)
    except Exception:  # unknown stage, or its module fails to import: the generic summary
        return None
    return spec if isinstance(spec, StageSpec) else None


@cache
def _registry(graph: str, _mtime_ns: int) -> StageRegistry | None:
    try:
        return StageRegistry(load_pipeline(Path(graph)))
    except Exception:  # an unreadable graph: every row gets the generic summary
        return None


def default_stages() -> StageRegistry | None:
    """The stage registry of the graph a command uses when ``--graph`` is not given
    (``find_graph()``); None when there is none."""
    try:
        graph = find_graph().resolve()
        return _registry(str(graph), graph.stat().st_mtime_ns)
    except (UserError, OSError):
        return None


@cache
def _defaults(params_type: type) -> dict:
    """Flattened defaults of a params dataclass ({} when it has no defaults to build)."""
    try:
        return _flatten(params_dict(params_type()))
    except Exception:  # any failure only drops the "differs from default" filter
        return {}


def _hook(hook: Any, manifest: Mapping, empty: Any) -> Any:
    """A StageSpec hook's answer on ``manifest``; ``empty`` when there is none, or it fails
    (a manifest it cannot read must not break a listing of the whole store)."""
    try:
        return empty if hook is None else hook(dict(manifest)) or empty
    except Exception:
        return empty


def params_summary(spec: StageSpec | None, manifest: Mapping) -> str:
    """The main params of a row: the stage's ``main_params`` under its ``param_labels``, with
    the values its ``resolved_params`` reads from the manifest in place of the params' values;
    without main params, the seed and up to ``FALLBACK_PARAMS`` scalars that differ from the
    defaults."""
    params = manifest.get("params") or {}
    if spec is not None and spec.main_params:
        resolved = _hook(spec.resolved_params, manifest, {})
        parts = []
        for name in spec.main_params:
            found, value = (True, resolved[name]) if name in resolved else _dig(params, name)
            if not found or value == "":
                continue
            label = spec.param_labels.get(name, name.rsplit(".", 1)[-1])
            parts.append(f"{label}={_value(value)}")
        return " ".join(parts)
    flat = _flatten(params)
    defaults = _defaults(spec.params_type) if spec is not None else {}
    parts = [f"seed={_value(flat['seed'])}"] if "seed" in flat else []
    changed = [
        name
        for name, value in flat.items()
        if name != "seed"
        and (value is None or isinstance(value, (str, int, float, bool)))
        and name in defaults
        and defaults[name] != value
    ]
    parts += [f"{name}={_value(flat[name])}" for name in changed[:FALLBACK_PARAMS]]
    return " ".join(parts)


def score_summary(spec: StageSpec | None, manifest: Mapping) -> str:
    """The stage's ``summarise`` of the manifest ("" when it declares none, or fails on it)."""
    return "" if spec is None else str(_hook(spec.summarise, manifest, ""))


def _bytes(manifest: dict) -> int:
    files = manifest.get("files") or {}
    return sum(int(f.get("bytes", 0)) for f in files.values() if isinstance(f, Mapping))


def _finished(manifest: dict) -> float:
    value = (manifest.get("timing") or {}).get("finished")
    return float(value) if isinstance(value, (int, float)) else 0.0


def user_keys(store: Store) -> set[str]:
    """Keys of which the index records a user run (gc keeps them)."""
    return set(store.user_runs())


def row_of(
    ref: ArtifactRef,
    users: Mapping[str, str] | AbstractSet[str] = frozenset(),
    spec: StageSpec | None = None,
) -> ArtifactRow:
    """The row of one artifact; ``users``: the user runs' keys, or key -> the command that
    made it (``Store.user_commands``); ``spec``: its stage's StageSpec (None: the generic
    summary)."""
    made_by = users.get(ref.key, "") if isinstance(users, Mapping) else ""
    m = ref.manifest
    return ArtifactRow(
        stage=ref.stage,
        key=ref.key,
        node=str(m.get("node") or ref.stage),
        profile=str(m.get("profile") or ""),
        params=params_summary(spec, m),
        dataset=dataset_label(m),
        score=score_summary(spec, m),
        created=_iso((m.get("timing") or {}).get("finished")),
        bytes=_bytes(m),
        user=ref.key in users,
        made_by=made_by,
        metrics=numeric_metrics(m),
    )


def numeric_metrics(manifest: Mapping) -> dict[str, float | int]:
    """The manifest's metrics that are numbers (not booleans, NaN, text or tables)."""
    metrics = manifest.get("metrics") or {}
    return {
        name: value
        for name, value in metrics.items()
        if isinstance(value, (int, float))
        and not isinstance(value, bool)
        and not (isinstance(value, float) and math.isnan(value))
    }


# --------------------------------------------------------------------------------- queries
def rows(
    store: Store,
    stage: str | None = None,
    *,
    known_stages: Iterable[str] | None = None,
    stages: StageLookup | None = None,
) -> list[ArtifactRow]:
    """Every finished artifact (of ``stage`` when given), oldest first.

    Args:
        known_stages: stage names that are valid even with no artifact in the store (they give
            an empty list); any other ``stage`` not in the store is a UserError.
        stages: where each row's StageSpec comes from (``Pipeline.stages``) [default:
            ``default_stages()``].
    """
    refs = list(store.artifacts())
    if stage is not None:
        present = sorted({r.stage for r in refs})
        if stage not in present and stage not in set(known_stages or ()):
            held = f"stages in it: {', '.join(present)}" if present else "it holds no artifacts"
            raise UserError(f"no stage {stage!r} in the store {store.root} ({held})")
        refs = [r for r in refs if r.stage == stage]
    users = store.user_commands()
    refs.sort(key=lambda r: (_finished(r.manifest), r.stage, r.key))
    lookup = stages if stages is not None else default_stages()
    specs = {name: stage_spec(lookup, name) for name in {r.stage for r in refs}}
    return [row_of(r, users, specs[r.stage]) for r in refs]


def _stage_keys(store: Store) -> Iterator[tuple[str, str]]:
    if not store.root.is_dir():
        return
    for stage_dir in sorted(
        p for p in store.root.iterdir() if p.is_dir() and p.name not in SPECIAL
    ):
        for key_dir in sorted(p for p in stage_dir.iterdir() if p.is_dir()):
            yield stage_dir.name, key_dir.name


class NoSuchArtifact(UserError):
    """No artifact has that key (or key prefix)."""


def find(store: Store, key_or_prefix: str) -> ArtifactRef:
    """The artifact of a full key, a unique key prefix (at least MIN_PREFIX characters), or
    ``stage/key`` (the key part may be a prefix too). UserError when none (``NoSuchArtifact``)
    or several match."""
    query = key_or_prefix.strip()
    stage, _, key = query.rpartition("/")
    if not key:
        raise NoSuchArtifact(f"no artifact with key {query!r} in {store.root}")
    candidates = [(s, k) for s, k in _stage_keys(store) if (not stage or s == stage)]
    exact = [(s, k) for s, k in candidates if k == key]
    if exact:
        matches = exact
    elif len(key) < MIN_PREFIX:
        raise UserError(
            f"key prefix {key!r} is too short: give at least {MIN_PREFIX} characters of a key"
        )
    else:
        matches = [(s, k) for s, k in candidates if k.startswith(key)]
    refs = [ref for s, k in matches if (ref := store.get(s, k)) is not None]
    if not refs:
        raise NoSuchArtifact(f"no artifact with key {query!r} in {store.root}")
    if len(refs) > 1:
        listed = ", ".join(
            f"{r.stage}/{r.key} ({r.manifest.get('node') or r.stage})" for r in refs[:10]
        )
        more = f" and {len(refs) - 10} more" if len(refs) > 10 else ""
        raise UserError(
            f"key {query!r} is ambiguous: it matches {len(refs)} artifacts: {listed}{more}; "
            "give more characters"
        )
    return refs[0]


def _command_line(argv: list[str]) -> str:
    head, *rest = [str(a) for a in argv]
    if Path(head).name == "domain-pipe":
        head = "domain-pipe"
    return shlex.join([head, *rest])


def rebuild_command(ref: ArtifactRef, store: Store, graph_nodes: Iterable[str]) -> str:
    """The command line that rebuilds ``ref``: ``repro NODE`` for a graph node, else the
    recorded invocation (``provenance.argv``), else ``verify --repair`` (from the manifest)."""
    m = ref.manifest
    node = m.get("node")
    root = shlex.quote(str(store.root))
    if node and node in set(graph_nodes):
        profile = f" --profile {shlex.quote(str(m['profile']))}" if m.get("profile") else ""
        return f"domain-pipe repro {shlex.quote(node)}{profile} --store {root}"
    argv = (m.get("provenance") or {}).get("argv")
    if isinstance(argv, list) and argv:
        return _command_line(argv)
    return f"domain-pipe verify --repair --store {root}"


def describe(
    ref: ArtifactRef,
    store: Store,
    graph_nodes: Iterable[str] = (),
    stages: StageLookup | None = None,
) -> dict:
    """Everything ``show`` prints about one artifact, JSON-able.

    Args:
        graph_nodes: the node names of the pipeline graph (decides the ``rebuild`` line).
        stages: where the artifact's StageSpec comes from (``Pipeline.stages``), for the
            ``summary`` (its row's params and score) [default: ``default_stages()``].
    """
    m = ref.manifest
    spec = stage_spec(stages if stages is not None else default_stages(), ref.stage)
    prov = m.get("provenance") or {}
    inputs = {}
    for name, source in sorted((m.get("inputs") or {}).items()):
        s_stage, s_key = source.get("stage", ""), source.get("key", "")
        inputs[name] = {
            "stage": s_stage,
            "key": s_key,
            "ref": f"{s_stage}/{s_key}",
            "exists": store.get(s_stage, s_key) is not None,
        }
    files = [
        {
            "name": rel,
            "path": str(ref.path / rel),
            "bytes": int(f.get("bytes", 0)),
            "sha256": str(f.get("sha256", ""))[:12],
        }
        for rel, f in sorted((m.get("files") or {}).items())
    ]
    return {
        "stage": ref.stage,
        "key": ref.key,
        "node": str(m.get("node") or ref.stage),
        "profile": m.get("profile"),
        "dataset": dataset_label(m),
        "created": _iso((m.get("timing") or {}).get("finished")),
        "wall_s": (m.get("timing") or {}).get("wall_s"),
        "path": str(ref.path),
        "bytes": _bytes(m),
        "user": ref.key in (made_by := store.user_commands()),
        "made_by": made_by.get(ref.key),
        "summary": {"params": params_summary(spec, m), "score": score_summary(spec, m)},
        "params": m.get("params") or {},
        "inputs": inputs,
        "outputs": {n: str(ref.path / rel) for n, rel in sorted((m.get("outputs") or {}).items())},
        "files": files,
        "metrics": m.get("metrics") or {},
        "resolved": m.get("resolved") or {},  # what params left at none resolved to (ω, ...)
        "chosen": m.get("chosen") or {},  # params left at auto: what the host chose, and why
        "provenance": {
            "commit": prov.get("commit"),
            "dirty": prov.get("dirty"),
            "host": prov.get("host"),
            "device": prov.get("device"),
            "torch": (prov.get("packages") or {}).get("torch"),
        },
        "rebuild": rebuild_command(ref, store, graph_nodes),
    }


# ------------------------------------------------------------------------------ formatting
COLUMNS = (
    "created",
    "stage",
    "key",
    "node",
    "profile",
    "dataset",
    "size",
    "user",
    "params",
    "score",
)
WIDTHS: dict[str, int] = {
    "created": 16,
    "stage": 19,
    "key": 20,
    "node": 22,
    "profile": 7,
    "dataset": 20,
    "size": 8,
    "user": 4,
    "params": 0,
    "score": 0,
}
RIGHT = frozenset({"size"})


def _cells(row: ArtifactRow) -> dict[str, str]:
    return {
        "created": short_date(row.created),
        "stage": row.stage,
        "key": row.key,
        "node": row.node,
        "profile": row.profile,
        "dataset": row.dataset or "-",
        "size": human_size(row.bytes),
        "user": (row.made_by or "user") if row.user else "",
        "params": row.params,
        "score": row.score,
    }


def _join(cells: Mapping[str, str], widths: Mapping[str, int]) -> str:
    parts = []
    for col in COLUMNS:
        width = widths.get(col, 0)
        parts.append(cells[col].rjust(width) if col in RIGHT else cells[col].ljust(width))
    return "  ".join(parts).rstrip()


def _made_by(info: Mapping[str, Any]) -> str:
    """``show``'s "user run" line: yes, and which command made it (gc keeps it), or no."""
    if not info.get("user"):
        return "no"
    return f"yes, made by {info['made_by']}" if info.get("made_by") else "yes"


def format_row(row: ArtifactRow, widths: Mapping[str, int] | None = None) -> str:
    """One row as aligned columns: created, stage, key, node, profile, dataset, size, user,
    params, score (fixed ``WIDTHS`` unless given; a longer value widens its cell)."""
    return _join(_cells(row), WIDTHS if widths is None else widths)


def format_rows(rows: list[ArtifactRow], header: bool = True) -> list[str]:
    """A table: a header line, then one line per row, columns as wide as their widest cell."""
    cells = [_cells(r) for r in rows]
    titles = {col: col for col in COLUMNS}
    widths = {
        col: max(len(c[col]) for c in [titles, *cells]) if col not in ("score",) else 0
        for col in COLUMNS
    }
    lines = [_join(c, widths) for c in cells]
    return [_join(titles, widths), *lines] if header else lines


def short_value(value: Any) -> str:
    """A table cell: floats to 4 significant digits, None as "-", the rest as text."""
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _metric(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_metric(v) for v in value) + "]"
    return _value(value)


def _aligned(pairs: list[tuple[str, str]], indent: str = "  ") -> list[str]:
    if not pairs:
        return [f"{indent}(none)"]
    width = max(len(name) for name, _ in pairs)
    return [f"{indent}{name.ljust(width)}  {text}".rstrip() for name, text in pairs]


def _metric_pairs(metrics: Mapping) -> list[tuple[str, str]]:
    pairs = []
    for name, value in _flatten(metrics).items():
        if isinstance(value, list) and value and all(isinstance(v, Mapping) for v in value):
            for i, item in enumerate(value):
                text = " ".join(f"{k}={_metric(v)}" for k, v in _flatten(item).items())
                pairs.append((f"{name}[{i}]", text))
        else:
            pairs.append((name, _metric(value)))
    return pairs


def _provenance(p: Mapping) -> str:
    parts = []
    if p.get("commit"):
        state = {True: " (dirty)", False: " (clean)"}.get(p.get("dirty"), " (dirty unknown)")
        parts.append(f"git {str(p['commit'])[:12]}{state}")
    else:
        parts.append("git unknown")
    for name in ("host", "device", "torch"):
        if p.get(name):
            parts.append(f"{name} {p[name]}")
    return ", ".join(parts)


def _ran_at(info: Mapping[str, Any]) -> list[tuple[str, str]]:
    """``show``'s line of the precision a run trained at (``bf16 (auto: this CPU has
    avx512_bf16)`` where the host chose it), and of any other param the host chose."""
    chosen = dict(info.get("chosen") or {})
    params = info.get("params") or {}
    if "precision" in params:
        chosen.setdefault("precision", str(params["precision"]))
    return sorted(chosen.items())


def format_show(info: dict) -> list[str]:
    """``describe``'s dict as plain-text lines: a summary block, then params, inputs, outputs,
    files and metrics, each aligned."""
    created = short_date(info.get("created") or "")
    wall = human_duration(info.get("wall_s"))
    stage_summary = info.get("summary") or {}
    summary = [
        ("node", str(info.get("node", ""))),
        ("profile", str(info.get("profile") or "")),
        ("dataset", info.get("dataset") or "-"),
        *[
            (label, str(stage_summary[name]))
            for label, name in (("main params", "params"), ("score", "score"))
            if stage_summary.get(name)
        ],
        *_ran_at(info),
        ("created", f"{created} (took {wall})" if wall else created),
        ("size", human_size(int(info.get("bytes", 0)))),
        ("user run", _made_by(info)),
        ("path", str(info.get("path", ""))),
        ("provenance", _provenance(info.get("provenance") or {})),
        ("rebuild", str(info.get("rebuild", ""))),
    ]
    inputs = [
        (name, f"{i['ref']}" + ("" if i.get("exists") else "  (missing from the store)"))
        for name, i in (info.get("inputs") or {}).items()
    ]
    files = info.get("files") or []
    size_w = max((len(human_size(f["bytes"])) for f in files), default=0)
    lines = [f"{info['stage']}/{info['key']}", *_aligned(summary)]
    lines += [
        "params",
        *_aligned([(n, _value(v)) for n, v in _flatten(info.get("params") or {}).items()]),
    ]
    if info.get("resolved"):  # a none in params is "the default": say which one it was
        lines += [
            "resolved (the run's defaults, as it ran)",
            *_aligned([(n, _value(v)) for n, v in info["resolved"].items()]),
        ]
    lines += ["inputs", *_aligned(inputs)]
    lines += ["outputs", *_aligned(list((info.get("outputs") or {}).items()))]
    lines += [
        "files",
        *_aligned(
            [(f["name"], f"{human_size(f['bytes']).rjust(size_w)}  {f['sha256']}") for f in files]
        ),
    ]
    lines += ["metrics", *_aligned(_metric_pairs(info.get("metrics") or {}))]
    return lines
