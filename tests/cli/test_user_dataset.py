"""A user's own D4RL file through the stage commands (in process, ``run_cli``): its env comes
from --env, else from its name, else from its dims when only one env has them; it is planned as
import-dataset -> fit-model -> train-policy, and imported with the env it resolved to."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

CPU = ("--device", "cpu")
PLAN = ["import-dataset", "fit-model", "train-policy"]


def ok(res, code: int = 0):
    assert res.returncode == code, (
        f"rc={res.returncode}\nstdout:\n{res.stdout}\nstderr:\n{res.stderr}"
    )
    return res


def manifests(store: Path, stage: str | None = None) -> list[Path]:
    """The manifest of every artifact in the store (of ``stage`` when given)."""
    if not store.is_dir():
        return []
    found = sorted(store.glob("*/*/manifest.json"))
    return [m for m in found if stage is None or m.parent.parent.name == stage]


@pytest.fixture
def store(tmp_path: Path) -> Path:
    return tmp_path / "S"


@pytest.fixture
def isolated(tmp_path: Path) -> dict:
    """No local D4RL or Minari data: only the files a test writes exist."""
    empty = tmp_path / "empty"
    empty.mkdir()
    return {"D4RL_DATASET_DIR": str(empty), "MINARI_DATASETS_PATH": str(empty)}


def dry_plan(run_cli, store: Path, env: dict, dataset: str, *extra: str) -> list[dict]:
    """``train-policy --dataset DATASET ... --dry-run --json``: the planned stages."""
    res = ok(
        run_cli(
            "train-policy",
            "--dataset",
            dataset,
            *extra,
            "--profile",
            "smoke",
            "--dry-run",
            "--json",
            "--store",
            str(store),
            *CPU,
            env=env,
        )
    )
    plan = json.loads(res.stdout)
    assert plan["profile"] == "smoke", plan
    return plan["stages"]


def test_neutral_name_with_env_plans_import_fit_train_and_builds_nothing(
    write_random_d4rl, run_cli, store, isolated
) -> None:
    write_random_d4rl(run_cli.cwd / "mydata.hdf5", 11, 3)
    stages = dry_plan(run_cli, store, isolated, "mydata.hdf5", "--env", "hopper")
    assert [s["stage"] for s in stages] == PLAN, stages
    assert [s["state"] for s in stages] == ["missing"] * 3, stages
    assert manifests(store) == []


def test_env_inferred_from_dims_gives_the_same_keys(
    write_random_d4rl, run_cli, store, isolated
) -> None:
    write_random_d4rl(run_cli.cwd / "mydata.hdf5", 11, 3)  # only hopper has obs 11 / act 3
    given = dry_plan(run_cli, store, isolated, "mydata.hdf5", "--env", "hopper")
    inferred = dry_plan(run_cli, store, isolated, "mydata.hdf5")
    assert [(s["stage"], s["key"]) for s in inferred] == [(s["stage"], s["key"]) for s in given]
    assert manifests(store) == []


def test_env_named_inside_the_file_name_needs_no_env(
    write_random_d4rl, run_cli, store, isolated
) -> None:
    write_random_d4rl(run_cli.cwd / "ux-hopper-mine.hdf5", 11, 3)
    named = dry_plan(run_cli, store, isolated, "ux-hopper-mine.hdf5")
    assert [s["stage"] for s in named] == PLAN, named
    given = dry_plan(run_cli, store, isolated, "ux-hopper-mine.hdf5", "--env", "hopper")
    assert [s["key"] for s in named] == [s["key"] for s in given]
    assert manifests(store) == []


def test_dims_of_two_envs_without_env_exit_2_naming_env(
    write_random_d4rl, run_cli, store, isolated
) -> None:
    write_random_d4rl(run_cli.cwd / "data.hdf5", 17, 6)  # halfcheetah and walker2d both have 17 / 6
    res = run_cli(
        "train-policy",
        "--dataset",
        "data.hdf5",
        "--profile",
        "smoke",
        "--dry-run",
        "--store",
        str(store),
        *CPU,
        env=isolated,
    )
    ok(res, 2)
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "--env" in lines[0], res.stderr
    assert manifests(store) == []
    stages = dry_plan(
        run_cli, store, isolated, "data.hdf5", "--env", "walker2d"
    )  # --env settles it
    assert [s["stage"] for s in stages] == PLAN, stages


def test_fit_model_on_a_user_file_imports_it_with_its_env(
    write_random_d4rl, run_cli, store, isolated
) -> None:
    write_random_d4rl(run_cli.cwd / "mydata.hdf5", 11, 3)
    args = ("--dataset", "mydata.hdf5", "--env", "hopper", "--profile", "smoke")
    res = ok(run_cli("fit-model", *args, "--store", str(store), "--json", *CPU, env=isolated))
    fitted = json.loads(res.stdout)
    assert fitted["stage"] == "fit-model" and fitted["cached"] is False, fitted

    (imported,) = manifests(store, "import-dataset")
    meta = json.loads(imported.read_text())
    assert meta["dataset"]["env"] == "hopper", meta.get("dataset")
    (model,) = manifests(store, "fit-model")
    assert model.parent.name == fitted["key"]
    model_meta = json.loads(model.read_text())
    assert model_meta["inputs"]["dataset"]["key"] == imported.parent.name, model_meta["inputs"]
