"""Results bundles: what a build learned, without its weights, buffers or data.

A bundle is a directory that a report reads as it reads a store (``report --results DIR``), so
a build can span days and machines, and a user can share results without weights:

    DIR/bundle.json                   the format, and a line per artifact (stage, key, node,
                                      commit, CPU); rewritten from the records after each export
    DIR/<stage>/<key>/manifest.json   the store's manifest, unchanged (params, inputs, dataset,
                                      provenance, timing, metrics)
    DIR/<stage>/<key>/record.json     the same run as a reader wants it (``run_record``)
    DIR/<stage>/<key>/<file>          the artifact's small files (``KEPT_SUFFIXES``: its
                                      eval.jsonl, tables, figures); weights, checkpoints,
                                      replay buffers and datasets stay in the store
    DIR/peer-checks/ALGO-DATASET.json optional: a peer check (``benchmarks/peer_check.py
                                      --bundle``), shown by the report (``report/peer_checks``)

An artifact is exported with everything it was made from (its inputs' records, transitively),
so a train-policy run carries its dataset's and model's manifests: the dataset description,
the behaviour score and the cost of each stage. Records are written whole or not at all (a
temp directory renamed into place).

Rules (docs/design.md §9.5):

- A bundle is read as the store is: ``load`` checks each bundle's ``bundle.json`` against its
  records (a listed record missing, or a record not listed, refuses) and each kept file
  against its manifest's size and sha256 (each file hashed once); a file the record left out
  on purpose (``record.json``'s ``omitted_files``: weights, buffers, data) is not missing.
  Anything damaged is one ``UserError`` line naming the bundle, the record (stage/key, node)
  and the file, before anything is written.
- Exporting into an existing bundle merges by key: the bundle is checked first, a key already
  there with the same digests is left as it is, a key there with other bytes refuses (one key,
  one content per bundle), and ``bundle.json`` is rewritten from the records.
- ``--results DIR`` with no ``bundle.json`` but an ``index.json`` (``INDEX_FORMAT``) is a
  directory of bundles: its ``read`` list, in order, is what the report reads (the first
  bundle holding a key is read); ``not_read`` names the others with a reason. A directory of
  bundles without index.json refuses (the order decides which copy of a key is read).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Iterable, Sequence
from dataclasses import MISSING, dataclass, fields, is_dataclass
from pathlib import Path

from domain_pipe.core.errors import UserError
from domain_pipe.report.runs import flat_params
from domain_pipe.store.gc import with_upstream
from domain_pipe.store.hashing import file_sha256
from domain_pipe.store.store import ArtifactRef

FORMAT = "domain-pipe-results/1"
INDEX = "bundle.json"
DIR_INDEX = "index.json"  # a directory of bundles: which it holds, which a report reads, in order
INDEX_FORMAT = "domain-pipe-results-index/1"
RECORD = "record.json"
MANIFEST = "manifest.json"
# the files a record keeps: logs, tables and figures (weights .pt, data .hdf5, parquet stay)
KEPT_SUFFIXES = frozenset({".json", ".jsonl", ".csv", ".md", ".tex", ".txt", ".png", ".svg"})


@dataclass
class Exported:
    """What one export did."""

    to: Path
    written: list[str]  # "stage/key" of the records written now
    present: list[str]  # "stage/key" already in the bundle (same key: same content)
    kept_bytes: int  # bytes of the files copied now
    omitted_bytes: int  # bytes of the files left in the store (weights, buffers, data)

    def as_json(self) -> dict:
        return {
            "to": str(self.to),
            "written": self.written,
            "present": self.present,
            "kept_bytes": self.kept_bytes,
            "omitted_bytes": self.omitted_bytes,
        }


def export(
    roots: Iterable[ArtifactRef], store_artifacts: Sequence[ArtifactRef], to: Path
) -> Exported:
    """Write ``roots`` and everything they were made from as records of the bundle ``to``.

    Args:
        roots: the artifacts asked for (artifacts of the store).
        store_artifacts: every artifact of that store (where the inputs are looked up; an
            input no longer in the store is named in the manifest but not exported).
        to: the bundle directory: new, empty, or a bundle to add to.
    Raises:
        UserError: ``to`` is a file or a non-empty directory that is no bundle; a bundle that
            is damaged (``read_bundle``) or holds one of the keys with other bytes; a kept file
            whose bytes differ from its manifest's digest (the store needs ``verify``).
    """
    check_target(to)
    keys = with_upstream(list(store_artifacts), {ref.key for ref in roots})
    chosen = sorted((r for r in store_artifacts if r.key in keys), key=lambda r: (r.stage, r.key))
    if (to / INDEX).is_file():  # adding to a bundle: it must be sound, and agree key by key
        held = {ref.key: ref for ref in read_bundle(to, flag="--to")}
        for ref in chosen:
            there = held.get(ref.key)
            if there is not None and _digests(there) != _digests(ref):
                raise UserError(
                    f"--to {to}: {ref.stage}/{ref.key} ({_node(ref)}) is already there with "
                    f"other bytes (built on {cpu_of(there)} at commit {_commit(there)}; the "
                    f"store's on {cpu_of(ref)} at {_commit(ref)}); a bundle holds one content per "
                    "key: export into another bundle"
                )
    new = [ref for ref in chosen if not (to / ref.stage / ref.key / MANIFEST).is_file()]
    kept_files = {ref.key: _kept_files(ref) for ref in new}  # all checked before any is written
    to.mkdir(parents=True, exist_ok=True)
    present = [f"{r.stage}/{r.key}" for r in chosen if r.key not in kept_files]
    done = Exported(to, [], present, 0, 0)
    try:
        for ref in new:
            kept, omitted = _write_record(ref, kept_files[ref.key], to / ref.stage)
            done.written.append(f"{ref.stage}/{ref.key}")
            done.kept_bytes += kept
            done.omitted_bytes += omitted
    finally:  # an export cut short still leaves a bundle that lists what it holds
        write_index(to)
    return done


def check_target(to: Path) -> None:
    """Refuse a bundle destination that is a file, or a directory holding something else."""
    if to.exists() and not to.is_dir():
        raise UserError(f"--to {to}: a file, not a directory")
    if to.is_dir() and any(to.iterdir()) and not (to / INDEX).is_file():
        raise UserError(
            f"--to {to}: a non-empty directory that is no results bundle (no {INDEX}); give a "
            "new directory or an existing bundle"
        )


def _kept_files(ref: ArtifactRef) -> dict[str, bytes]:
    """The artifact's files a record keeps (``KEPT_SUFFIXES``), their bytes checked against the
    manifest's digests."""
    kept = {}
    for rel, info in sorted((ref.manifest.get("files") or {}).items()):
        if Path(rel).suffix.lower() not in KEPT_SUFFIXES or rel in (MANIFEST, RECORD):
            continue
        data = (ref.path / rel).read_bytes()
        if info.get("sha256") and hashlib.sha256(data).hexdigest() != info["sha256"]:
            raise UserError(
                f"{ref.stage}/{ref.key}: {rel} differs from its manifest's digest; run "
                "domain-pipe verify on the store before exporting"
            )
        kept[rel] = data
    return kept


