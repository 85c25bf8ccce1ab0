"""What is in a store: the rows of ``domain-pipe list`` and the details of ``domain-pipe show``.

Pure functions over a :class:`Store` (no printing, no CLI): ``rows`` summarises every finished
artifact, ``find`` resolves a key or a unique key prefix, ``describe`` gathers one artifact's
manifest into a JSON-able dict, and ``format_row`` / ``format_rows`` / ``format_show`` turn them
into aligned plain text.
"""

from __future__ import annotations

import dataclasses
import importlib
import re
import shlex
from collections.abc import Iterable, Iterator, Mapping
from collections.abc import Set as AbstractSet
from dataclasses import dataclass
from datetime import datetime
from functools import cache
from pathlib import Path
from typing import Any

from domain_pipe.core.errors import UserError
from domain_pipe.store.store import SPECIAL, ArtifactRef, Store

__all__ = [
    "MAIN_PARAMS",
    "ArtifactRow",
    "describe",
    "find",
    "format_row",
    "format_rows",
    "format_show",
    "human_duration",
    "human_size",
    "rows",
]

MIN_PREFIX = 4  # characters of a key prefix ``find`` accepts

# The parameters a row shows per stage (dotted names into the manifest's params); stages not
# listed show their seed and up to ``FALLBACK_PARAMS`` scalars that differ from their defaults.
MAIN_PARAMS: dict[str, tuple[str, ...]] = {
    "train-policy": (
        "method.algo",
        "method.cql_lambda",
        "method.rollout_length",
        "method.omega",
        "seed",
        "method.total_steps",
    ),
    "fit-model": ("ensemble.max_epochs", "ensemble.lr", "seed"),
    "make-dataset-toy": ("transitions", "seed"),
    "make-dataset-random": ("env", "transitions", "seed"),
    "make-dataset-mujoco": ("env", "level", "transitions", "seed"),
    "import-dataset": ("format", "env", "level"),
    "eval-model-error": ("policy", "starts", "seed"),
    "train-sac-online": ("env", "online.total_steps", "seed"),
}
LABELS: dict[str, str] = {
    "method.cql_lambda": "λ",
    "method.rollout_length": "H",
    "method.omega": "ω",
    "method.total_steps": "steps",
    "ensemble.max_epochs": "epochs",
    "online.total_steps": "steps",
}
FALLBACK_PARAMS = 3
# What each ``algo`` is: the baselines are ablations on DOMAIN's engine, not the published
# codes (published COMBO also penalises real states with 3 x 10 actions; see docs/design.md §5.3)
ALGO_NAMES = {
    "domain": "DOMAIN",
    "combo": "combo (DOMAIN's engine with ω uniform)",
    "mopo": "mopo (DOMAIN's engine with MOPO's reward penalty)",
}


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
def _dataset(manifest: dict) -> str:
    meta = manifest.get("dataset")
    if not isinstance(meta, Mapping) or not meta.get("env"):
        return ""
    level = meta.get("level")
    return f"{meta['env']}-{level}" if level else str(meta["env"])


@cache
def _stage_defaults(stage: str) -> dict | None:
    """Flattened defaults of a project stage's params dataclass, by the module naming convention
    (``fit-model`` -> ``domain_pipe.stages.fit_model``); None when that does not resolve."""
    try:
        module = importlib.import_module(f"domain_pipe.stages.{stage.replace('-', '_')}")
        params_type = module.STAGE.params_type
        from domain_pipe.store.stage import params_dict

        return _flatten(params_dict(params_type()))
    except Exception:  # any failure only drops the "differs from default" filter
        return None


def _omega(params: Mapping) -> str:
    method = params.get("method") or {}
    algo = method.get("algo", "domain")
    if algo == "mopo":
        return "none"
    return method.get("omega") or ("uniform" if algo == "combo" else "kl")


