"""`make-dataset hopper medium --profile smoke`, end to end (issue: datasets).

The session's smoke store built hopper-medium from clean (`repro fig8`, on the one SAC smoke
run that `repro table5` made); this module works on a copy of that store, where the command
reuses the graph node's artifact, and builds the rest (Minari export, model error, ...).
"""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from domain_pipe.cli import app
from domain_pipe.data.d4rl import read_d4rl
from domain_pipe.data.minari_io import read_minari
from domain_pipe.data.scores import normalized_score


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


@pytest.fixture(scope="module")
def store(tmp_path_factory, smoke_store):
    return smoke_store.copy(tmp_path_factory.mktemp("mujoco") / "store")


@pytest.fixture(scope="module")
def medium(store, smoke_store):
    (graph,) = [s for s in smoke_store.fig8["stages"] if s["node"] == "hopper-medium"]
    assert graph["stage"] == "make-dataset-mujoco" and not graph["cached"]  # built from clean
    result = invoke(
        "make-dataset",
        "hopper",
        "medium",
        "--profile",
        "smoke",
        "--store",
        str(store),
        "--minari",
        "--json",
        "--device",
        "cpu",
    )
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    assert out["key"] == graph["key"]  # the command plans the graph node's key
    return out


def test_medium_dataset_is_valid_and_described(medium, store):
    assert medium["stage"] == "make-dataset-mujoco" and medium["cached"]
    path = store / "make-dataset-mujoco" / medium["key"] / "dataset.hdf5"
    result = invoke("dataset", "validate", str(path), "--env", "hopper", "--store", str(store))
    assert result.exit_code == 0, result.stderr
    batch = read_d4rl(path)
    assert len(batch) == 5000 and (batch.obs_dim, batch.act_dim) == (11, 3)
    assert np.abs(batch.actions).max() <= 1.0
    info = medium["metrics"]
    assert info["transitions"] == 5000
    assert info["normalized_score"] == pytest.approx(
        normalized_score("hopper", info["returns"]["mean"])
    )
    with h5py.File(path) as f:
        assert {
            "observations",
            "actions",
            "rewards",
            "terminals",
            "timeouts",
            "next_observations",
        } <= set(f)


def test_minari_copy_reads_the_same_transitions(medium, store):
    d4rl = read_d4rl(store / "make-dataset-mujoco" / medium["key"] / "dataset.hdf5")
    (exported,) = (store / "export-minari").iterdir()
    minari = read_minari(exported / "minari" / "domain-pipe" / "hopper-medium-v0")
    assert len(minari) == len(d4rl)
    np.testing.assert_allclose(minari.observations, d4rl.observations)
    np.testing.assert_array_equal(minari.terminals, d4rl.terminals)


def test_levels_share_one_sac_run(medium, store):
    result = invoke(
        "make-dataset",
        "hopper",
        "medium-replay",
        "--profile",
        "smoke",
        "--store",
        str(store),
        "--json",
        "--device",
        "cpu",
    )
    assert result.exit_code == 0, result.stderr
    replay = json.loads(result.stdout)
    assert len(list((store / "train-sac-online").iterdir())) == 1  # the SAC run was reused
    sac_dir = next((store / "train-sac-online").iterdir())
    summary = json.loads((sac_dir / "snapshots.json").read_text())
    assert replay["metrics"]["transitions"] == summary["replay_counts"][str(summary["medium_step"])]
    again = invoke(
        "make-dataset",
        "hopper",
        "medium",
        "--profile",
        "smoke",
        "--store",
        str(store),
        "--json",
        "--device",
        "cpu",
    )
    assert json.loads(again.stdout)["cached"] is True


def test_dataset_info_names_the_sac_run_its_steps_and_the_snapshot(medium, store):
    sac_dir = next((store / "train-sac-online").iterdir())
    medium_step = json.loads((sac_dir / "snapshots.json").read_text())["medium_step"]
    args = ("dataset", "info", "hopper-medium-v2", "--profile", "smoke", "--store", str(store))
    as_json = invoke(*args, "--json")
    assert as_json.exit_code == 0, as_json.stderr
    behaviour = json.loads(as_json.stdout)["behaviour"]
    assert behaviour["sac"] == sac_dir.name and behaviour["snapshot_steps"] == {
        "medium": medium_step
    }
    # the smoke SAC has no target: it runs its 3000 steps, and the record says so
    assert (behaviour["sac_steps"], behaviour["step_cap"], behaviour["target_score"]) == (
        3000,
        3000,
        None,
    )
    text = invoke(*args).stdout
    assert (
        f"behaviour:   SAC run {sac_dir.name[:8]}: expert return "
        f"{behaviour['expert_eval_return']:.1f} (score {behaviour['expert_eval_score']:.1f}) "
        f"after 3000 of 3000 steps; snapshot: medium at step {medium_step}"
    ) in text


