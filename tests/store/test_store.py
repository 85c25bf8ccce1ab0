"""The artifact store (docs/design.md §3): atomic publish, scratch/resume, input checks,
manifests, verify."""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import threading
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from domain_pipe.core.project import PROJECT
from domain_pipe.store.errors import CorruptArtifact
from domain_pipe.store.hashing import file_sha256
from domain_pipe.store.pipeline import Pipeline, load_pipeline
from domain_pipe.store.store import MANIFEST, PublishRefused, StageResult, Store

DEAD_PID = 4_194_305  # above the largest possible pid_max (2**22): never a live process
WAIT = 30.0


def writer(name: str = "out.txt", text: str = "hello", calls: list | None = None):
    def build(out: Path, scratch: Path) -> StageResult:
        if calls is not None:
            calls.append((out, scratch))
        (out / name).write_text(text)
        return StageResult({"out": name}, metrics={"chars": len(text)}, extra={"note": "x"})

    return build


def leftovers(store: Store) -> list[Path]:
    tmp = store.root / ".tmp"
    return sorted(tmp.iterdir()) if tmp.is_dir() else []


def flip_byte(path: Path, offset: int | None = None) -> None:
    data = bytearray(path.read_bytes())
    i = len(data) // 2 if offset is None else offset
    data[i] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.fixture
def store(tmp_path) -> Store:
    return Store(tmp_path / "S")


# --------------------------------------------------------------------------- publish


def test_publish_then_reuse(store: Store) -> None:
    calls: list = []
    ref, cached = store.build("st", "k1", {"params": {"a": 1}}, writer(calls=calls), {})
    assert not cached and ref.path == store.root / "st" / "k1"
    assert (ref.path / "out.txt").read_text() == "hello"
    manifest = json.loads((ref.path / MANIFEST).read_text())
    assert manifest == ref.manifest
    assert manifest["stage"] == "st" and manifest["key"] == "k1" and manifest["note"] == "x"
    assert manifest["params"] == {"a": 1} and manifest["outputs"] == {"out": "out.txt"}
    assert manifest["files"] == {
        "out.txt": {"sha256": file_sha256(ref.path / "out.txt"), "bytes": 5}
    }
    assert manifest["timing"]["wall_s"] >= 0
    assert manifest["timing"]["finished"] >= manifest["timing"]["started"]
    assert ref.file("out") == ref.path / "out.txt"
    ref2, cached2 = store.build("st", "k1", {}, writer(calls=calls), {})
    assert cached2 and ref2.path == ref.path and len(calls) == 1  # the builder ran once
    assert [e["event"] for e in store.events()] == ["start", "publish"]
    assert leftovers(store) == [] and not store.scratch_dir("st", "k1").exists()


def test_builder_that_raises_leaves_no_final_and_no_temp_dir(store: Store) -> None:
    def broken(out: Path, scratch: Path) -> StageResult:
        (out / "half.bin").write_bytes(b"partial")
        raise RuntimeError("crash")

    with pytest.raises(RuntimeError, match="crash"):
        store.build("st", "k1", {}, broken, {})
    assert not store.artifact_dir("st", "k1").exists()
    assert leftovers(store) == []
    assert store.get("st", "k1") is None and list(store.artifacts()) == []
    assert [e["event"] for e in store.events()] == ["start"]  # the attempt is attributable


def test_scratch_survives_a_failure_and_is_handed_back(store: Store) -> None:
    scratches: list[Path] = []

    def first_try(out: Path, scratch: Path) -> StageResult:
        scratches.append(scratch)
        (scratch / "ckpt.json").write_text(json.dumps({"step": 500}))
        raise KeyboardInterrupt  # any abort, even a BaseException

    def second_try(out: Path, scratch: Path) -> StageResult:
        scratches.append(scratch)
        step = json.loads((scratch / "ckpt.json").read_text())["step"]
        (out / "result.json").write_text(json.dumps({"resumed_from": step}))
        return StageResult({"result": "result.json"}, metrics={"resumed_from": step})

    with pytest.raises(KeyboardInterrupt):
        store.build("train", "k1", {}, first_try, {})
    assert (store.scratch_dir("train", "k1") / "ckpt.json").exists()
    ref, cached = store.build("train", "k1", {}, second_try, {})
    assert not cached and ref.manifest["metrics"] == {"resumed_from": 500}
    assert scratches[0] == scratches[1] == store.scratch_dir("train", "k1")
    assert not store.scratch_dir("train", "k1").exists()  # removed once published
    assert "ckpt.json" not in ref.manifest["files"]  # scratch is never part of the artifact


def test_declared_outputs_not_written_are_refused(store: Store) -> None:
    def liar(out: Path, scratch: Path) -> StageResult:
        (out / "a.txt").write_text("a")
        return StageResult({"a": "a.txt", "b": "b.txt"})

    with pytest.raises(PublishRefused, match="b"):
        store.build("st", "k1", {}, liar, {})
    assert not store.artifact_dir("st", "k1").exists() and leftovers(store) == []


