"""The ``domain-pipe`` commands end to end (docs/design.md §1.2, §3).

In process through ``main(argv)`` (``run_cli``): repro caching and selective reruns, status
--why, verify, gc, and the exit-code contract. As real console-script subprocesses (``dp``),
what crosses the process boundary: the process's exit statuses and its --json failure object,
concurrent runs of one key, kill -9 mid-publish and of a lock holder, Ctrl-C mid-build.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from domain_pipe.core.project import PROJECT
from domain_pipe.store.pipeline import Pipeline, load_pipeline
from domain_pipe.store.store import Store

CPU = ("--device", "cpu")  # skips importing torch for device detection: ~1 s less per call
HANG = {"DOMAIN_PIPE_TEST_HANG_AT": "before-publish"}
HANG_LINE = "domain-pipe: test hang at before-publish"


def stage_keys(store: Path, stage: str) -> list[str]:
    d = store / stage
    return sorted(p.name for p in d.iterdir()) if d.is_dir() else []


def tmp_dirs(store: Path) -> list[Path]:
    d = store / ".tmp"
    return sorted(d.iterdir()) if d.is_dir() else []


def ok(res, code: int = 0):
    """``res`` (a Result or a CompletedProcess) after checking its exit code."""
    assert res.returncode == code, (
        f"rc={res.returncode}\nstdout:\n{res.stdout}\nstderr:\n{res.stderr}"
    )
    return res


def status_lines(res) -> dict[str, str]:
    """{node: full line} of `status` output."""
    return {line.split()[1]: line for line in ok(res).stdout.splitlines() if line.strip()}


TOY = "toy-fig6a"  # the toy target's data branch: toy-dataset -> toy-fig6a (no model fit: fast)


def built_toy(tmp_path: Path, repo_root: Path) -> tuple[Store, dict]:
    """The real `toy` target built in-process (cheaper than a CLI call where the CLI isn't
    tested)."""
    from domain_pipe.core.project import PROJECT
    from domain_pipe.store.pipeline import Pipeline, load_pipeline

    store = Store(tmp_path / "S")
    p = Pipeline(load_pipeline(repo_root / "stages.yaml"), store, PROJECT)
    return store, {o.node: o.ref for o in p.run(p.plan(TOY, "cpu"), "cpu", device="cpu")}


# --------------------------------------------------------------------------- repro / status


def test_repro_caches_and_reruns_only_downstream_of_a_change(run_cli, tmp_path) -> None:
    s = str(tmp_path / "S")
    first = json.loads(ok(run_cli("repro", TOY, "--store", s, "--json")).stdout)  # default --device
    assert first["ran"] == 2 and [st["cached"] for st in first["stages"]] == [False, False]
    keys = {st["node"]: st["key"] for st in first["stages"]}
    assert list(keys) == ["toy-dataset", "toy-fig6a"]

    second = ok(run_cli("repro", TOY, "--store", s, *CPU))
    assert "nothing ran" in second.stdout
    assert "running" not in second.stderr and "built" not in second.stdout
    lines = second.stdout.splitlines()
    assert lines[0].split()[:3] == [
        "cached",
        "toy-dataset",
        f"make-dataset-toy/{keys['toy-dataset']}",
    ]
    assert lines[1].split()[:3] == ["cached", "toy-fig6a", f"plot-toy-data/{keys['toy-fig6a']}"]
    assert [e["event"] for e in Store(Path(s)).events()].count("publish") == 2

    st = status_lines(
        run_cli("status", TOY, "--why", "--store", s, "--set", "toy-dataset.transitions=500")
    )
    assert (
        st["toy-dataset"].startswith("stale")
        and "(params.transitions: 1000 -> 500)" in st["toy-dataset"]
    )
    assert st["toy-fig6a"].startswith("stale")
    assert f"inputs.dataset: '{keys['toy-dataset']}' -> '" in st["toy-fig6a"]
    assert st["toy-fig6a"].endswith("(upstream toy-dataset is stale))")

    third = json.loads(
        ok(
            run_cli(
                "repro", TOY, "--store", s, *CPU, "--json", "--set", "toy-dataset.transitions=500"
            )
        ).stdout
    )
    assert third["ran"] == 2 and [x["cached"] for x in third["stages"]] == [False, False]
    assert third["stages"][0]["metrics"]["transitions"] == 500

    st = status_lines(run_cli("status", TOY, "--why", "--store", s, "--set", "toy-fig6a.bins=20"))
    assert st["toy-dataset"].split()[0] == "cached" and keys["toy-dataset"] in st["toy-dataset"]
    assert st["toy-fig6a"].startswith("stale") and st["toy-fig6a"].endswith(
        "(params.bins: 40 -> 20)"
    )

    fourth = json.loads(
        ok(run_cli("repro", TOY, "--store", s, *CPU, "--json", "--set", "toy-fig6a.bins=20")).stdout
    )
    assert fourth["ran"] == 1
    by_node = {x["node"]: x for x in fourth["stages"]}
    assert by_node["toy-dataset"]["cached"] and by_node["toy-dataset"]["key"] == keys["toy-dataset"]
    assert not by_node["toy-fig6a"]["cached"] and by_node["toy-fig6a"]["key"] != keys["toy-fig6a"]
    assert (
        len(stage_keys(Path(s), "make-dataset-toy")) == 2
        and len(stage_keys(Path(s), "plot-toy-data")) == 3
    )


def test_comment_edit_is_cached_and_code_edit_is_stale_through_the_cli(
    run_cli, mini, tmp_path
) -> None:
    s, env = str(tmp_path / "S"), mini.env()

    def cli(*args: str):
        mini.pkg.purge()  # each call imports the stage package afresh, as a new process would
        return run_cli(*args, env=env)

    first = json.loads(ok(cli("repro", "na", "--store", s, *CPU, "--json")).stdout)
    assert first["ran"] == 1 and mini.take_calls() == ["a"]
    mini.pkg.edit(
        "stage_a.py", "    value = helper", "    # why: the helper scales\n    value = helper"
    )
    mini.pkg.edit("stage_a.py", '"""Stage a: n -> helper.scale(n)."""', '"""Reworded."""')
    again = json.loads(ok(cli("repro", "na", "--store", s, *CPU, "--json")).stdout)
    assert again["ran"] == 0 and again["stages"][0]["cached"] and mini.take_calls() == []
    mini.pkg.edit("stage_a.py", "helper.scale(ctx.params.n)", "helper.scale(ctx.params.n) + 100")
    st = status_lines(cli("status", "na", "--why", "--store", s))
    assert st["na"].startswith("stale") and st["na"].endswith(
        f"(code.{mini.module('stage_a')}: code changed)"
    )
    rerun = json.loads(ok(cli("repro", "na", "--store", s, *CPU, "--json")).stdout)
    assert (
        rerun["ran"] == 1
        and rerun["stages"][0]["metrics"]["value"] == 106
        and mini.take_calls() == ["a"]
    )


# --------------------------------------------------------------------------- concurrency and kills


def test_two_concurrent_runs_of_one_key_build_it_once(dp, tmp_path) -> None:
    s = tmp_path / "S"
    args = ("make-dataset", "toy", "--store", str(s), "--json", *CPU)
    procs = [dp.popen(*args), dp.popen(*args)]  # back to back
    results = [p.communicate(timeout=120) for p in procs]
    for p, (_out, err) in zip(procs, results):
        assert p.returncode == 0, err
    objs = [json.loads(out) for out, _ in results]
    assert objs[0]["key"] == objs[1]["key"] and objs[0]["path"] == objs[1]["path"]
    assert sorted(o["cached"] for o in objs) == [False, True]  # one built, the other reused it
    assert stage_keys(s, "make-dataset-toy") == [objs[0]["key"]]
    assert [e["event"] for e in Store(s).events()].count("publish") == 1
    assert tmp_dirs(s) == []


def test_kill_9_mid_publish_leaves_no_partial_artifact(dp, run_cli, tmp_path, read_until) -> None:
    s = tmp_path / "S"
    proc = dp.popen(
        "make-dataset", "toy", "--store", str(s), *CPU, env=HANG, stdout=subprocess.DEVNULL
    )
    read_until(proc, proc.stderr, HANG_LINE)
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait() == -signal.SIGKILL
    proc.stderr.close()
    assert stage_keys(s, "make-dataset-toy") == []  # nothing under a final path
    (orphan,) = tmp_dirs(s)  # the complete but unpublished work
    assert (orphan / "manifest.json").exists() and (orphan / "dataset.hdf5").exists()
    key = orphan.name.split("@")[0].split("-")[-1]
    assert orphan.name.startswith(f"make-dataset-toy-{key}@{socket.gethostname()}@{proc.pid}@")
    assert Store(s).lock_holder(key)["pid"] == proc.pid  # died holding the key's lock

    rerun = json.loads(ok(run_cli("make-dataset", "toy", "--store", str(s), *CPU, "--json")).stdout)
    assert rerun["key"] == key and rerun["cached"] is False
    assert (
        stage_keys(s, "make-dataset-toy") == [key] and Path(rerun["path"], "dataset.hdf5").exists()
    )
    assert tmp_dirs(s) == []  # the rerun cleaned the dead run's temp dir
    assert "0 problem(s)" in ok(run_cli("verify", "--store", str(s))).stdout


def test_waiter_takes_over_when_the_lock_holder_is_killed(dp, tmp_path, read_until) -> None:
    s = tmp_path / "S"
    args = ("make-dataset", "toy", "--store", str(s), *CPU)
    holder = dp.popen(*args, env=HANG, stdout=subprocess.DEVNULL)
    read_until(holder, holder.stderr, HANG_LINE)
    waiter = dp.popen(*args, "--json", env={"COLUMNS": "300"})
    try:
        line, _ = read_until(waiter, waiter.stderr, "waiting:")
        assert f"is being built by pid {holder.pid} on " in line
    finally:
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait()
        holder.stderr.close()
    out, err = waiter.communicate(timeout=120)
    assert waiter.returncode == 0, err
    result = json.loads(out)
    assert result["cached"] is False  # it built the key itself once the dead holder's lock went
    assert stage_keys(s, "make-dataset-toy") == [result["key"]]
    assert Store(s).verify() == []
    # the killed holder's temp dir is gone, or left for `gc` (when the waiter got the lock
    # before the test reaped the zombie, that pid still looked alive)
    assert set(tmp_dirs(s)) <= set(Store(s).stray_paths())


def test_ctrl_c_mid_build_exits_130_with_one_line_and_a_rerun_builds_it(
    dp, run_cli, tmp_path, read_until
) -> None:
    s = tmp_path / "S"
    # a terminal's Ctrl-C reaches a process whose SIGINT is the default; a suite run as a
    # background job (where POSIX shells ignore SIGINT) would otherwise pass that on
    proc = dp.popen(
        "make-dataset",
        "toy",
        "--store",
        str(s),
        *CPU,
        env=HANG,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    read_until(proc, proc.stderr, HANG_LINE)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert out == "" and "Traceback" not in err
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert errors == ["error: interrupted; rerun the same command to resume"], err
    assert stage_keys(s, "make-dataset-toy") == []  # nothing published
    assert not Store(s).is_locked(planned_key(run_cli, s))  # the lock went with the process

    rerun = json.loads(ok(run_cli("make-dataset", "toy", "--store", str(s), *CPU, "--json")).stdout)
    assert rerun["cached"] is False and stage_keys(s, "make-dataset-toy") == [rerun["key"]]
    assert tmp_dirs(s) == [] and Store(s).verify() == []


def planned_key(run_cli, store: Path) -> str:
    """The key ``make-dataset toy`` plans (a dry run, which builds nothing)."""
    res = ok(run_cli("make-dataset", "toy", "--store", str(store), *CPU, "--dry-run", "--json"))
    return json.loads(res.stdout)["stages"][-1]["key"]


# --------------------------------------------------------------------------- verify / gc


def test_verify_detects_a_flipped_byte(run_cli, tmp_path, repo_root) -> None:
    store, refs = built_toy(tmp_path, repo_root)
    clean = ok(run_cli("verify", "--store", str(store.root)))
    assert clean.stdout.strip().splitlines()[-1] == "2 artifact(s) checked, 0 problem(s)"
    target = refs["toy-dataset"].file("dataset")
    original = target.read_bytes()
    data = bytearray(original)
    data[len(data) // 2] ^= 0x01
    target.write_bytes(bytes(data))
    bad = ok(run_cli("verify", "--store", str(store.root)), code=1)
    problems = [line for line in bad.stdout.splitlines() if "problem" not in line]
    key = refs["toy-dataset"].key
    assert problems == [f"make-dataset-toy/{key}: dataset.hdf5: sha256 differs"]
    assert "1 problem(s)" in bad.stdout

    # the next command that would reuse it refuses it, and names the repair
    reuse = ok(run_cli("make-dataset", "toy", "--store", str(store.root), *CPU), code=1)
    assert reuse.stderr.strip().splitlines() == [
        f"error: make-dataset-toy/{key} is corrupt (dataset.hdf5: sha256 differs); "
        "run `domain-pipe verify --repair` to rebuild it"
    ]
    repaired = ok(run_cli("verify", "--repair", "--store", str(store.root), *CPU))
    assert f"repaired make-dataset-toy/{key} (rebuilt to the same key)" in repaired.stdout
    assert target.read_bytes() == original  # same key, same bytes
    assert ok(run_cli("verify", "--store", str(store.root))).stdout.strip().endswith("0 problem(s)")
    assert len(list((store.root / ".corrupt").iterdir())) == 1  # the damaged copy, set aside


def _age(path: Path, seconds: float) -> None:
    """Make a scratch area look last written ``seconds`` ago."""
    then = time.time() - seconds
    for p in [path, *path.rglob("*")]:
        os.utime(p, (then, then))


def test_gc_keeps_user_runs_and_live_scratch(run_cli, tmp_path, repo_root) -> None:
    store, refs = built_toy(tmp_path, repo_root)  # target builds (not user runs)
    s = str(store.root)
    run = json.loads(
        ok(
            run_cli("make-dataset", "toy", "--transitions", "300", "--store", s, *CPU, "--json")
        ).stdout
    )  # a command run: a user run, no target reaches it
    assert run["metrics"]["transitions"] == 300
    # an unreachable artifact that is no user run (built in-process, as a sweep would)
    p = Pipeline(load_pipeline(repo_root / "stages.yaml"), store, PROJECT)
    orphan = p.run([p.plan_stage("make-dataset-toy", "cpu", {"transitions": 200})], "cpu")[-1]
    stray = store.root / ".tmp" / f"make-dataset-toy-0123@{socket.gethostname()}@4194305@0"
    stray.mkdir(parents=True)  # a dead pid's temp dir
    old_scratch = store.root / ".scratch" / "make-dataset-toy" / "0123"
    (old_scratch / "ckpt").mkdir(parents=True)
    _age(old_scratch, 2 * 3600)  # idle for two hours, nobody's run: garbage
    fresh_scratch = store.root / ".scratch" / "make-dataset-toy" / "4567"
    fresh_scratch.mkdir(parents=True)  # written a minute ago: maybe a run between checkpoints
    reachable = [f"{r.stage}/{r.key}" for r in refs.values()]

    dry = ok(run_cli("gc", "--store", s))
    assert f"make-dataset-toy/{orphan.ref.key}" in dry.stdout
    assert str(stray) in dry.stdout and str(old_scratch) in dry.stdout
    assert run["key"] not in dry.stdout and str(fresh_scratch) not in dry.stdout
    assert not any(r in dry.stdout for r in reachable)
    assert " old" in dry.stdout and " B" in dry.stdout  # sizes and ages are listed
    assert orphan.ref.path.is_dir() and stray.is_dir()  # dry run by default: nothing removed

    ok(run_cli("gc", "--delete", "--store", s))
    assert not orphan.ref.path.exists() and not stray.exists() and not old_scratch.exists()
    assert Path(run["path"]).is_dir() and fresh_scratch.exists()
    assert sorted(f"{r.stage}/{r.key}" for r in store.artifacts()) == sorted(
        [*reachable, f"make-dataset-toy/{run['key']}"]
    )

    ok(run_cli("gc", "--delete", "--include-runs", "--older-than", "0s", "--store", s))
    assert not Path(run["path"]).exists() and fresh_scratch.exists()  # the hour rule holds
    assert sorted(f"{r.stage}/{r.key}" for r in store.artifacts()) == sorted(reachable)
    assert store.verify() == []


# --------------------------------------------------------------------------- exit codes

BAD_INPUT = {
    "unknown-target": (("repro", "nope"), "unknown target 'nope'"),
    "unknown-target-status": (("status", "nope", "--why"), "unknown target 'nope'"),
    "unknown-profile": (("repro", "toy", "--profile", "nope"), "unknown profile 'nope'"),
    "unknown-flag": (("repro", "toy", "--bogus"), "--bogus"),
    "bad-set-syntax": (("repro", "toy", "--set", "bins=20"), "expected NODE.PARAM=VALUE"),
    "set-unknown-node": (("repro", "toy", "--set", "ghost.bins=20"), "unknown node 'ghost'"),
    "set-unknown-param": (
        ("repro", "toy", "--set", "toy-fig6a.nope=1"),
        "unknown parameter 'nope'",
    ),
    "set-wrong-type": (("repro", "toy", "--set", "toy-fig6a.bins=abc"), "expected int"),
    "option-wrong-type": (("make-dataset", "toy", "--transitions", "abc"), "--transitions"),
    "unknown-env": (("make-dataset", "nope", "--device", "cpu"), "unknown env 'nope'"),
    "set-node-outside-target": (
        ("repro", "toy", "--set", "sac-hopper.seed=3"),
        "not part of target 'toy'",
    ),
    "zero-transitions": (
        ("make-dataset", "toy", "--transitions", "0"),
        "--transitions: must be > 0",
    ),
    "negative-episode-length": (
        ("make-dataset", "toy", "--episode-length", "-1"),
        "--episode-length: must be > 0",
    ),
    # user text that looks like rich markup is printed as is (not parsed as markup)
    "markup-in-target": (("repro", "[bold]x"), "unknown target '[bold]x'"),
    "markup-in-set": (("repro", "toy", "--set", "[/x]"), "--set '[/x]': expected NODE.PARAM=VALUE"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUT))
def test_bad_input_exits_2_with_one_line(run_cli, tmp_path, case: str) -> None:
    store = tmp_path / "S"
    store.mkdir()  # an empty store: status needs one to exist
    args, _ = BAD_INPUT[case]
    res = run_cli(*args, "--store", str(store))
    out, err, code = res.stdout, res.stderr, res.code
    assert code == 2, (out, err)
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1, err
    assert err.startswith("error: ") and BAD_INPUT[case][1] in err
    assert out == ""
    assert list(Store(store).artifacts()) == [] and tmp_dirs(store) == []


def test_failing_stage_exits_1_with_one_line_and_a_traceback_with_debug(
    run_cli, mini, tmp_path
) -> None:
    s, env = tmp_path / "S", mini.env()
    res = ok(run_cli("repro", "fails", "--store", str(s), *CPU, env=env), code=1)
    errors = [line for line in res.stderr.splitlines() if line.startswith("error:")]
    assert errors == [
        "error: RuntimeError: boom: deliberate failure (rerun with --debug for the traceback)"
    ]
    assert "Traceback" not in res.stderr
    assert [
        line
        for line in res.stderr.splitlines()
        if not line.startswith(("error:", "running ", "cost estimate:"))
    ] == []
    assert stage_keys(s, "boom") == [] and tmp_dirs(s) == []

    dbg = ok(run_cli("repro", "fails", "--store", str(s), *CPU, "--debug", env=env), code=1)
    assert "Traceback (most recent call last)" in dbg.stderr and "RuntimeError: boom" in dbg.stderr
    assert stage_keys(s, "boom") == [] and tmp_dirs(s) == []


def test_threads_are_set_and_recorded_in_the_manifest(run_cli, tmp_path) -> None:
    store = tmp_path / "store"
    for threads, extra, env in (
        (1, ("--threads", "1"), None),
        (2, (), {"DOMAIN_PIPE_THREADS": "2"}),
    ):
        out = ok(
            run_cli(
                "make-dataset",
                "toy",
                "--transitions",
                str(100 + threads),
                "--store",
                str(store),
                "--json",
                *CPU,
                *extra,
                env=env,
            )
        )
        key = json.loads(out.stdout)["key"]
        manifest = json.loads((store / "make-dataset-toy" / key / "manifest.json").read_text())
        assert manifest["provenance"]["torch_threads"] == threads


def test_console_script_exit_statuses_and_json_failure(dp, mini, tmp_path) -> None:
    """The process's own exit status for each code of the contract (0, 2, 1), and with --json
    the failure object as the process's only stdout line."""
    version = dp("--version")
    assert version.returncode == 0 and version.stdout.startswith("domain-pipe "), version.stderr
    module = subprocess.run(  # `python -m domain_pipe.cli` is the same command line
        [sys.executable, "-m", "domain_pipe.cli", "--version"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert (module.returncode, module.stdout) == (0, version.stdout), module.stderr

    bad = dp("repro", "nope", "--store", str(tmp_path / "S"), "--json")
    assert bad.returncode == 2, bad.stderr
    (line,) = bad.stdout.splitlines()
    obj = json.loads(line)
    assert set(obj) == {"error", "exit_code"} and obj["exit_code"] == 2
    assert "unknown target 'nope'" in obj["error"] and bad.stderr == f"error: {obj['error']}\n"
    assert not (tmp_path / "S").exists()

    failed = dp("repro", "fails", "--store", str(tmp_path / "S"), *CPU, env=mini.env())
    assert failed.returncode == 1, failed.stderr
    assert "error: RuntimeError: boom: deliberate failure" in failed.stderr
    assert "Traceback" not in failed.stderr and failed.stdout == ""