def _write_record(ref: ArtifactRef, kept: dict[str, bytes], stage_dir: Path) -> tuple[int, int]:
    """The record of one artifact under ``stage_dir/<key>`` with its ``kept`` files, via a temp
    directory renamed into place. Returns: (bytes kept, bytes omitted)."""
    files = ref.manifest.get("files") or {}
    omitted = {rel: int(info.get("bytes", 0)) for rel, info in files.items() if rel not in kept}
    tmp = stage_dir / f".{ref.key}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        for rel, data in kept.items():
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            (tmp / rel).write_bytes(data)
        (tmp / MANIFEST).write_text(json.dumps(ref.manifest, indent=1, sort_keys=True) + "\n")
        (tmp / RECORD).write_text(json.dumps(run_record(ref, omitted), indent=1) + "\n")
        os.replace(tmp, stage_dir / ref.key)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return sum(len(d) for d in kept.values()), sum(omitted.values())


def run_record(ref: ArtifactRef, omitted: dict[str, int]) -> dict:
    """One artifact as a reader wants it: what ran (node, params as dotted paths), on what data,
    where (commit, CPU, threads), how long, and what it scored; the files left out by size."""
    m = ref.manifest
    prov = m.get("provenance") or {}
    timing = m.get("timing") or {}
    return {
        "stage": ref.stage,
        "key": ref.key,
        "node": m.get("node"),
        "profile": m.get("profile"),
        "params": {k: json.loads(v) for k, v in flat_params(m.get("params") or {}).items()},
        "resolved": m.get("resolved") or {},
        "dataset": m.get("dataset"),
        "inputs": {
            n: f"{i.get('stage')}/{i.get('key')}" for n, i in (m.get("inputs") or {}).items()
        },
        "commit": prov.get("commit"),
        "dirty": prov.get("dirty"),
        "machine": {
            "cpu": prov.get("cpu"),
            "torch_threads": prov.get("torch_threads"),
            "cpu_kernels": prov.get("cpu_kernels"),  # absent (None) before session 38
            "mkl_cbwr": prov.get("mkl_cbwr"),
            "device": prov.get("device"),
        },  # fmt: skip
        "wall_s": timing.get("wall_s"),
        "finished": _iso(timing.get("finished")),
        "metrics": m.get("metrics") or {},
        "omitted_files": omitted,
    }


