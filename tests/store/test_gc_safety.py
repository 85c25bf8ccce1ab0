"""User runs are recorded, and gc never loses a user's work: user runs, live or fresh scratch."""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

import pytest

from domain_pipe.store.gc import SCRATCH_GRACE_S, Garbage, find_garbage, remove_garbage
from domain_pipe.store.lock import KeyLock
from domain_pipe.store.pipeline import Pipeline, Project, load_pipeline
from domain_pipe.store.store import MANIFEST, ArtifactRef, StageResult, Store

DEAD_PID = 4_194_305  # above the largest possible pid_max (2**22): never a live process
HOUR = 3600.0


def writer(name: str = "out.txt", text: str = "hello"):
    def build(out: Path, scratch: Path) -> StageResult:
        (out / name).write_text(text)
        return StageResult({"out": name})

    return build


def interrupted(store: Store, stage: str, key: str, *, user: str | None) -> Path:
    """A build killed after writing a checkpoint: its scratch area stays."""

    def crash(out: Path, scratch: Path) -> StageResult:
        (scratch / "ckpt.bin").write_bytes(b"c" * 100)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        store.build(stage, key, {}, crash, {}, user=user)
    return store.scratch_dir(stage, key)


def age_tree(path: Path, seconds: float) -> None:
    """Set the mtime of ``path`` and of everything under it ``seconds`` into the past."""
    t = time.time() - seconds
    for p in sorted(path.rglob("*"), reverse=True) + [path]:
        os.utime(p, (t, t))


@pytest.fixture
def store(tmp_path) -> Store:
    return Store(tmp_path / "S")


# --------------------------------------------------------------------------- user runs


def test_build_records_start_with_the_user_flag_inside_the_lock(store: Store) -> None:
    seen: list = []

    def build(out: Path, scratch: Path) -> StageResult:
        seen.append((store.events()[-1], store.is_locked("k1")))
        (out / "o.txt").write_text("o")
        return StageResult({"o": "o.txt"})

    before = time.time()
    store.build("st", "k1", {}, build, {}, user="make-dataset")
    ((start, locked),) = seen
    assert locked  # recorded under the key's lock, right before the builder ran
    assert {k: start[k] for k in ("event", "stage", "key", "user", "command")} == {
        "event": "start",
        "stage": "st",
        "key": "k1",
        "user": True,
        "command": "make-dataset",
    }
    assert [e["event"] for e in store.events()] == ["start", "publish"]
    store.build("st", "k2", {}, writer(), {})  # not a user run
    runs = store.user_runs()
    assert list(runs) == ["k1"] and before <= runs["k1"] <= time.time()
    assert store.user_commands() == {"k1": "make-dataset"}


def test_interrupted_user_run_is_attributable(store: Store) -> None:
    scratch = interrupted(store, "train", "k1", user="train-policy")
    assert (scratch / "ckpt.bin").exists() and store.get("train", "k1") is None
    assert list(store.user_runs()) == ["k1"]
    interrupted(store, "train", "k2", user=None)
    assert list(store.user_runs()) == ["k1"]


def test_runner_records_user_in_run_events(mini, tmp_path) -> None:
    mini.pkg.purge()
    p = Pipeline(load_pipeline(mini.yaml), Store(tmp_path / "S"), Project(package=mini.pkg.name))
    plan = p.plan("t", "dev")
    p.run(plan, "dev")
    runs = [e for e in p.store.events() if e["event"] == "run"]
    assert [(e["node"], e["user"]) for e in runs] == [("na", False), ("nb", False)]
    assert p.store.user_runs() == {}
    t0 = time.time()
    p.run(plan, "dev", user="repro")  # cache hits, asked for by a user
    p.execute(plan[0], {}, "dev", user="sweep")  # the pass-through of execute
    runs = [e for e in p.store.events() if e["event"] == "run"][2:]
    assert [(e["node"], e["user"], e["cached"]) for e in runs] == [
        ("na", True, True),
        ("nb", True, True),
        ("na", True, True),
    ]
    user = p.store.user_runs()
    assert set(user) == {plan[0].key, plan[1].key} and min(user.values()) >= t0
    assert user[plan[0].key] == runs[-1]["time"]  # the latest user event
    assert p.store.user_commands() == {plan[0].key: "sweep", plan[1].key: "repro"}


