"""`repro fig8` and `robustness --policy KEY` (Fig. 8): cells are cached artifacts shared by the
graph and the command, the attacks at ε = 0 equal the clean score, bad grids exit 2.

`repro fig8 --profile smoke` ran from clean in the session's shared smoke store (after `repro
table5`, whose online SAC run it shares); commands run in process."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

SMOKE = ("--profile", "smoke", "--device", "cpu")


def _json(res) -> dict:
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


@pytest.fixture(scope="module")
def fig8(smoke_store):
    """The shared smoke store, where `repro fig8 --profile smoke` ran: (cli, store, repro JSON).
    Read only: a test that runs commands which may write copies the store."""
    return smoke_store.cli, smoke_store.store, smoke_store.fig8


def _robustness_dir(built: dict) -> Path:
    (table,) = [s for s in built["stages"] if s["stage"] == "robustness"]
    return Path(table["path"])


def test_repro_fig8_builds_the_tables_and_the_figure(fig8):
    _, _, built = fig8
    out = _robustness_dir(built)
    physics, attacks = pd.read_csv(out / "physics.csv"), pd.read_csv(out / "attacks.csv")
    assert sorted(set(zip(physics.gravity, physics.friction))) == [
        (g, f) for g in (1.0, 2.0) for f in (0.5, 0.75, 1.0, 1.25, 1.5)
    ]
    assert sorted(set(zip(attacks.attack, attacks.epsilon))) == [
        (a, e) for a in ("ad", "ra") for e in (0.0, 0.05, 0.1, 0.15, 0.2)
    ]
    assert set(physics.env) == set(attacks.env) == {"hopper"}
    assert (out / "fig8.png").stat().st_size > 10_000 and (out / "fig8.svg").exists()
    assert "gravity (rows) × friction (columns)" in (out / "robustness.md").read_text()


def test_attacks_at_epsilon_zero_equal_the_clean_score(fig8):
    out = _robustness_dir(fig8[2])
    physics, attacks = pd.read_csv(out / "physics.csv"), pd.read_csv(out / "attacks.csv")
    clean = physics[(physics.gravity == 1) & (physics.friction == 1)].return_mean.item()
    at_zero = attacks[attacks.epsilon == 0].return_mean
    assert len(at_zero) == 2 and (at_zero == clean).all()


def test_the_command_reuses_the_graphs_cells_and_a_named_grid_sweep_is_cached(
    fig8, smoke_store, tmp_path
):
    dp, _, built = fig8
    store = smoke_store.copy(tmp_path / "store")  # the command records its run there
    policy = next(s for s in built["stages"] if s["node"] == "t2-domain-hopper-medium-s0")["key"]
    res = _json(
        dp(
            "robustness",
            "--policy",
            policy,
            "--gravity",
            "1",
            "--friction",
            "1,1.5",
            "--epsilon",
            "0,0.1",
            *SMOKE,
            "--store",
            str(store),
            "--json",
        )
    )
    assert [c["cached"] for c in res["cells"]] == [True] * 6  # same params, same keys
    assert _json(dp("sweep", "fig8", *SMOKE, "--store", str(store), "--json"))["table"]


@pytest.mark.parametrize(
    "args,message",
    [
        (("--gravity", "0"), "error: --gravity: must be > 0, got 0.0"),
        (("--epsilon", "-0.1"), "error: --epsilon: must be >= 0, got -0.1"),
        (("--attacks", "fgsm"), "error: --attacks 'fgsm': expected ra, ad or none"),
        (("--episodes", "0"), "error: --episodes: must be > 0, got 0"),
    ],
)
def test_bad_grids_are_refused(fig8, args, message):
    dp, store, built = fig8
    policy = next(s for s in built["stages"] if s["node"] == "t2-domain-hopper-medium-s0")["key"]
    res = dp("robustness", "--policy", policy, *args, *SMOKE, "--store", str(store))
    assert res.returncode == 2 and res.stderr.strip() == message


def test_an_unknown_policy_is_refused(run_cli, tmp_path):
    res = run_cli("robustness", "--policy", "0" * 20, *SMOKE, "--store", str(tmp_path))
    assert res.returncode == 2
    assert "no train-policy artifact with that key" in res.stderr


def test_set_reaches_any_field_of_the_cells(fig8):
    """``--set FIELD=VALUE`` sets an eval-robustness field of every cell (its own keys), and
    is checked like the others before anything runs."""
    dp, store, built = fig8
    policy = next(s for s in built["stages"] if s["node"] == "t2-domain-hopper-medium-s0")["key"]
    grid = ("--gravity", "1", "--friction", "1", "--attacks", "ad", "--epsilon", "0.1")
    where = (*SMOKE, "--store", str(store), "--dry-run", "--json")

    def keys(*extra) -> list[str]:
        res = _json(dp("robustness", "--policy", policy, *grid, *extra, *where))
        return [s["key"] for s in res["stages"] if s["stage"] == "eval-robustness"]

    assert len(keys()) == len(keys("--set", "ad_steps=2")) == 2
    assert not set(keys()) & set(keys("--set", "ad_steps=2"))
    res = dp("robustness", "--policy", policy, *grid, "--set", "ad_steps=-1", *where)
    assert res.returncode == 2 and "--set ad_steps: must be >= 0" in res.stderr, res.stderr