def write_index(bundle: Path) -> None:
    """``bundle.json`` from the records present (so an interrupted export leaves a bundle whose
    index says what it holds)."""
    rows = []
    for ref in _records(bundle):
        prov = ref.manifest.get("provenance") or {}
        rows.append(
            {
                "stage": ref.stage,
                "key": ref.key,
                "node": ref.manifest.get("node"),
                "commit": prov.get("commit"),
                "cpu": prov.get("cpu"),
                "finished": _iso((ref.manifest.get("timing") or {}).get("finished")),
            }
        )
    index = {"format": FORMAT, "artifacts": rows}
    tmp = bundle / f".{INDEX}.tmp-{os.getpid()}"
    tmp.write_text(json.dumps(index, indent=1) + "\n")
    os.replace(tmp, bundle / INDEX)


@dataclass
class Loaded:
    """The records of some bundles, each key once."""

    refs: list[ArtifactRef]
    # one per key that two bundles hold with other bytes (a key names the code and the inputs,
    # not the bytes: a build on another CPU rounds otherwise); the first bundle's counts:
    # {stage, key, node, read (bundle), read_cpu, other (bundle), other_cpu}
    conflicts: list[dict]
    bundles: list[Path]  # the bundles read, in order (a directory of bundles expanded)


def load(paths: Sequence[Path]) -> Loaded:
    """The records of the bundles as artifacts (``path`` is the record's directory, so
    ``ref.file(name)`` reads a kept file); an artifact in several bundles counts once, by key,
    from the first bundle that holds it; where another holds the key with other file digests
    the conflict is named, not hidden. A path may be a directory of bundles (``bundles``).

    Raises:
        UserError: a path that is no bundle, of another format, or a damaged bundle
            (``read_bundle``).
    """
    found: dict[str, tuple[ArtifactRef, Path]] = {}
    conflicts: list[str] = []
    bundles = [b for path in paths for b in expand(path).read]
    for bundle in bundles:
        for ref in read_bundle(bundle):
            first = found.setdefault(ref.key, (ref, bundle))
            if first[0] is not ref and _digests(first[0]) != _digests(ref):
                conflicts.append(
                    {
                        "stage": ref.stage,
                        "key": ref.key,
                        "node": ref.manifest.get("node"),
                        "read": first[1],
                        "read_cpu": cpu_of(first[0]),
                        "other": bundle,
                        "other_cpu": cpu_of(ref),
                    }
                )
    return Loaded([ref for ref, _ in found.values()], conflicts, bundles)


@dataclass
class Bundles:
    """What one ``--results`` path names: the bundles to read, in order, and those a directory
    of bundles holds but does not read (name -> why)."""

    read: list[Path]
    not_read: dict[str, str]


def side_files(bundles: Sequence[Path]) -> dict[str, list[Path]]:
    """The bundles' side folders (benchmarks' JSON beside the records, e.g. ``peer-checks``,
    ``mechanism-checks``: a folder holding ``*.json`` files itself, where a stage's folder holds
    only key folders) -> their JSON files, over every bundle given, in order."""
    out: dict[str, list[Path]] = {}
    for bundle in bundles:
        for folder in sorted(p for p in bundle.iterdir() if p.is_dir()):
            files = sorted(folder.glob("*.json"))
            if files:
                out.setdefault(folder.name, []).extend(files)
    return out