# --------------------------------------------------------------------------- gc


def _mixed_store(store: Store) -> dict:
    """Reachable, user-run and plain unreachable artifacts; scratch areas of every kind."""
    made = {
        "reachable": store.build("st", "keep1", {}, writer(), {})[0],
        "user": store.build("st", "user1", {}, writer(text="mine"), {}, user="train-policy")[0],
        "junk": store.build("st", "junk1", {}, writer(text="junk!"), {})[0],
        "locked": interrupted(store, "train", "lock1", user=None),
        "fresh": interrupted(store, "train", "fresh1", user=None),
        "user_fresh": interrupted(store, "train", "ufresh1", user="train-policy"),
        "old": interrupted(store, "train", "old1", user=None),
        "user_old": interrupted(store, "train", "uold1", user="train-policy"),
        "reachable_old": interrupted(store, "train", "keep2", user=None),
        "nested_fresh": interrupted(store, "train", "nest1", user=None),
    }
    for name in ("locked", "old", "user_old", "reachable_old", "nested_fresh"):
        age_tree(made[name], 2 * HOUR)
    (made["nested_fresh"] / "ckpt.bin").touch()  # one file modified just now: the area is live
    stray = store.root / ".tmp" / f"st-x@{socket.gethostname()}@{DEAD_PID}@0"
    stray.mkdir(parents=True)
    (stray / "half").write_bytes(b"h" * 10)
    made["stray"] = stray
    return made


def _labels(garbage: Garbage) -> set[tuple[str, str]]:
    return {(item.kind, item.label) for item in garbage}


def test_gc_removes_only_what_nobody_needs(store: Store) -> None:
    m = _mixed_store(store)
    keep = {"keep1", "keep2"}
    with KeyLock(store.lock_path("lock1")):  # a live run of lock1
        garbage = find_garbage(store, keep)
        assert _labels(garbage) == {
            ("artifact", "st/junk1"),
            ("temp", str(m["stray"])),
            ("scratch", str(m["old"])),
        }
        junk, temp, old = garbage  # artifacts, then temp dirs, then scratch areas
        assert isinstance(junk.ref, ArtifactRef) and junk.ref.key == "junk1"
        assert (
            junk.path == m["junk"].path
            and junk.bytes == 5 + (junk.path / MANIFEST).stat().st_size
            and 0 <= junk.age_s < 60
        )
        assert temp.ref is None and temp.bytes == 10 and temp.path == m["stray"]
        assert old.ref is None and old.bytes == 100 and 2 * HOUR - 60 < old.age_s < 2 * HOUR + 60
        assert garbage.bytes == junk.bytes + 110
        remove_garbage(store, garbage)
    assert not m["junk"].path.exists() and not m["stray"].exists() and not m["old"].exists()
    for name in ("reachable", "user"):
        assert m[name].path.is_dir(), name
    for name in ("locked", "fresh", "user_fresh", "user_old", "reachable_old", "nested_fresh"):
        assert m[name].is_dir(), name
    assert [e["key"] for e in store.events() if e["event"] == "remove"] == ["junk1"]


