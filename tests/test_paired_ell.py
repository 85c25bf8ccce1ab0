"""``benchmarks/paired_ell.py`` (issue 43, item 3): its AUC is the Mann–Whitney U, its intervals
cover it, and on the smoke store's DOMAIN run it reports every field in range; bad inputs are
one line and exit 2."""

from __future__ import annotations

import json
import runpy
import shutil
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tool() -> dict:
    """The script's globals (run as a module, not as ``__main__``)."""
    return runpy.run_path(str(REPO / "benchmarks" / "paired_ell.py"))


def _domain_runs(store: Path, rollout_length: int | None = None) -> list[str]:
    """Keys of the store's DOMAIN train-policy runs (with H = ``rollout_length`` if given)."""
    keys = []
    for manifest in sorted(store.glob("train-policy/*/manifest.json")):
        method = json.loads(manifest.read_text())["params"]["method"]
        if method.get("algo", "domain") == "domain" and rollout_length in (
            None,
            method.get("rollout_length"),
        ):
            keys.append(manifest.parent.name)
    return keys


def test_auc_is_the_mann_whitney_u_over_every_couple(tool) -> None:
    auc, placements = tool["auc"], tool["placements"]
    rng = np.random.default_rng(0)
    pos, neg = rng.integers(0, 5, 40).astype(float), rng.integers(0, 5, 30).astype(float)  # ties
    brute = np.mean([(p > q) + 0.5 * (p == q) for p in pos for q in neg])
    assert auc(pos, neg) == pytest.approx(brute)
    from scipy.stats import mannwhitneyu

    u = mannwhitneyu(pos, neg, alternative="two-sided").statistic  # U of the first sample
    assert auc(pos, neg) == pytest.approx(u / (len(pos) * len(neg)))
    v10, v01 = placements(pos, neg)
    assert v10.mean() == pytest.approx(v01.mean())  # both means are the AUC
    assert auc([3.0, 4.0], [1.0, 2.0]) == 1.0 and auc([1.0], [2.0]) == 0.0
    assert auc([1.0, 1.0], [1.0, 1.0]) == 0.5