def expand(path: Path) -> Bundles:
    """A bundle as itself; a directory of bundles as its ``index.json`` orders them.

    Raises:
        UserError: no bundle and no index.json; an index.json that is not this format, names a
            bundle that is not there, or leaves out one that is.
    """
    if (path / INDEX).is_file():
        return Bundles([path], {})
    index = path / DIR_INDEX
    held = sorted(p.parent.name for p in path.glob(f"*/{INDEX}")) if path.is_dir() else []
    if not index.is_file():
        if held:
            raise UserError(
                f"--results {path}: a directory of {len(held)} bundles but no {DIR_INDEX} to "
                f"say which a report reads, in which order; write one ({INDEX_FORMAT}: "
                '{"read": [...], "not_read": {name: why}}, docs/design.md §9.5) or name '
                "each bundle with --results"
            )
        raise UserError(
            f"--results {path}: not a results bundle (no {INDEX}; make one with "
            "domain-pipe export-results) and no directory of bundles (no index.json)"
        )
    try:
        data = json.loads(index.read_text())
        fmt, read, not_read = data.get("format"), data["read"], data.get("not_read") or {}
        if not (isinstance(read, list) and isinstance(not_read, dict)):
            raise TypeError
        read, not_read = [str(n) for n in read], {str(k): str(v) for k, v in not_read.items()}
    except (json.JSONDecodeError, AttributeError, KeyError, TypeError):
        raise UserError(
            f"--results {index}: not a bundle index (a JSON object with format, read: [names], "
            "not_read: {name: why})"
        ) from None
    if fmt != INDEX_FORMAT:
        raise UserError(f"--results {index}: format {fmt!r}, this version reads {INDEX_FORMAT}")
    absent = [n for n in [*read, *not_read] if n not in held]
    if absent:
        raise UserError(f"--results {index}: names {', '.join(absent)}, not a bundle in {path}")
    unlisted = [n for n in held if n not in read and n not in not_read]
    if unlisted:
        raise UserError(
            f"--results {index}: bundle(s) {', '.join(unlisted)} in {path} are neither in "
            "read nor in not_read; add each to one of them"
        )
    return Bundles([path / n for n in read], not_read)


def read_bundle(bundle: Path, flag: str = "--results") -> list[ArtifactRef]:
    """A bundle's records, checked as the store checks an artifact: its bundle.json (format,
    and the records it lists are the records there), and each record's kept files against its
    manifest (size, then sha256; each file read once).

    Raises:
        UserError: one line naming the bundle, the record (stage/key, node) and the file.
    """
    index = bundle / INDEX
    if not index.is_file():
        raise UserError(
            f"{flag} {bundle}: not a results bundle (no {INDEX}; make one with "
            "domain-pipe export-results)"
        )
    try:
        data = json.loads(index.read_text())
        fmt = data.get("format")
        listed = {f"{row['stage']}/{row['key']}": row for row in data.get("artifacts") or []}
    except (json.JSONDecodeError, AttributeError, KeyError, TypeError):
        raise UserError(f"{flag} {bundle}: {INDEX} is not a bundle index (damaged)") from None
    if fmt != FORMAT:
        raise UserError(f"{flag} {bundle}: format {fmt!r}, this version reads {FORMAT}")
    refs = _records(bundle)
    present = {f"{ref.stage}/{ref.key}": ref for ref in refs}
    for name, row in listed.items():
        if name not in present:
            raise UserError(
                f"{flag} {bundle}: {name} ({_row_node(row)}) is listed in {INDEX} "
                "but its record is missing (a damaged bundle: restore it or export it again)"
            )
    for name, ref in present.items():
        if name not in listed:
            raise UserError(
                f"{flag} {bundle}: {name} ({_node(ref)}) is there but not listed in {INDEX} (a "
                "record added by hand, or an export cut short: export it again)"
            )
    for ref in refs:
        problem = _record_problem(ref)
        if problem:
            raise UserError(
                f"{flag} {bundle}: {ref.stage}/{ref.key} ({_node(ref)}): {problem} (a damaged "
                "bundle: restore it or export it again)"
            )
    return refs


