"""Every reuse checks an artifact against its manifest (cheaply, through the digest cache);
verify re-hashes everything; repair quarantines corrupt artifacts and rebuilds them."""

from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

import pytest

from domain_pipe.store import integrity
from domain_pipe.store.errors import CorruptArtifact, RunError
from domain_pipe.store.pipeline import Pipeline, PipelineError, Project, load_pipeline
from domain_pipe.store.store import MANIFEST, SPECIAL, PublishRefused, StageResult, Store

HINT = "run `tool verify --repair`"


def writer(name: str = "out.txt", data: bytes = b"hello", calls: list | None = None):
    def build(out: Path, scratch: Path) -> StageResult:
        if calls is not None:
            calls.append(out)
        (out / name).write_bytes(data)
        return StageResult({"out": name})

    return build


def flip_byte(path: Path, keep_mtime: bool = False) -> None:
    """Invert one byte in the middle (same size); optionally restore the old atime/mtime."""
    st = path.stat()
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    if keep_mtime:
        os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))


@pytest.fixture
def store(tmp_path) -> Store:
    return Store(tmp_path / "S", verify_hint=HINT)


@pytest.fixture
def later(monkeypatch):
    """Make every file look old enough to be trusted to the digest cache (see RACY_NS)."""
    real = integrity._now_ns
    monkeypatch.setattr(integrity, "_now_ns", lambda: real() + 10 * integrity.RACY_NS)


@pytest.fixture
def hashes(monkeypatch) -> list[Path]:
    """Every file the integrity checks hash, in order."""
    seen: list[Path] = []
    real = integrity.file_sha256

    def counting(path: Path, *args) -> str:
        seen.append(path)
        return real(path, *args)

    monkeypatch.setattr(integrity, "file_sha256", counting)
    return seen


# --------------------------------------------------------------------------- reuse


def test_cache_hit_of_a_corrupt_artifact_is_refused(store: Store) -> None:
    calls: list = []
    ref, _ = store.build("st", "k1", {}, writer(calls=calls), {})
    flip_byte(ref.path / "out.txt")
    with pytest.raises(CorruptArtifact) as err:
        store.build("st", "k1", {}, writer(calls=calls), {})
    assert str(err.value) == f"st/k1 is corrupt (out.txt: sha256 differs); {HINT}"
    assert isinstance(err.value, RunError) and err.value.exit_code == 1
    assert len(calls) == 1  # no rebuild either


def test_cache_hit_after_waiting_for_the_lock_is_checked_too(store, monkeypatch) -> None:
    ref, _ = store.build("st", "k1", {}, writer(), {})
    flip_byte(ref.path / "out.txt")
    real_get, gets = Store.get, []

    def missing_at_first(self, stage, key):  # as if another process published meanwhile
        gets.append(key)
        return None if len(gets) == 1 else real_get(self, stage, key)

    monkeypatch.setattr(Store, "get", missing_at_first)
    with pytest.raises(CorruptArtifact, match="^st/k1 is corrupt"):
        store.build("st", "k1", {}, writer(), {})
    assert gets == ["k1", "k1"]


@pytest.mark.parametrize(
    "damage, problem",
    [
        (
            lambda d: (d / "out.txt").write_bytes(b"hell"),
            "out.txt: size differs (4 bytes, manifest says 5)",
        ),
        (lambda d: (d / "out.txt").unlink(), "out.txt: missing"),
        (lambda d: (d / "zz.txt").write_text("new"), "zz.txt: not in the manifest"),
    ],
)
def test_every_kind_of_damage_is_caught_on_reuse(store, damage, problem, hashes) -> None:
    ref, _ = store.build("st", "k1", {}, writer(), {})
    damage(ref.path)
    hashes.clear()
    with pytest.raises(CorruptArtifact, match="^" + re.escape(f"st/k1 is corrupt ({problem});")):
        store.build("st", "k1", {}, writer(), {})
    damaged = problem.split(":")[0]
    assert damaged not in [p.name for p in hashes]  # a size / presence problem needs no hash


def test_corrupt_input_through_the_runner_names_the_artifact_and_the_hint(mini, tmp_path) -> None:
    p = pipeline(mini, tmp_path / "S")
    plan = p.plan("t", "dev")
    na = p.run(plan, "dev")[0].ref
    flip_byte(na.file("a"))
    assert mini.take_calls() == ["a", "b"]
    other = p.plan("t", "dev", {"nb": {"k": "5"}})  # needs na as an input
    with pytest.raises(CorruptArtifact) as err:
        p.run(other, "dev")
    assert str(err.value) == f"a/{na.key} is corrupt (a.json: sha256 differs); {HINT}"
    assert mini.take_calls() == []