def params_summary(stage: str, params: Mapping) -> str:
    """The main params of a row: ``MAIN_PARAMS[stage]``, or the generic fallback."""
    names = MAIN_PARAMS.get(stage)
    if names is not None:
        parts = []
        for name in names:
            found, value = _dig(params, name)
            if stage == "train-policy" and name == "method.omega":
                found, value = True, _omega(params)
            if not found or value == "":
                continue
            parts.append(f"{LABELS.get(name, name.rsplit('.', 1)[-1])}={_value(value)}")
        return " ".join(parts)
    flat = _flatten(params)
    defaults = _stage_defaults(stage) or {}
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


def _g(value: Any, spec: str = ".3g") -> str:
    return format(value, spec) if isinstance(value, (int, float)) else str(value)


def score_summary(stage: str, metrics: Mapping) -> str:
    """A short summary of an artifact's metrics ("" when the stage has none)."""
    if stage == "train-policy":
        if metrics.get("final_score") is not None:
            text = f"score {_g(metrics['final_score'], '.1f')}"
        elif metrics.get("final_return") is not None:
            text = f"return {_g(metrics['final_return'], '.2f')}"
        else:
            return "no evaluations" if metrics.get("evaluations") == 0 else ""
        of = str(metrics.get("score_of") or "")
        last = re.search(r"last (\d+)", of)
        return (
            f"{text} (last {last.group(1)} evals)" if last else (f"{text} ({of})" if of else text)
        )
    if stage == "fit-model" and metrics.get("elite_holdout_mse") is not None:
        return f"elite MSE {_g(metrics['elite_holdout_mse'])}"
    if stage == "eval-model-error" and isinstance(metrics.get("rows"), list):
        cells = [
            f"H{r['horizon']} {_g(r['mean'])}"
            for r in metrics["rows"]
            if isinstance(r, Mapping) and "horizon" in r and "mean" in r
        ]
        return "error " + " ".join(cells) if cells else ""
    if stage == "train-sac-online" and metrics.get("expert_eval_return") is not None:
        text = f"expert return {_g(metrics['expert_eval_return'], '.1f')}"
        if metrics.get("expert_eval_score") is not None:
            text += f" (score {_g(metrics['expert_eval_score'], '.1f')})"
        return text
    if "transitions" in metrics and "episodes" in metrics:
        return f"{metrics['transitions']} transitions, {metrics['episodes']} episodes"
    return ""


def _bytes(manifest: dict) -> int:
    files = manifest.get("files") or {}
    return sum(int(f.get("bytes", 0)) for f in files.values() if isinstance(f, Mapping))


def _finished(manifest: dict) -> float:
    value = (manifest.get("timing") or {}).get("finished")
    return float(value) if isinstance(value, (int, float)) else 0.0


def user_keys(store: Store) -> set[str]:
    """Keys of which the index records a user run (gc keeps them)."""
    return set(store.user_runs())


def row_of(ref: ArtifactRef, users: AbstractSet[str] = frozenset()) -> ArtifactRow:
    m = ref.manifest
    return ArtifactRow(
        stage=ref.stage,
        key=ref.key,
        node=str(m.get("node") or ref.stage),
        profile=str(m.get("profile") or ""),
        params=params_summary(ref.stage, m.get("params") or {}),
        dataset=_dataset(m),
        score=score_summary(ref.stage, m.get("metrics") or {}),
        created=_iso((m.get("timing") or {}).get("finished")),
        bytes=_bytes(m),
        user=ref.key in users,
    )


# --------------------------------------------------------------------------------- queries
def rows(
    store: Store, stage: str | None = None, *, known_stages: Iterable[str] | None = None
) -> list[ArtifactRow]:
    """Every finished artifact (of ``stage`` when given), oldest first.

    Args:
        known_stages: stage names that are valid even with no artifact in the store (they give
            an empty list); any other ``stage`` not in the store is a UserError.
    """
    refs = list(store.artifacts())
    if stage is not None:
        present = sorted({r.stage for r in refs})
        if stage not in present and stage not in set(known_stages or ()):
            held = f"stages in it: {', '.join(present)}" if present else "it holds no artifacts"
            raise UserError(f"no stage {stage!r} in the store {store.root} ({held})")
        refs = [r for r in refs if r.stage == stage]
    users = user_keys(store)
    refs.sort(key=lambda r: (_finished(r.manifest), r.stage, r.key))
    return [row_of(r, users) for r in refs]