def test_orphan_temp_dir_of_a_dead_process_is_removed_by_the_rebuild(store: Store) -> None:
    host = socket.gethostname()
    orphan = store.root / ".tmp" / f"st-k1@{host}@{DEAD_PID}@0"
    other_key = store.root / ".tmp" / f"st-k2@{host}@{DEAD_PID}@0"
    live = store.root / ".tmp" / f"st-k3@{host}@{os.getpid()}@0"
    other_host = store.root / ".tmp" / f"st-k1@not-{host}@{DEAD_PID}@0"
    for d in (orphan, other_key, live, other_host):
        d.mkdir(parents=True)
        (d / "junk").write_text("j")
    # the live process's dir is not stray; another host's pids are never judged here
    assert store.stray_paths() == [orphan, other_key]
    store.build("st", "k1", {}, writer(), {})
    assert not orphan.exists() and other_key.exists() and live.exists() and other_host.exists()


# --------------------------------------------------------------------------- inputs


def _upstream(store: Store):
    ref, _ = store.build("up", "u1", {}, writer("data.bin", "0123456789"), {})
    return ref


def test_input_modified_during_the_build_refuses_to_publish(store: Store) -> None:
    up = _upstream(store)

    def tamper(out: Path, scratch: Path) -> StageResult:
        (out / "y.txt").write_text("y")
        (up.path / "data.bin").write_text("0123456780")  # same size, other bytes
        return StageResult({"y": "y.txt"})

    with pytest.raises(PublishRefused, match="'x'"):
        store.build("down", "d1", {}, tamper, {"x": up})
    assert not store.artifact_dir("down", "d1").exists() and leftovers(store) == []


def test_corrupt_input_is_refused_before_the_build(store: Store) -> None:
    up = _upstream(store)
    flip_byte(up.path / "data.bin")
    calls: list = []
    with pytest.raises(
        CorruptArtifact, match=r"^up/u1 is corrupt \(data.bin: sha256 differs\); verify"
    ):
        store.build("down", "d1", {}, writer(calls=calls), {"x": up})
    assert calls == [] and not store.artifact_dir("down", "d1").exists()


def test_intact_inputs_are_accepted(store: Store) -> None:
    up = _upstream(store)
    ref, cached = store.build("down", "d1", {}, writer(), {"x": up})
    assert not cached and ref.path.is_dir()


# --------------------------------------------------------------------------- concurrency


def test_second_builder_of_a_key_waits_then_reuses(store: Store) -> None:
    started, release, waiting = threading.Event(), threading.Event(), threading.Event()
    holders: list[dict] = []
    results: dict = {}
    second_calls: list = []

    def slow(out: Path, scratch: Path) -> StageResult:
        started.set()
        assert release.wait(WAIT)
        (out / "o.txt").write_text("first")
        return StageResult({"o": "o.txt"})

    def on_wait(holder: dict) -> None:
        holders.append(holder)
        waiting.set()

    t1 = threading.Thread(target=lambda: results.update(a=store.build("st", "k", {}, slow, {})))
    t1.start()
    assert started.wait(WAIT)
    t2 = threading.Thread(
        target=lambda: results.update(
            b=store.build("st", "k", {}, writer(calls=second_calls), {}, on_wait=on_wait)
        )
    )
    t2.start()
    assert waiting.wait(WAIT)
    assert holders[0]["pid"] == os.getpid() and holders[0]["host"] == socket.gethostname()
    release.set()
    t1.join(WAIT)
    t2.join(WAIT)
    (ref_a, cached_a), (ref_b, cached_b) = results["a"], results["b"]
    assert (cached_a, cached_b) == (False, True) and ref_a.path == ref_b.path
    assert second_calls == [] and (ref_b.path / "o.txt").read_text() == "first"


# --------------------------------------------------------------------------- maintenance


def test_verify_reports_corrupt_missing_and_unlisted_files(store: Store) -> None:
    ref, _ = store.build("st", "k1", {}, writer("a.txt", "aaaa"), {})
    store.build("st", "k2", {}, writer("b.txt", "bbbb"), {})
    assert store.verify() == []
    flip_byte(ref.path / "a.txt", 0)
    assert store.verify() == ["st/k1: a.txt is corrupt (sha256 differs)"]
    (ref.path / "a.txt").unlink()
    (ref.path / "extra.txt").write_text("e")
    assert store.verify() == ["st/k1: a.txt is missing", "st/k1: extra.txt is not in the manifest"]


def test_nested_file_named_manifest_is_hashed_and_verified(store: Store) -> None:
    def nested(out: Path, scratch: Path) -> StageResult:
        (out / "export").mkdir()
        (out / "export" / MANIFEST).write_text('{"a": 1}')  # e.g. an exported dataset's own file
        return StageResult({"export": "export"})

    ref, _ = store.build("st", "k1", {}, nested, {})
    assert f"export/{MANIFEST}" in ref.manifest["files"]
    flip_byte(ref.path / "export" / MANIFEST, 0)
    assert store.verify() == [f"st/k1: export/{MANIFEST} is corrupt (sha256 differs)"]