def _record_problem(ref: ArtifactRef) -> str | None:
    """The first way a record's files differ from its manifest, or None: a kept file missing,
    of another size or sha256; record.json unreadable. Files the record omitted are not
    looked for."""
    try:
        record = json.loads((ref.path / RECORD).read_text())
        omitted = record.get("omitted_files") or {}
    except FileNotFoundError:
        return f"{RECORD} is missing"
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
        return f"{RECORD} is not JSON"
    for rel, info in sorted((ref.manifest.get("files") or {}).items()):
        if rel in omitted:
            continue
        path = ref.path / rel
        if not path.is_file():
            return f"{rel} is missing (not among the record's omitted files)"
        size = path.stat().st_size
        if info.get("bytes") is not None and size != int(info["bytes"]):
            return f"{rel} is {size} bytes, its manifest says {info['bytes']} (cut short?)"
        if info.get("sha256") and file_sha256(path) != info["sha256"]:
            return f"{rel} differs from its manifest's sha256 (changed)"
    return None


def _digests(ref: ArtifactRef) -> dict[str, str | None]:
    return {rel: info.get("sha256") for rel, info in (ref.manifest.get("files") or {}).items()}


def cpu_of(ref: ArtifactRef) -> str:
    """The CPU a record was built on, as its provenance names it."""
    return (ref.manifest.get("provenance") or {}).get("cpu") or "an unknown CPU"


def _commit(ref: ArtifactRef) -> str:
    return ((ref.manifest.get("provenance") or {}).get("commit") or "unknown")[:12]


def _node(ref: ArtifactRef) -> str:
    return _row_node(ref.manifest)


def _row_node(row: dict) -> str:
    """ "node NAME" of a manifest or a bundle.json row ("no node" for a user run)."""
    return f"node {row['node']}" if row.get("node") else "no node"


def _records(bundle: Path) -> list[ArtifactRef]:
    refs = []
    for path in sorted(bundle.glob(f"*/*/{MANIFEST}")):
        try:
            manifest = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise UserError(f"{path}: not JSON (a damaged results bundle)") from None
        stage, key = path.parent.parent.name, path.parent.name
        if not isinstance(manifest, dict) or (manifest.get("stage"), manifest.get("key")) != (
            stage,
            key,
        ):
            raise UserError(f"{path}: its stage/key is not {stage}/{key} (a damaged bundle)")
        refs.append(ArtifactRef(stage, key, path.parent, manifest))
    return refs


def params_match(
    ref: ArtifactRef, params: dict, chosen: Iterable[str] = (), defaults: dict | None = None
) -> bool:
    """Whether a record has a planned node's resolved params (its key may differ by the code and
    versions it was built with).

    Args:
        chosen: top-level params the host chose for the plan (left at ``auto``: the cpu
            profile's precision); a record that differs in those alone matches too (built
            where the host chose otherwise: bf16 on a CPU with bf16 units).
        defaults: the stage's params at their code defaults (``field_defaults``): a field the
            record lacks (built before the field existed) counts at its default, since a new
            field's default keeps the computation it had before (docs/design.md §3.2).
    """
    theirs = ref.manifest.get("params")
    if isinstance(theirs, dict) and defaults:
        theirs = _with_defaults(theirs, params, defaults)
    if theirs == params:
        return True
    skip = set(chosen)
    if not skip or not isinstance(theirs, dict):
        return False
    return {k: v for k, v in theirs.items() if k not in skip} == {
        k: v for k, v in params.items() if k not in skip
    }


def field_defaults(params_type: type) -> dict:
    """A params dataclass's fields at their code defaults, nested dataclasses as dicts (a field
    with no default is left out)."""
    out: dict = {}
    for f in fields(params_type):
        if f.default is not MISSING:
            value = f.default
        elif f.default_factory is not MISSING:
            value = f.default_factory()
        else:
            continue
        out[f.name] = field_defaults(type(value)) if is_dataclass(value) else value
    return out