def _stage_keys(store: Store) -> Iterator[tuple[str, str]]:
    if not store.root.is_dir():
        return
    for stage_dir in sorted(
        p for p in store.root.iterdir() if p.is_dir() and p.name not in SPECIAL
    ):
        for key_dir in sorted(p for p in stage_dir.iterdir() if p.is_dir()):
            yield stage_dir.name, key_dir.name


def find(store: Store, key_or_prefix: str) -> ArtifactRef:
    """The artifact of a full key, a unique key prefix (at least MIN_PREFIX characters), or
    ``stage/key`` (the key part may be a prefix too). UserError when none or several match."""
    query = key_or_prefix.strip()
    stage, _, key = query.rpartition("/")
    if not key:
        raise UserError(f"no artifact with key {query!r} in {store.root}")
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
        raise UserError(f"no artifact with key {query!r} in {store.root}")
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


def describe(ref: ArtifactRef, store: Store, graph_nodes: Iterable[str] = ()) -> dict:
    """Everything ``show`` prints about one artifact, JSON-able.

    Args:
        graph_nodes: the node names of the pipeline graph (decides the ``rebuild`` line).
    """
    m = ref.manifest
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
        {"path": rel, "bytes": int(f.get("bytes", 0)), "sha256": str(f.get("sha256", ""))[:12]}
        for rel, f in sorted((m.get("files") or {}).items())
    ]
    return {
        "stage": ref.stage,
        "key": ref.key,
        "node": str(m.get("node") or ref.stage),
        "profile": m.get("profile"),
        "dataset": _dataset(m),
        "created": _iso((m.get("timing") or {}).get("finished")),
        "wall_s": (m.get("timing") or {}).get("wall_s"),
        "path": str(ref.path),
        "bytes": _bytes(m),
        "user": ref.key in user_keys(store),
        "params": m.get("params") or {},
        "inputs": inputs,
        "outputs": {n: str(ref.path / rel) for n, rel in sorted((m.get("outputs") or {}).items())},
        "files": files,
        "metrics": m.get("metrics") or {},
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
        "user": "user" if row.user else "",
        "params": row.params,
        "score": row.score,
    }


def _join(cells: Mapping[str, str], widths: Mapping[str, int]) -> str:
    parts = []
    for col in COLUMNS:
        width = widths.get(col, 0)
        parts.append(cells[col].rjust(width) if col in RIGHT else cells[col].ljust(width))
    return "  ".join(parts).rstrip()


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


def format_show(info: dict) -> list[str]:
    """``describe``'s dict as plain-text lines: a summary block, then params, inputs, outputs,
    files and metrics, each aligned."""
    created = short_date(info.get("created") or "")
    wall = human_duration(info.get("wall_s"))
    summary = [
        ("node", str(info.get("node", ""))),
        ("profile", str(info.get("profile") or "")),
        ("dataset", info.get("dataset") or "-"),
        ("created", f"{created} (took {wall})" if wall else created),
        ("size", human_size(int(info.get("bytes", 0)))),
        ("user run", "yes" if info.get("user") else "no"),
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
    lines += ["inputs", *_aligned(inputs)]
    lines += ["outputs", *_aligned(list((info.get("outputs") or {}).items()))]
    lines += [
        "files",
        *_aligned(
            [(f["path"], f"{human_size(f['bytes']).rjust(size_w)}  {f['sha256']}") for f in files]
        ),
    ]
    lines += ["metrics", *_aligned(_metric_pairs(info.get("metrics") or {}))]
    return lines