def test_gc_include_runs_takes_old_user_runs_but_never_live_or_fresh_scratch(store) -> None:
    m = _mixed_store(store)
    keep = {"keep1", "keep2"}
    with KeyLock(store.lock_path("lock1")):
        # user events just happened: an age limit keeps them...
        recent = find_garbage(store, keep, include_runs=True, older_than_s=HOUR)
        assert ("artifact", "st/user1") not in _labels(recent)
        # ...until they are old enough
        later = find_garbage(
            store, keep, include_runs=True, older_than_s=HOUR, now=time.time() + 2 * HOUR
        )
        assert ("artifact", "st/user1") in _labels(later)
        garbage = find_garbage(store, keep, include_runs=True, older_than_s=0)
        assert _labels(garbage) == {
            ("artifact", "st/junk1"),
            ("artifact", "st/user1"),
            ("temp", str(m["stray"])),
            ("scratch", str(m["old"])),
            ("scratch", str(m["user_old"])),  # its files are old, and runs were included
        }
        assert _labels(find_garbage(store, keep, include_runs=True)) == _labels(garbage)
        remove_garbage(store, garbage)
    assert not m["user"].path.exists() and not m["user_old"].exists()
    for name in ("locked", "fresh", "user_fresh", "reachable_old", "nested_fresh"):
        assert m[name].is_dir(), name  # the lock and the hour rule hold even with include_runs


def _made_from(store: Store, key: str, *sources: str, user: str | None = None) -> None:
    """An artifact ``key`` whose manifest names ``sources`` (keys of stage st) as inputs."""
    inputs = {f"in_{s}": {"stage": "st", "key": s} for s in sources}
    store.build("st", key, {"inputs": inputs}, writer(), {}, user=user)


def test_gc_keeps_what_a_kept_artifact_was_made_from(store: Store) -> None:
    """The closure: a user's grid keeps the policy it read and that policy's data; a
    reachable table keeps its cells and theirs; with runs included and old, all of it goes."""
    _made_from(store, "data")
    _made_from(store, "policy", "data")
    _made_from(store, "grid", "policy", user="robustness")
    _made_from(store, "cell_data")
    _made_from(store, "cell", "cell_data")
    _made_from(store, "table", "cell")
    _made_from(store, "junk")
    assert _labels(find_garbage(store, {"table"})) == {("artifact", "st/junk")}
    everything_old = find_garbage(store, {"table"}, include_runs=True, older_than_s=0)
    assert _labels(everything_old) == {
        ("artifact", f"st/{key}") for key in ("junk", "grid", "policy", "data")
    }
    assert _labels(find_garbage(store, set())) == {
        ("artifact", f"st/{key}") for key in ("junk", "table", "cell", "cell_data")
    }


def test_scratch_locked_after_listing_is_not_removed(store: Store) -> None:
    old = interrupted(store, "train", "old1", user=None)
    age_tree(old, 2 * HOUR)
    garbage = find_garbage(store, set())
    assert _labels(garbage) == {("scratch", str(old))}
    with KeyLock(store.lock_path("old1")):  # a run resumed between listing and removal
        remove_garbage(store, garbage)
    assert old.is_dir()
    remove_garbage(store, garbage)
    assert not old.exists()


def test_scratch_grace_is_an_hour() -> None:
    assert SCRATCH_GRACE_S == 3600


def test_pipeline_garbage_keeps_user_runs_unless_asked(mini, tmp_path) -> None:
    mini.pkg.purge()
    p = Pipeline(load_pipeline(mini.yaml), Store(tmp_path / "S"), Project(package=mini.pkg.name))
    p.run(p.plan("t", "dev"), "dev")
    mine = p.run(p.plan("t", "dev", {"nb": {"k": "10"}}), "dev", user="train-policy")[-1]
    sweep = p.run(p.plan("t", "dev", {"nb": {"k": "11"}}), "dev")[-1]
    assert [i.label for i in p.garbage()] == [f"b/{sweep.ref.key}"]
    assert [i.label for i in p.garbage(include_runs=True)] == [
        f"b/{k}" for k in sorted([mine.ref.key, sweep.ref.key])
    ]
    assert [i.label for i in p.garbage(include_runs=True, older_than_s=HOUR)] == [
        f"b/{sweep.ref.key}"
    ]
