"""The store knows no project: package, versions, git checkout and messages come from Project."""

from __future__ import annotations

import subprocess
import sys

import pytest

from domain_pipe.store.errors import CorruptArtifact
from domain_pipe.store.pipeline import Pipeline, Project, load_pipeline, open_pipeline
from domain_pipe.store.store import StageResult, Store, env_hang_hook


def test_neutral_project_keys_no_versions_and_records_no_git(mini, tmp_path) -> None:
    p = Pipeline(load_pipeline(mini.yaml), Store(tmp_path / "S"))
    plan = p.plan("t", "dev")
    assert plan[0].material["versions"] == {}
    # package None: the stage module's own top-level package is fingerprinted
    assert sorted(plan[0].material["code"]) == [mini.module("helper"), mini.module("stage_a")]
    out = p.run(plan, "dev")[0]
    prov = out.ref.manifest["provenance"]
    assert prov["commit"] is None and prov["dirty"] is None and prov["packages"] == {}


def test_project_values_enter_keys_and_manifests(mini, tmp_path) -> None:
    project = Project(
        package=mini.pkg.name,
        exclude=(mini.module("helper"),),
        keyed_packages=("pytest", "surely-absent-xyz"),
        recorded_packages=("pytest",),
        repo_root=tmp_path,
    )
    p = Pipeline(load_pipeline(mini.yaml), Store(tmp_path / "S"), project)
    plan = p.plan("t", "dev")
    assert plan[0].material["versions"] == {
        "pytest": pytest.__version__.split(".")[0],
        "surely-absent-xyz": "absent",
    }
    assert list(plan[0].material["code"]) == [mini.module("stage_a")]  # helper excluded
    neutral = Pipeline(
        load_pipeline(mini.yaml), Store(tmp_path / "S"), Project(package=mini.pkg.name)
    )
    assert neutral.plan("t", "dev")[0].key != plan[0].key
    prov = p.run(plan, "dev")[0].ref.manifest["provenance"]
    assert prov["packages"] == {"pytest": pytest.__version__}
    assert prov["stages_file"] == str(mini.yaml)


def test_verify_hint_and_open_store(tmp_path) -> None:
    def writer(out, scratch):
        (out / "f.txt").write_text("data")
        return StageResult({"f": "f.txt"})

    project = Project(verify_hint="run `tool check`")
    store = project.open_store(tmp_path / "S")
    assert store.root == (tmp_path / "S").absolute() and store.verify_hint == "run `tool check`"
    up, _ = store.build("up", "u1", {}, writer, {})
    (up.path / "f.txt").write_text("DATA")
    with pytest.raises(
        CorruptArtifact, match=r"up/u1 is corrupt \(f.txt: sha256 differs\); run `tool check`$"
    ):
        store.build("down", "d1", {}, writer, {"x": up})
    with pytest.raises(CorruptArtifact, match="; verify the store$"):
        Store(tmp_path / "S").build("down", "d1", {}, writer, {"x": up})


def test_open_pipeline_binds_spec_store_and_project(mini, tmp_path) -> None:
    project = Project(package=mini.pkg.name, hang_env="X_HANG")
    p = open_pipeline(mini.yaml, tmp_path / "S", project)
    assert p.project is project and p.spec.path == mini.yaml and p.store.hang is not None
    assert open_pipeline(mini.yaml, tmp_path / "S").store.hang is None


HANG_CHILD = """
import sys
from domain_pipe.store.store import env_hang_hook
hook = env_hang_hook("X_TEST_HANG", "mytool")
hook("elsewhere")
print("passed elsewhere", flush=True)
hook(sys.argv[1])
print("not reached", flush=True)
"""


def test_env_hang_hook_blocks_only_at_the_named_point(tmp_path) -> None:
    env = {"X_TEST_HANG": "here", "PATH": "/usr/bin:/bin"}
    proc = subprocess.Popen(
        [sys.executable, "-c", HANG_CHILD, "here"],
        env=env,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout.readline() == "passed elsewhere\n"
    assert proc.stderr.readline() == "mytool: test hang at here\n"
    proc.kill()
    proc.wait(10)
    done = subprocess.run(
        [sys.executable, "-c", HANG_CHILD, "there"],
        env=env,
        text=True,
        capture_output=True,
        timeout=60,
        check=False,
    )
    assert done.stdout.splitlines() == ["passed elsewhere", "not reached"]
    env_hang_hook("X_TEST_HANG", "mytool")("anything")  # unset here: returns at once


def test_manifests_record_the_commit_of_the_runners_first_build(mini, tmp_path) -> None:
    """A commit made while a build runs does not enter the manifests of the nodes built after
    it by the same runner: their code is the one the process loaded."""

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(repo), *args], check=True, capture_output=True, text=True
        ).stdout.strip()

    repo = tmp_path / "repo"
    repo.mkdir()
    git("init", "-q")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "--allow-empty", "-m", "a")
    first = git("rev-parse", "HEAD")
    project = Project(package=mini.pkg.name, repo_root=repo)
    p = Pipeline(load_pipeline(mini.yaml), Store(tmp_path / "S"), project)
    plan = p.plan("t", "dev")
    assert len(plan) >= 2
    built = []

    def on_done(outcome) -> None:  # after the first node: a commit lands
        built.append(outcome.ref)
        if len(built) == 1:
            git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "--allow-empty",
                "-m", "b")  # fmt: skip

    from domain_pipe.store.run import Hooks

    p.run(plan, "dev", hooks=Hooks(on_done=on_done))
    assert git("rev-parse", "HEAD") != first
    assert [r.manifest["provenance"]["commit"] for r in built] == [first] * len(built)