@pytest.mark.parametrize(
    "args, message",
    [
        (("make-dataset", "ant", "medium"), "unknown env 'ant'"),
        (("make-dataset", "hopper", "superb"), "unknown level 'superb' for hopper"),
        (("make-dataset", "hopper"), "needs LEVEL"),
        (("make-dataset", "toy", "medium"), "no dataset levels"),
        (("make-dataset", "hopper", "medium", "--behaviour-std", "0.1"), "toy MDP only"),
    ],
)
def test_bad_make_dataset_input_is_one_line_exit_2(args, message, tmp_path):
    result = invoke(*args, "--profile", "smoke", "--store", str(tmp_path / "s"))
    assert result.exit_code == 2
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "s" / "train-sac-online").exists()


def test_model_error_grows_with_the_rollout_length(medium, store):
    """Fig. 4 on the smoke hopper-medium data: cumulative error grows with H (same starts)."""
    result = invoke(
        "eval-model-error",
        "--dataset",
        "hopper-medium-v2",
        "--profile",
        "smoke",
        "--store",
        str(store),
        "--json",
        "--device",
        "cpu",
    )
    assert result.exit_code == 0, result.stderr
    rows = json.loads(result.stdout)["metrics"]["rows"]
    assert [r["horizon"] for r in rows] == [1, 3, 5, 7]
    means = [r["mean"] for r in rows]
    assert all(a < b for a, b in zip(means, means[1:])), means
    assert all(r["starts"] > 0 for r in rows)
    fig = store / "eval-model-error" / json.loads(result.stdout)["key"] / "fig4.png"
    assert fig.stat().st_size > 10_000


def test_train_policy_short_form_on_smoke_data(medium, store):
    """The card's call `train-policy --env hopper` (dataset hopper-medium, paper H and λ)."""
    result = invoke(
        "train-policy",
        "--env",
        "hopper",
        "--profile",
        "smoke",
        "--store",
        str(store),
        "--json",
        "--device",
        "cpu",
    )
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    manifest = json.loads((store / "train-policy" / out["key"] / "manifest.json").read_text())
    method = manifest["params"]["method"]
    assert method["rollout_length"] == 5 and method["cql_lambda"] == 5.0
    assert method["algo"] == "domain"
    assert manifest["dataset"]["source"].startswith("generated:hopper-medium")
    log = [
        json.loads(line)
        for line in (store / "train-policy" / out["key"] / "eval.jsonl").read_text().splitlines()
    ]
    assert [r["step"] for r in log] == [100, 200, 300]
    scores = [r["normalized_score"] for r in log]
    assert out["metrics"]["final_score"] == pytest.approx(
        np.mean(scores)
    )  # mean of the last 5 (<= 3 here)
    for key in (
        "q_mean",
        "alpha",
        "penalty",
        "omega_mean",
        "omega_max",
        "omega_entropy",
        "disc_accuracy",
    ):
        assert key in log[-1], key


def test_model_error_with_a_trained_policy(medium, store):
    """Fig. 4 as the paper draws it: the rollouts follow a learned policy (a train-policy key)."""
    trained = json.loads(
        invoke(
            "train-policy",
            "--env",
            "hopper",
            "--profile",
            "smoke",
            "--store",
            str(store),
            "--json",
            "--device",
            "cpu",
        ).stdout
    )
    result = invoke(
        "eval-model-error",
        "--dataset",
        "hopper-medium-v2",
        "--agent",
        trained["key"],
        "--profile",
        "smoke",
        "--store",
        str(store),
        "--json",
        "--device",
        "cpu",
    )
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    manifest = json.loads((store / "eval-model-error" / out["key"] / "manifest.json").read_text())
    assert manifest["params"]["policy"] == "agent"
    assert manifest["inputs"]["policy"] == {"stage": "train-policy", "key": trained["key"]}
    bad = invoke(
        "eval-model-error",
        "--dataset",
        "hopper-medium-v2",
        "--agent",
        "0000",
        "--profile",
        "smoke",
        "--store",
        str(store),
    )
    assert bad.exit_code == 2 and "no train-policy artifact" in bad.stderr