def _with_defaults(theirs: dict, ours: dict, defaults: dict) -> dict:
    """``theirs`` with each key that ``ours`` has and it lacks taken from ``defaults``, nested."""
    out = dict(theirs)
    for name, value in ours.items():
        default = defaults.get(name, MISSING)
        if name not in out:
            if default is not MISSING and not isinstance(default, dict):
                out[name] = default
        elif isinstance(value, dict) and isinstance(out[name], dict) and isinstance(default, dict):
            out[name] = _with_defaults(out[name], value, default)
    return out


def _input_keys(ref: ArtifactRef) -> dict[str, str | None]:
    return {name: (i or {}).get("key") for name, i in (ref.manifest.get("inputs") or {}).items()}


def find_record(
    planned, records: Sequence[ArtifactRef], matched: dict[str, str]
) -> ArtifactRef | None:
    """A planned node's result among ``records`` (a store's artifacts or bundles' records),
    the first of: the one with its key; the newest of the same node with the same resolved
    params (built by other code: its key differs by the code and versions alone); the newest
    of the same stage and params, under another node name, whose inputs are the records found
    for the node's inputs (a stage command's run, node ``fit-model``, standing for the graph's
    model node). Params may also differ in those the host chose (``PlannedNode.chosen``:
    ``precision: auto`` read on a CPU that chooses otherwise), after the plan's own.

    Args:
        planned: a ``PlannedNode`` whose inputs name upstream nodes (``Pipeline.plan``).
        matched: upstream node -> the key of the record found for it (filled upstream first).
    """
    exact = next((r for r in records if r.key == planned.key), None)
    if exact is not None:
        return exact
    params = planned.material["params"]
    defaults = field_defaults(planned.stage.params_type)
    stage = [r for r in records if r.stage == planned.stage.name]
    alternatives = ((), tuple(getattr(planned, "chosen", {})))
    for chosen in alternatives:
        same = [
            r
            for r in stage
            if r.manifest.get("node") == planned.node and params_match(r, params, chosen, defaults)
        ]
        if same:
            return max(same, key=_finished)
    wanted = {name: matched.get(node) for name, node in planned.inputs.items()}
    if None in wanted.values():  # an input without a record: no result of this node can be told
        return None
    for chosen in alternatives:
        same = [
            r
            for r in stage
            if params_match(r, params, chosen, defaults) and _input_keys(r) == wanted
        ]
        if same:
            return max(same, key=_finished)
    return None


def built_nodes(
    plan: Sequence, states: Sequence, artifacts: Sequence[ArtifactRef]
) -> tuple[list[ArtifactRef], int]:
    """The artifacts of a plan's nodes (``find_record``: the node's key, else the same
    computation by other code). Returns: (those artifacts, how many nodes have none).

    Args:
        plan, states: a target's ``PlannedNode`` list and its ``Pipeline.status``.
        artifacts: every artifact of the store.
    """
    found, unbuilt, matched = [], 0, {}
    for planned, _state in zip(plan, states, strict=True):
        ref = find_record(planned, artifacts, matched)
        if ref is None:
            unbuilt += 1
        else:
            matched[planned.node] = ref.key
            found.append(ref)
    return found, unbuilt


def commits(refs: Iterable[ArtifactRef]) -> list[dict]:
    """The commits the artifacts were built at, oldest first: commit, CPU models, how many
    artifacts and the dates (first, last) they finished."""
    by_commit: dict[str | None, list[ArtifactRef]] = {}
    for ref in refs:
        by_commit.setdefault((ref.manifest.get("provenance") or {}).get("commit"), []).append(ref)
    rows = []
    for commit, group in by_commit.items():
        finished = sorted(_finished(r) for r in group)
        cpus = sorted({(r.manifest.get("provenance") or {}).get("cpu") or "?" for r in group})
        rows.append(
            {
                "commit": commit,
                "cpus": cpus,
                "artifacts": len(group),
                "first": _iso(finished[0]),
                "last": _iso(finished[-1]),
            }
        )
    return sorted(rows, key=lambda r: r["first"] or "")


def _finished(ref: ArtifactRef) -> float:
    return (ref.manifest.get("timing") or {}).get("finished") or 0.0


def _iso(stamp: float | None) -> str | None:
    if not stamp:
        return None
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(stamp))
