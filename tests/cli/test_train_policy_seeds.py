"""`train-policy --seeds`: several seeds in one process, each seed's artifact the same (key and
bytes) as the equivalent `--seed` run's, so reports and sweeps cannot tell them apart; with
``--stack`` (one batched update for all seeds) the same keys and numbers within float tolerance.
Commands run in process (``run_cli``)."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest

from domain_pipe.cli.options import parse_seeds
from domain_pipe.core.errors import UserError

SMOKE = ("--env", "toy", "--algo", "combo", "--profile", "smoke", "--device", "cpu")
SHORT = ("--steps", "100")  # one evaluation: the smoke profile evaluates every 100 steps
FIT = ("fit-model", "--dataset", "toy", "--profile", "smoke", "--device", "cpu")  # its upstream


@pytest.mark.parametrize(
    "text,seeds",
    [("3", [3]), ("0-4", [0, 1, 2, 3, 4]), ("0,2,5", [0, 2, 5]), ("0-1, 7", [0, 1, 7])],
)
def test_seed_lists_and_ranges(text, seeds):
    assert parse_seeds(text, "--seeds") == seeds


@pytest.mark.parametrize("text", ["", "a", "1-", "-1", "3-1", "0-2,2", "1.5"])
def test_bad_seed_lists_are_refused(text):
    with pytest.raises(UserError, match="--seeds"):
        parse_seeds(text, "--seeds")


def _files(artifact: Path) -> dict[str, str]:
    """sha256 of every file of an artifact but its manifest (which records timing)."""
    return {
        str(p.relative_to(artifact)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(artifact.rglob("*"))
        if p.is_file() and p.name != "manifest.json"
    }


def test_a_seed_of_a_seeds_run_equals_its_single_seed_run(run_cli, tmp_path):
    # the dataset and model once; then each store trains its own policies on them
    fit = run_cli(*FIT, "--json", "--store", str(tmp_path / "a"))
    assert fit.returncode == 0, fit.stderr
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    shutil.copytree(tmp_path / "a", tmp_path / "c")
    shutil.copytree(tmp_path / "a", tmp_path / "d")

    many = run_cli(
        "train-policy", *SMOKE, *SHORT, "--seeds", "0-1", "--json", "--store", str(tmp_path / "a")
    )
    assert many.returncode == 0, many.stderr
    runs = json.loads(many.stdout)["runs"]
    assert [r["seed"] for r in runs] == [0, 1]
    assert len({r["key"] for r in runs}) == 2 and not any(r["cached"] for r in runs)

    one = run_cli(
        "train-policy", *SMOKE, *SHORT, "--seed", "1", "--json", "--store", str(tmp_path / "b")
    )
    assert one.returncode == 0, one.stderr
    single = json.loads(one.stdout)
    assert single["key"] == runs[1]["key"] and not single["cached"]
    assert _files(Path(single["path"])) == _files(Path(runs[1]["path"]))  # bit-equal on CPU
    assert single["metrics"]["final_return"] == runs[1]["metrics"]["final_return"] is not None

    again = run_cli(
        "train-policy", *SMOKE, *SHORT, "--seeds", "0,1", "--json", "--store", str(tmp_path / "a")
    )
    assert [r["cached"] for r in json.loads(again.stdout)["runs"]] == [True, True]

    # each seed read its own model, so --stack has nothing to stack, and says so
    own = run_cli(
        "train-policy", *SMOKE, *SHORT, "--seeds", "0-1", "--stack", "--store", str(tmp_path / "a")
    )
    assert "note: --stack: each seed reads its own model" in own.stderr

    # on one model (--shared-model), trained as one stack: the keys of the seeds' lone runs on
    # that model, and numbers equal within float tolerance
    shared = ("--seeds", "0-1", "--shared-model", "--json")
    lone = run_cli("train-policy", *SMOKE, *SHORT, *shared, "--store", str(tmp_path / "d"))
    lone_runs = json.loads(lone.stdout)["runs"]
    # seed 0's own model is the shared one; seed 1 now trains on another model: another key
    assert lone_runs[0]["key"] == runs[0]["key"] and lone_runs[1]["key"] != runs[1]["key"]
    stacked = run_cli(
        "train-policy", *SMOKE, *SHORT, *shared, "--stack", "--store", str(tmp_path / "c")
    )
    assert stacked.returncode == 0, stacked.stderr
    assert "seeds 0,1 as one stack" in stacked.stderr
    stacked_runs = json.loads(stacked.stdout)["runs"]
    assert [r["key"] for r in stacked_runs] == [r["key"] for r in lone_runs]
    for got, want in zip(stacked_runs, lone_runs):
        assert got["metrics"]["final_return"] == pytest.approx(
            want["metrics"]["final_return"], rel=1e-3
        )


def test_seed_and_seeds_together_are_refused(run_cli, tmp_path):
    res = run_cli("train-policy", *SMOKE, "--seed", "1", "--seeds", "0-2", "--store", str(tmp_path))
    assert res.returncode == 2
    assert res.stderr.strip() == "error: give --seed or --seeds, not both"
    assert not (tmp_path / "train-policy").exists()


def test_a_bf16_run_says_so_before_it_starts_and_records_it(run_cli, tmp_path):
    """The line train-policy prints before it starts names the precision; the artifact's
    manifest records it (a bf16 run is its own artifact, ``test_command_keys``)."""
    store = ("--store", str(tmp_path / "s"))
    res = run_cli("train-policy", *SMOKE, "--steps", "20", "--precision", "bf16", "--json", *store)
    assert res.returncode == 0, res.stderr
    line = next(x for x in res.stderr.splitlines() if x.startswith("train-policy: COMBO"))
    assert " steps=20 bf16 seed=0 on toy " in line, line
    built = json.loads(res.stdout)
    manifest = json.loads((Path(built["path"]) / "manifest.json").read_text())
    assert manifest["params"]["precision"] == "bf16"


def test_the_seeds_summary_is_the_mean_and_the_sample_std(capsys):
    """Over seeds the spread is the sample std (n − 1), and none is printed for one seed."""
    from types import SimpleNamespace

    from domain_pipe.cli.stage_commands import print_seed_runs

    def outcome(score: float, key: str) -> SimpleNamespace:
        manifest = {"metrics": {"final_score": score, "final_return": 10 * score}}
        ref = SimpleNamespace(stage="train-policy", key=key, manifest=manifest)
        return SimpleNamespace(ref=ref, cached=False)

    print_seed_runs([outcome(1.0, "k1"), outcome(3.0, "k2")], [0, 1], json_out=False)
    last = capsys.readouterr().out.splitlines()[-1]
    assert last == "  final normalised score over 2 seeds: 2.00 ± 1.41 (mean ± sample std, n − 1)"
    print_seed_runs([outcome(1.0, "k1")], [0], json_out=False)
    assert capsys.readouterr().out.splitlines()[-1] == "  final normalised score over 1 seeds: 1.00"


def test_a_score_on_generated_or_minari_data_under_a_d4rl_name_says_so(capsys):
    from domain_pipe.cli.stage_commands import print_final_score

    metrics = {"final_score": 41.5, "final_return": 1200.0, "score_of": "mean of the last 5"}
    print_final_score(
        metrics, {"env": "hopper", "level": "medium", "source": "generated:hopper-medium"}
    )
    assert capsys.readouterr().out.strip() == (
        "final normalised score: 41.50 (mean of the last 5; on data generated by this project, "
        "not D4RL's)"
    )
    print_final_score(metrics, {"env": "hopper", "level": "medium", "source": "d4rl:/d/h.hdf5"})
    assert capsys.readouterr().out.strip() == "final normalised score: 41.50 (mean of the last 5)"
    # a D4RL name that found a local Minari dataset: scored with D4RL's references, said so
    minari = {"env": "hopper", "level": "medium", "source": "minari:mujoco/hopper/medium-v0"}
    print_final_score(metrics, minari)
    assert capsys.readouterr().out.strip() == (
        "final normalised score: 41.50 (mean of the last 5; a local Minari dataset under a D4RL "
        "name: scored with D4RL's reference returns, which were set for D4RL's v2 data, not for "
        "this dataset)"
    )
    print_final_score(metrics, {**minari, "level": None})  # a Minari id given as such
    assert capsys.readouterr().out.strip() == "final normalised score: 41.50 (mean of the last 5)"