def test_input_changed_during_the_build_is_refused(store: Store) -> None:
    up, _ = store.build("up", "u1", {}, writer("data.bin", b"0123456789"), {})

    def tamper(out: Path, scratch: Path) -> StageResult:
        flip_byte(up.path / "data.bin")
        (out / "y.txt").write_text("y")
        return StageResult({"y": "y.txt"})

    with pytest.raises(PublishRefused) as err:
        store.build("down", "d1", {}, tamper, {"x": up})
    assert str(err.value) == (
        "input 'x' (up/u1) changed while down ran (data.bin: sha256 differs); nothing published"
    )
    assert store.get("down", "d1") is None


# --------------------------------------------------------------------------- digest cache


def test_second_check_of_an_unchanged_file_does_not_rehash(store, later, hashes) -> None:
    big = os.urandom(3 << 20)  # 3 MiB
    ref, _ = store.build("st", "k1", {}, writer("big.bin", big), {})
    cache = json.loads(store.digest_path("st", "k1").read_text())  # seeded at publish
    st = (ref.path / "big.bin").stat()
    size, mtime_ns, ctime_ns, inode, sha = cache["big.bin"]
    assert [size, mtime_ns, ctime_ns, inode] == [
        st.st_size,
        st.st_mtime_ns,
        st.st_ctime_ns,
        st.st_ino,
    ]
    assert sha == ref.manifest["files"]["big.bin"]["sha256"]
    hashes.clear()
    for i in range(3):
        assert store.build("st", "k1", {}, writer(), {})[1]  # cache hits...
        store.build("down", f"d{i}", {}, writer(), {"x": ref})  # ...and input checks
    assert [p.name for p in hashes] == ["out.txt"] * 3  # only the new artifacts' own files
    assert store.verify() == []  # verify hashes everything regardless
    assert [p.name for p in hashes].count("big.bin") == 1


def test_young_files_are_rehashed_until_old_enough(store, hashes) -> None:
    ref, _ = store.build("st", "k1", {}, writer(), {})
    hashes.clear()
    store.build("st", "k1", {}, writer(), {})
    store.build("st", "k1", {}, writer(), {})
    assert len(hashes) == 2  # a file this young could change within one timestamp tick
    assert not store.digest_path("st", "k1").exists()


def test_write_that_restores_the_mtime_is_caught_by_the_ctime(store, later) -> None:
    ref, _ = store.build("st", "k1", {}, writer(data=b"0123456789" * 100), {})
    time.sleep(0.05)  # past one coarse timestamp tick, so the next write gets a new ctime
    assert store.build("st", "k1", {}, writer(), {})[1]
    size, mtime_ns, ctime_ns, inode, _ = json.loads(store.digest_path("st", "k1").read_text())[
        "out.txt"
    ]
    flip_byte(ref.path / "out.txt", keep_mtime=True)
    st = (ref.path / "out.txt").stat()
    assert (st.st_size, st.st_mtime_ns, st.st_ino) == (size, mtime_ns, inode)  # all look equal
    assert st.st_ctime_ns != ctime_ns  # ...but the ctime
    with pytest.raises(CorruptArtifact, match="out.txt: sha256 differs"):
        store.build("st", "k1", {}, writer(), {})


def test_malformed_digest_cache_is_ignored(store, later, hashes) -> None:
    store.build("st", "k1", {}, writer(), {})
    store.digest_path("st", "k1").parent.mkdir(parents=True, exist_ok=True)
    store.digest_path("st", "k1").write_text("{not json")
    hashes.clear()
    assert store.build("st", "k1", {}, writer(), {})[1]
    assert len(hashes) == 1  # re-hashed, then the cache rewritten
    assert "out.txt" in json.loads(store.digest_path("st", "k1").read_text())


def test_verify_rehashes_what_the_cache_cannot_see(store, later) -> None:
    """A change below the file system (bit rot) leaves the stamp equal: only a full verify
    finds it. Simulated by recording the damaged file's stamp with the manifest's digest."""
    ref, _ = store.build("st", "k1", {}, writer(data=b"abcdefgh"), {})
    store.build("st", "k2", {}, writer(data=b"intact"), {})
    flip_byte(ref.path / "out.txt")
    st = (ref.path / "out.txt").stat()
    good = ref.manifest["files"]["out.txt"]["sha256"]
    store.digest_path("st", "k1").write_text(json.dumps({"out.txt": [*integrity.stamp(st), good]}))
    assert store.build("st", "k1", {}, writer(), {})[1]  # the cheap check trusts the stamp
    assert store.verify(full=False) == []
    assert store.verify() == ["st/k1: out.txt is corrupt (sha256 differs)"]
    [(bad, problems)] = store.corrupt()
    assert (bad.key, problems) == ("k1", ["out.txt: sha256 differs"])


def test_special_dirs_are_not_stages() -> None:
    assert {".digests", ".corrupt"} <= set(SPECIAL)


# --------------------------------------------------------------------------- repair


