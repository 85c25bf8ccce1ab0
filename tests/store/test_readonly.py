"""A read-only store: reading (cache hits, listing, verify, gc listing) works and writes
nothing; building refuses before anything runs.

We run as root, so chmod does not stop writes: the store is a read-only bind mount.
"""

from __future__ import annotations

import hashlib
import itertools
from contextlib import ExitStack
from pathlib import Path

import pytest

from domain_pipe.store import integrity
from domain_pipe.store.errors import StoreReadOnly, UsageError
from domain_pipe.store.gc import find_garbage
from domain_pipe.store.pipeline import Pipeline, Project, load_pipeline
from domain_pipe.store.store import StageResult, Store


@pytest.fixture
def read_only(tmp_path, read_only_mount):
    """read_only(src) -> a read-only bind mount of ``src``; unmounted at teardown."""
    numbers = itertools.count()
    with ExitStack() as mounts:
        yield lambda src: mounts.enter_context(
            read_only_mount(src, tmp_path / f"ro{next(numbers)}")
        )


def snapshot(root: Path) -> dict[str, tuple]:
    """Every path under ``root`` with its mtime and (for files) content digest."""
    out = {}
    for p in sorted(root.rglob("*")):
        st = p.lstat()
        digest = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None
        out[p.relative_to(root).as_posix()] = (st.st_mtime_ns, digest)
    return out


def pipeline(mini, root: Path) -> Pipeline:
    mini.pkg.purge()
    project = Project(package=mini.pkg.name, verify_hint="run `tool verify --repair`")
    return Pipeline(load_pipeline(mini.yaml), project.open_store(root), project)


@pytest.fixture
def built(mini, tmp_path, monkeypatch) -> Path:
    """A store holding na -> nb (a user run), with old-looking files (so the digest cache
    would be written on a cache hit, were the store writable)."""
    root = tmp_path / "S"
    p = pipeline(mini, root)
    p.run(p.plan("t", "dev"), "dev", user="repro")
    mini.take_calls()
    real = integrity._now_ns
    monkeypatch.setattr(integrity, "_now_ns", lambda: real() + 10 * integrity.RACY_NS)
    return root


def test_reading_a_read_only_store_works_and_writes_nothing(mini, built, read_only) -> None:
    before = snapshot(built)
    ro = read_only(built)
    p = pipeline(mini, ro)
    assert not p.store.writable()
    plan = p.plan("t", "dev")
    outcomes = p.run(plan, "dev")  # a cache hit: no index line, no digest cache, no error
    assert [o.cached for o in outcomes] == [True, True] and mini.take_calls() == []
    assert [o.ref.path.parent.parent for o in outcomes] == [ro, ro]
    p.store.record("probe", key="x")  # skipped, not raised
    assert [e["event"] for e in p.store.events()].count("run") == 2  # only the first run's
    assert len(list(p.store.artifacts())) == 2
    assert p.store.get("a", plan[0].key) is not None
    assert p.store.verify() == [] and p.store.verify(full=False) == [] and p.store.corrupt() == []
    assert set(p.store.user_runs()) == {plan[0].key, plan[1].key}
    assert [i.label for i in p.garbage()] == []
    assert [i.label for i in find_garbage(p.store, set(), include_runs=True)] == [
        f"a/{plan[0].key}",
        f"b/{plan[1].key}",
    ]
    assert not p.store.is_locked(plan[0].key)
    assert [s.state for s in p.status(plan, "dev")] == ["cached", "cached"]
    assert snapshot(built) == before
    assert not (built / ".digests").exists()


def test_building_into_a_read_only_store_fails_before_anything_runs(mini, built, read_only) -> None:
    ro = read_only(built)
    p = pipeline(mini, ro)
    one = p.plan("t", "dev", {"nb": {"k": "10"}})
    with pytest.raises(StoreReadOnly) as err:
        p.run(one, "dev")
    assert str(err.value) == f"store is read-only: {ro} (1 stage(s) would be built: first nb)"
    assert isinstance(err.value, UsageError) and err.value.exit_code == 2
    two = p.plan("t", "dev", {"na": {"n": "4"}})
    with pytest.raises(StoreReadOnly, match=r"\(2 stage\(s\) would be built: first na\)$"):
        p.run(two, "dev")
    assert mini.take_calls() == []  # nothing ran, not even the upstream node

    def never(out: Path, scratch: Path) -> StageResult:
        raise AssertionError("the builder must not run")

    with pytest.raises(StoreReadOnly, match=r"^store is read-only: .* \(st/k1 would be built\)$"):
        p.store.build("st", "k1", {}, never, {})


def test_writable_of_missing_and_existing_roots(tmp_path, read_only) -> None:
    missing = Store(tmp_path / "new" / "S")
    assert missing.writable()  # it would be created under a writable directory
    assert not (tmp_path / "new").exists()
    (tmp_path / "src" / "sub").mkdir(parents=True)
    ro = read_only(tmp_path / "src")
    assert not Store(ro).writable()
    assert not Store(ro / "sub").writable()
    assert not Store(ro / "absent" / "S").writable()  # would be created on a read-only mount
    Store(ro / "absent").record("probe")  # skipped


def test_opening_and_reading_create_nothing(tmp_path) -> None:
    root = tmp_path / "S"
    store = Project().open_store(root)
    assert list(store.artifacts()) == [] and store.events() == [] and store.verify() == []
    assert store.get("st", "k") is None and store.user_runs() == {} and store.corrupt() == []
    assert not store.is_locked("k") and store.stray_paths() == []
    assert store.scratch_areas() == [] and list(find_garbage(store, set())) == []
    assert not root.exists()
    root.mkdir()
    assert not store.is_locked("k")  # probing a lock writes no lock file
    assert list(root.iterdir()) == []