def test_remove_and_index(store: Store) -> None:
    ref, _ = store.build("st", "k1", {}, writer(), {})
    store.remove(ref)
    assert not ref.path.exists() and store.get("st", "k1") is None and leftovers(store) == []
    with open(store.root / "index.jsonl", "a") as f:
        f.write('{"event": "torn')  # a crash mid-append
    assert [e["event"] for e in store.events()] == ["start", "publish", "remove"]


# --------------------------------------------------------------------------- real stages


@pytest.fixture(scope="module")
def toy_store(tmp_path_factory) -> tuple[Store, dict]:
    """The real toy data branch (toy-dataset -> toy-fig6a) and the toy model (2 epochs instead
    of its fit to early stopping, ~45 s: its files are what the tests read), built in-process."""
    repo = Path(__file__).resolve().parents[2]
    store = Store(tmp_path_factory.mktemp("toy") / "S")
    pipeline = Pipeline(load_pipeline(repo / "stages.yaml"), store, PROJECT)
    outcomes = pipeline.run(pipeline.plan("toy-fig6a", "cpu"), "cpu", device="cpu")
    short = {"toy-model": {"ensemble.max_epochs": 2}}
    outcomes += pipeline.run(pipeline.plan("toy-model", "cpu", short), "cpu", device="cpu")[1:]
    return store, {o.node: o for o in outcomes}


def test_manifest_records_full_provenance(toy_store) -> None:
    store, outcomes = toy_store
    data, fig = outcomes["toy-dataset"].ref, outcomes["toy-fig6a"].ref
    m = fig.manifest
    assert m["params"] == {"bins": 40, "dpi": 120} == m["material"]["params"]
    assert m["inputs"] == {"dataset": {"stage": "make-dataset-toy", "key": data.key}}
    assert m["material"]["inputs"] == {"dataset": data.key}
    code = m["material"]["code"]
    assert "domain_pipe.stages.plot_toy_data" in code and "domain_pipe.report.toy_figures" in code
    assert all(re.fullmatch(r"[0-9a-f]{20}", d) for d in code.values())
    assert set(m["material"]["versions"]) == {"torch", "mujoco", "gymnasium"}
    prov = m["provenance"]
    git = subprocess.run(
        ["git", "-C", str(Path(__file__).parent), "rev-parse", "HEAD"],
        capture_output=True,
        text=True,
    )
    assert prov["commit"] == (git.stdout.strip() if git.returncode == 0 else None)
    assert isinstance(prov["dirty"], bool) or prov["commit"] is None
    assert prov["host"] == socket.gethostname() and prov["device"] == "cpu"
    assert (
        prov["packages"]["numpy"] == np.__version__ and prov["packages"]["h5py"] == h5py.__version__
    )
    assert data.manifest["seed"] == 0 and data.manifest["profile"] == "cpu"
    assert m["timing"]["wall_s"] >= 0 and m["timing"]["started"] <= m["timing"]["finished"]
    for ref in (data, fig):
        assert ref.manifest["files"], ref.key
        for rel, entry in ref.manifest["files"].items():
            assert entry["sha256"] == file_sha256(ref.path / rel)
            assert entry["bytes"] == (ref.path / rel).stat().st_size


def test_artifacts_need_no_pickle(toy_store) -> None:
    store, outcomes = toy_store
    data = outcomes["toy-dataset"].ref
    with h5py.File(data.file("dataset"), "r") as f:
        assert f["observations"].shape == (1000, 1)
        assert f["observations"].dtype == np.float32 and f["terminals"].dtype == np.bool_
        datasets: list = []
        f.visititems(
            lambda name, obj: datasets.append(obj) if isinstance(obj, h5py.Dataset) else None
        )
        for d in datasets:  # numbers, bools or HDF5 strings: no opaque objects
            assert d.dtype.kind in "fbiu" or h5py.check_string_dtype(d.dtype) is not None, d.name
            d[()]
    fig = outcomes["toy-fig6a"].ref.file("figure")
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for ref in store.artifacts():
        json.loads((ref.path / MANIFEST).read_text())
        for path in ref.path.rglob("*"):
            assert path.suffix in {".json", ".jsonl", ".hdf5", ".png", ".pt", ".csv"}, path
            assert not path.read_bytes().startswith(b"\x80"), f"{path} looks like a pickle"
            if path.suffix == ".pt":  # tensors load without unpickling arbitrary objects
                torch.load(path, weights_only=True)
    for line in (store.root / "index.jsonl").read_text().splitlines():
        json.loads(line)  # the index is JSON lines too


def test_rerun_in_process_is_a_cache_hit(toy_store, tmp_path) -> None:
    store, outcomes = toy_store
    copy = Store(tmp_path / "copy")
    shutil.copytree(store.root, copy.root)
    repo = Path(__file__).resolve().parents[2]
    pipeline = Pipeline(load_pipeline(repo / "stages.yaml"), copy, PROJECT)
    again = pipeline.run(pipeline.plan("toy-fig6a", "cpu"), "cpu", device="cpu")
    assert [o.cached for o in again] == [True, True]
    assert [o.ref.key for o in again] == [
        outcomes["toy-dataset"].ref.key,
        outcomes["toy-fig6a"].ref.key,
    ]
    assert [e["event"] for e in copy.events()].count("publish") == 3  # nothing new published