def pipeline(mini, root: Path) -> Pipeline:
    mini.pkg.purge()
    project = Project(package=mini.pkg.name, verify_hint=HINT)
    return Pipeline(load_pipeline(mini.yaml), project.open_store(root), project)


def files_of(path: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(path.iterdir()) if p.name != MANIFEST}


def test_quarantine_moves_the_artifact_out_of_place(store: Store) -> None:
    ref, _ = store.build("st", "k1", {}, writer(), {})
    t0 = int(time.time())
    dest = store.quarantine(ref)
    assert dest.parent == store.root / ".corrupt" and not ref.path.exists()
    assert dest.name.startswith("st-k1-") and int(dest.name.split("-")[2]) >= t0
    assert (dest / "out.txt").read_bytes() == b"hello" and (dest / MANIFEST).exists()
    assert store.get("st", "k1") is None and list(store.artifacts()) == []
    assert store.events()[-1]["event"] == "quarantine" and store.events()[-1]["path"] == str(dest)
    again, _ = store.build("st", "k1", {}, writer(), {})
    assert store.quarantine(again) != dest  # twice in one second: a distinct name


def test_replan_gives_every_artifact_its_own_key(mini, tmp_path) -> None:
    p = pipeline(mini, tmp_path / "S")
    for profile, overrides in (("dev", None), ("big", {"nb": {"k": "4"}})):
        plan = p.plan("t", profile, overrides)
        for planned, outcome in zip(plan, p.run(plan, profile)):
            again = p.planner.replan(outcome.ref.manifest)
            assert (again.node, again.key, again.params) == (
                planned.node,
                planned.key,
                planned.params,
            )
            assert again.material == planned.material
            assert again.inputs == {
                n: outcome.ref.manifest["inputs"][n]["key"] for n in planned.inputs
            }


def test_repair_rebuilds_byte_identical_under_the_same_key(mini, tmp_path) -> None:
    p = pipeline(mini, tmp_path / "S")
    plan = p.plan("t", "dev")
    na, nb = (o.ref for o in p.run(plan, "dev"))
    original = files_of(na.path)
    mini.take_calls()
    flip_byte(na.file("a"))
    with pytest.raises(CorruptArtifact):  # a reuse before repair refuses it
        p.run(plan, "dev")
    assert p.repair() and mini.take_calls() == ["a"]
    assert files_of(p.store.get("a", na.key).path) == original
    [moved] = (p.store.root / ".corrupt").iterdir()
    assert moved.name.startswith(f"a-{na.key}-") and files_of(moved) != original
    assert p.store.verify() == []
    assert [o.cached for o in p.run(plan, "dev")] == [True, True] and mini.take_calls() == []
    assert p.repair() == []  # nothing left to repair


def test_repair_rebuilds_upstream_first(mini, tmp_path) -> None:
    p = pipeline(mini, tmp_path / "S")
    na, nb = (o.ref for o in p.run(p.plan("t", "dev"), "dev"))
    before = {"a": files_of(na.path), "b": files_of(nb.path)}
    mini.take_calls()
    flip_byte(nb.file("b"))
    flip_byte(na.file("a"))
    outcomes = p.repair()
    assert [(o.node, o.ref.key, o.cached) for o in outcomes] == [
        ("na", na.key, False),
        ("nb", nb.key, False),
    ]
    assert mini.take_calls() == ["a", "b"]  # b read the repaired a
    assert {s: files_of(o.ref.path) for s, o in zip("ab", outcomes)} == before
    assert sorted(e["key"] for e in p.store.events() if e["event"] == "quarantine") == sorted(
        [na.key, nb.key]
    )


def test_repair_refuses_when_the_code_changed(mini, tmp_path) -> None:
    p = pipeline(mini, tmp_path / "S")
    na = p.run(p.plan("t", "dev"), "dev")[0].ref
    flip_byte(na.file("a"))
    mini.pkg.edit("helper.py", "x * 2", "x * 5")
    p = pipeline(mini, tmp_path / "S")
    with pytest.raises(PipelineError) as err:
        p.repair()
    assert str(err.value) == (
        f"cannot rebuild a/{na.key} to the same key: the code or package versions changed "
        f"since it was built (code.{mini.module('helper')}: code changed); rebuild it with repro"
    )
    assert na.path.is_dir() and not (p.store.root / ".corrupt").exists()  # nothing moved


def test_repair_refuses_a_missing_input(mini, tmp_path) -> None:
    p = pipeline(mini, tmp_path / "S")
    na, nb = (o.ref for o in p.run(p.plan("t", "dev"), "dev"))
    flip_byte(nb.file("b"))
    p.store.remove(na)
    with pytest.raises(
        PipelineError,
        match=rf"cannot rebuild b/{nb.key}: its input 'a' \(a/{na.key}\) is not in the store",
    ):
        p.repair()
    assert nb.path.is_dir() and not (p.store.root / ".corrupt").exists()