def test_score_tells_a_larger_ell_on_model_states_apart_and_equal_ones_not(tool) -> None:
    score = tool["score"]
    rng = np.random.default_rng(1)
    n = 1000
    ell_true = np.clip(rng.normal(-1.0, 0.5, n), -4, 4)
    error = np.abs(rng.normal(size=n))
    apart = score(np.clip(ell_true + 3.0, -4, 4), ell_true, error, resamples=200)
    assert apart["auc"] > 0.99 and apart["auc_ci_delong"][0] > 0.98
    assert apart["paired_win_share"] == 1.0
    same = score(rng.permutation(ell_true), ell_true, error, resamples=200)  # one distribution
    assert abs(same["auc"] - 0.5) < 0.05
    for ci in ("auc_ci_delong", "auc_ci_bootstrap"):
        lo, hi = same[ci]
        assert lo <= same["auc"] <= hi and lo < 0.5 < hi
    tied = score(ell_true, ell_true, error, resamples=50)  # every pair tied with itself
    assert tied["paired_win_share"] == 0.5 and tied["auc"] == pytest.approx(0.5)
    bounds = score(
        np.full(n, 4.0), np.r_[np.full(n // 4, -4.0), np.zeros(n - n // 4)], error, 0, 50
    )
    assert bounds["log_ratio"]["model"]["share_at_plus4"] == 1.0
    assert bounds["log_ratio"]["true"]["share_at_minus4"] == 0.25
    assert bounds["log_ratio"]["true"]["share_at_plus4"] == 0.0
    assert bounds["true_error"]["mean"] == pytest.approx(error.mean())


def test_paired_delong_interval_covers_about_as_often_as_it_says(tool) -> None:
    """Paired samples with a shared (s, a) effect: the paired DeLong interval holds the true AUC
    in about 95 % of draws (the unpaired one, blind to the shared part, is wider here)."""
    delong = tool["delong_interval"]
    rng = np.random.default_rng(2)
    truth = []  # AUC of N(0.5 + u, 1) vs N(u, 1) over independent u's: Φ(0.5 / √(2·(1 + 1)))
    from math import erf, sqrt

    theta = 0.5 * (1 + erf(0.5 / sqrt(2 * 2) / sqrt(2)))
    for _ in range(200):
        shared = rng.normal(size=300)
        pos, neg = shared + 0.5 + rng.normal(size=300), shared + rng.normal(size=300)
        lo, hi = delong(pos, neg, paired=True)
        truth.append(lo <= theta <= hi)
    assert 0.88 <= np.mean(truth) <= 1.0


def test_paired_ell_on_the_smoke_domain_run_reports_every_field_in_range(
    tool, smoke_store, capsys
) -> None:
    keys = _domain_runs(smoke_store.store, rollout_length=5)
    assert keys, "the smoke store has no DOMAIN run with H = 5"
    code = tool["main"](
        ["--store", str(smoke_store.store), "--run", keys[0][:8], "--pairs", "300", "--json"]
    )
    out = capsys.readouterr().out
    assert code == 0
    report = json.loads(out)
    assert report["run"] == keys[0] and report["env"] == "hopper"
    assert report["pairs"] == 300 and report["rollout_length"] == 5
    assert sum(report["pairs_by_h"]) == 300 and len(report["pairs_by_h"]) == 5
    assert 0.0 <= report["auc"] <= 1.0 and 0.0 <= report["paired_win_share"] <= 1.0
    for ci in ("auc_ci_delong", "auc_ci_bootstrap"):
        lo, hi = report[ci]
        assert 0.0 <= lo <= report["auc"] <= hi <= 1.0
    for side in ("model", "true"):
        s = report["log_ratio"][side]
        assert -4.0 <= s["q10"] <= s["q50"] <= s["q90"] <= 4.0 and -4.0 <= s["mean"] <= 4.0
        assert 0.0 <= s["share_at_plus4"] <= 1.0 and 0.0 <= s["share_at_minus4"] <= 1.0
    e = report["true_error"]
    assert 0.0 <= e["q10"] <= e["q50"] <= e["q90"] and e["mean"] > 0.0
    assert 0.0 <= report["velocity_clip_share"] <= 1.0
    # the same seed gives the same pairs (one explicit generator), to the bit
    tool["main"](["--store", str(smoke_store.store), "--run", keys[0], "--pairs", "300", "--json"])
    again = json.loads(capsys.readouterr().out)
    assert {k: v for k, v in again.items() if k != "seconds"} == {
        k: v for k, v in report.items() if k != "seconds"
    }
    # the text form names the AUC
    assert tool["main"](["--store", str(smoke_store.store), "--run", keys[0], "--pairs", "50"]) == 0
    assert "AUC" in capsys.readouterr().out


def _one_line_exit_2(tool, capsys, *args: str) -> str:
    assert tool["main"](list(args)) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.strip().splitlines()) == 1
    return captured.err


def test_paired_ell_refuses_bad_input_in_one_line(tool, smoke_store, tmp_path, capsys) -> None:
    store = smoke_store.store
    assert "no artifact" in _one_line_exit_2(
        tool, capsys, "--store", str(store), "--run", "ffffffff"
    )
    assert "no store" in _one_line_exit_2(
        tool, capsys, "--store", str(tmp_path / "none"), "--run", "ffffffff"
    )
    dataset = next(store.glob("make-dataset-*/*/manifest.json")).parent.name
    assert "not a train-policy run" in _one_line_exit_2(
        tool, capsys, "--store", str(store), "--run", dataset
    )
    combo = smoke_store.toy_keys["train-policy"]  # the toy COMBO run
    assert "not DOMAIN" in _one_line_exit_2(tool, capsys, "--store", str(store), "--run", combo)
    # a DOMAIN run whose dataset's env has no simulator: the smoke run's manifest, its dataset's
    # manifest saying toy (only the manifests are read before the refusal)
    key = _domain_runs(store)[0]
    run = json.loads((store / "train-policy" / key / "manifest.json").read_text())
    source = run["inputs"]["dataset"]
    fake = tmp_path / "store"
    for stage, name in (("train-policy", key), (source["stage"], source["key"])):
        shutil.copytree(store / stage / name, fake / stage / name)
    data_manifest = fake / source["stage"] / source["key"] / "manifest.json"
    meta = json.loads(data_manifest.read_text())
    meta["dataset"]["env"] = "toy"
    data_manifest.write_text(json.dumps(meta))
    model = run["inputs"]["model"]
    shutil.copytree(store / model["stage"] / model["key"], fake / model["stage"] / model["key"])
    assert "no simulator" in _one_line_exit_2(tool, capsys, "--store", str(fake), "--run", key)
    assert "at least 2" in _one_line_exit_2(
        tool, capsys, "--store", str(store), "--run", key, "--pairs", "1"
    )
    assert tool["has_simulator"]("hopper") and not tool["has_simulator"]("toy")
