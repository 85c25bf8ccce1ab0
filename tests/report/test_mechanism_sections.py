"""The mechanism section (report/mechanism_sections.py; issue 43, docs/design.md §6.4c): the
oracle family, the probe's trained records, the control grid's rule and the declared decision."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from domain_pipe.core.errors import UserError
from domain_pipe.report import mechanism_sections as mech
from domain_pipe.report.section import ReportContext
from domain_pipe.report.stats import difference_interval

UNIFORM = (14.0, 15.0, 16.0)
STATE = (13.0, 16.5, 19.0)  # wide: neither different from uniform nor shown equal
ORACLE_CLEAR = (30.0, 31.0, 32.0)  # far above both: holds under Holm


def _run(
    tmp: Path, node: str, seed: int, score: float, env="halfcheetah", records=()
) -> SimpleNamespace:
    path = tmp / node
    path.mkdir(parents=True)
    (path / "eval.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    manifest = {
        "node": node,
        "outputs": {"eval_log": "eval.jsonl"},
        "params": {"seed": seed, "method": {"algo": "domain"}},
        "dataset": {"env": env, "level": "medium-replay"},
        "metrics": {"final_score": score},
    }
    return SimpleNamespace(
        stage="train-policy", key=f"{abs(hash(node)):020d}"[:20], manifest=manifest, path=path,
        file=lambda name: path / manifest["outputs"][name],
    )  # fmt: skip


def _found(tmp: Path, oracle=ORACLE_CLEAR, records=()) -> dict:
    found = {}
    for prefix, scores in (
        ("oracle-halfcheetah-medium-replay", oracle),
        ("t2-domain-omega-uniform-halfcheetah-medium-replay", UNIFORM),
        ("readings-halfcheetah-medium-replay-state", STATE),
    ):
        for seed, score in enumerate(scores):
            node = f"{prefix}-s{seed}"
            found[node] = _run(
                tmp, node, seed, score, records=records if "readings" in node else ()
            )
    return found


def test_roles_come_from_the_graphs_node_names() -> None:
    assert mech.role_of("oracle-halfcheetah-medium-replay-s0") == "oracle"
    assert mech.role_of("t2-domain-omega-uniform-hopper-medium-replay-s1") == "ω uniform"
    assert mech.role_of("t2-domain-hopper-medium-replay-s0") == "DOMAIN (batch)"
    assert mech.role_of("readings-halfcheetah-medium-replay-state-s2") == "DOMAIN (state)"
    assert mech.role_of("worse-model-domain-halfcheetah-medium-replay-s0") == "DOMAIN, poorer model"
    assert mech.role_of("model-halfcheetah-medium-replay-s0") is None


def test_the_oracle_comparisons_are_one_holm_family_with_welch_intervals(tmp_path) -> None:
    """Three comparisons; the clear oracle holds against both, state − uniform (+1.2 over 3
    seeds, sd 3 against 1) is inconclusive and not shown equal; each interval is Welch's own
    95 %."""
    result = mech.oracle_comparison(mech._runs(_found(tmp_path)))
    assert result["family"] == 3
    said = {(c["a"], c["b"]): c for c in result["comparisons"]}
    assert said[("oracle", "ω uniform")]["verdict"] == "holds"
    assert said[("oracle", "DOMAIN (state)")]["verdict"] == "holds"
    state = said[("DOMAIN (state)", "ω uniform")]
    assert state["verdict"] == "inconclusive" and not state["equal"]
    low, high = difference_interval(np.array(STATE), np.array(UNIFORM))
    assert (state["low"], state["high"]) == (round(low, 1), round(high, 1))
    assert result["scores"]["oracle"] == {0: 30.0, 1: 31.0, 2: 32.0}


def test_trained_records_drop_the_untrained_probe(tmp_path) -> None:
    """probe_disc_step 0 is an untrained discriminator's record; a run logged before the field
    drops its first record (the rollout of step 0)."""
    new = [
        {"true_error_spearman": s, "probe_disc_step": d}
        for s, d in ((0.9, 0), (0.1, 1000), (0.3, 2000))
    ]
    old = [{"true_error_spearman": s} for s in (0.9, 0.1, 0.3)]
    assert [
        r["true_error_spearman"]
        for r in mech.trained_records(_run(tmp_path, "a", 0, 1, records=new))
    ] == [0.1, 0.3]
    assert [
        r["true_error_spearman"]
        for r in mech.trained_records(_run(tmp_path, "b", 0, 1, records=old))
    ] == [0.1, 0.3]


def test_the_probe_row_gives_the_error_per_dimension(tmp_path) -> None:
    """σ_model = mean ‖ŝ′ − s′‖₂ / √obs_dim (halfcheetah: 17)."""
    records = [
        {"true_error_spearman": 0.1, "true_error_mean": e, "probe_disc_step": 1} for e in (3.4, 3.4)
    ]
    row = mech.probe_row(_run(tmp_path, "r", 0, 5.0, records=records))
    assert row["records"] == 2 and row["true_error_mean"] == 3.4
    assert row["sigma_model"] == round(3.4 / np.sqrt(17), 3)
    assert row["spearman_g"] is None  # a field the records do not have


def _cell(sigma, spearman, seed, layers=1, normalize="raw", noise=0.1) -> dict:
    return {
        "seed": seed, "sigma": sigma, "noise": noise, "normalize": normalize, "hidden": 256,
        "layers": layers, "spearman": spearman, "auc_sas": 0.6, "bound_share": 0.0,
    }  # fmt: skip


def _grid(ours_at_1: float, std_at_1: float, null: float = 0.02) -> dict:
    cells = []
    for seed in (0, 1):
        cells += [_cell(0.0, null, seed), _cell(1.0, ours_at_1, seed), _cell(0.3, 0.05, seed)]
        cells += [
            _cell(0.0, -null, seed, normalize="std"),
            _cell(1.0, std_at_1, seed, normalize="std"),
        ]
    return {
        "cells": cells,
        "settings": {},
        "data": {"source": "make-dataset-mujoco/abc (halfcheetah-medium-replay)"},
    }


def test_a_control_cell_ranks_only_above_the_threshold_with_a_quiet_null() -> None:
    rows = {(r["inputs"], r["sigma"]): r for r in mech.control_summary(_grid(0.2, 0.6))}
    assert not rows[("raw", 1.0)]["ranks"] and rows[("std", 1.0)]["ranks"]
    assert not rows[("raw", 0.0)]["ranks"]  # the null never "ranks"
    loud = {(r["inputs"], r["sigma"]): r for r in mech.control_summary(_grid(0.6, 0.6, null=0.4))}
    assert not loud[("raw", 1.0)]["ranks"]  # its σ = 0 twin is not quiet
    assert mech.grid_dataset(_grid(0, 0)) == "halfcheetah-medium-replay"


def test_the_nearest_sigma_is_taken_on_a_log_scale() -> None:
    assert mech.nearest_sigma([0, 0.1, 0.3, 1, 3], 0.8) == 1
    assert mech.nearest_sigma([0, 0.1, 0.3, 1, 3], 0.15) == 0.1  # log: 0.15/0.1 < 0.3/0.15
    assert mech.nearest_sigma([0, 0.3], None) is None


def _oracle(verdict: str, equal: bool = False) -> dict:
    comparison = {"a": "oracle", "b": "ω uniform", "difference": 1.0, "low": -4.0, "high": 6.0,
                  "verdict": verdict, "equal": equal, "seeds": [3, 3]}  # fmt: skip
    return {"comparisons": [comparison], "family": 3, "scores": {}}


def _grids(ours: float, other: float) -> dict:
    rows = mech.control_summary(_grid(ours, other))
    return {"halfcheetah-medium-replay": {"rows": rows, "our_sigma": 1.0, "files": []}}


PAIRED_HALF = {"auc": 0.52, "auc_ci_delong": [0.49, 0.55], "run": "k"}
PAIRED_SEES = {"auc": 0.9, "auc_ci_delong": [0.88, 0.92], "run": "k"}


def test_the_decision_applies_the_declared_rules_in_order() -> None:
    """Rule 1 (another setting ranks where ours does not) comes first; 2 needs the oracle above
    uniform and ℓ blind; 3 needs TOST; else 4, naming what could not decide."""
    assert mech.decide(_oracle("holds"), _grids(0.1, 0.6), [PAIRED_SEES])[0] == 1
    assert mech.decide(_oracle("holds"), _grids(0.1, 0.1), [PAIRED_SEES])[0] == 2
    assert mech.decide(_oracle("holds"), _grids(0.6, 0.6), [PAIRED_HALF])[0] == 2
    assert mech.decide(_oracle("holds"), _grids(0.6, 0.6), [PAIRED_SEES])[0] == 4
    assert mech.decide(_oracle("inconclusive", equal=True), _grids(0.6, 0.6), [])[0] == 3
    number, text = mech.decide(_oracle("inconclusive"), _grids(0.6, 0.6), [])
    assert number == 4 and "+1.0 [-4.0, +6.0]" in text and "neither above nor shown equal" in text
    assert mech.decide({"comparisons": [], "family": 0, "scores": {}}, {}, [])[1].endswith(
        "not built"
    )


def test_a_check_file_that_is_not_a_report_is_one_clear_error(tmp_path) -> None:
    bad = tmp_path / "paired-x.json"
    bad.write_text(json.dumps({"auc": 0.5}))
    with pytest.raises(UserError, match="paired-x.json: not a paired report"):
        mech.read_checks([bad])


def test_the_section_shows_the_runs_checks_and_conclusion(tmp_path) -> None:
    records = [
        {"true_error_spearman": 0.05, "true_error_mean": 3.4, "probe_disc_step": d}
        for d in (0, 1000, 2000)
    ]
    found = _found(tmp_path / "runs", records=records)
    checks = tmp_path / "checks"
    checks.mkdir()
    (checks / "control-halfcheetah.json").write_text(json.dumps(_grid(0.05, 0.05)))
    paired = {
        **PAIRED_HALF,
        "run": found["readings-halfcheetah-medium-replay-state-s0"].key,
        "pairs": 1000,
        "paired_win_share": 0.5,
        "log_ratio": {"model": {"mean": 0.1}, "true": {"mean": 0.0}},
    }
    (checks / "paired-halfcheetah.json").write_text(json.dumps(paired))
    ctx = ReportContext("cpu", tmp_path, {"mechanism": found}, {}, 10, 0,
                        {mech.CHECKS_DIR: sorted(checks.glob("*.json"))})  # fmt: skip
    section = mech.mechanism_section(ctx)
    assert section.built and section.numbers["conclusion"]["rule"] == 2
    assert "estimator misses an error the method could use" in section.markdown
    assert "DOMAIN (state) `" in section.markdown and "0.520 [0.490, 0.550]" in section.markdown
    grid = section.numbers["grids"]["halfcheetah-medium-replay"]
    assert grid["our_sigma"] == 1.0  # σ_model 3.4/√17 = 0.82 is nearest 1 on a log scale
    assert [p["records"] for p in section.numbers["probes"]] == [2, 2, 2]


def _noise0_found(tmp: Path, noise0, default, spearman, variant=None) -> dict:
    """A variant's runs (hopper; mechanism-noise0's by default) and the default runs as the
    evidence target finds them."""
    variant = variant or mech.VARIANTS[0]
    records = [{"true_error_spearman": spearman, "true_error_mean": 0.23, "probe_disc_step": d}
               for d in (0, 1000)]  # fmt: skip
    found: dict = {variant.target: {}, "evidence": {}}
    for seed, (x, y) in enumerate(zip(noise0, default)):
        node = f"{variant.prefix}hopper-medium-replay-s{seed}"
        found[variant.target][node] = _run(tmp, node, seed, x, "hopper", records)
        node = f"t2-domain-hopper-medium-replay-s{seed}"
        found["evidence"][node] = _run(tmp, node, seed, y, "hopper")
    return found


def _paired_for(run, low: float) -> dict:
    return {"run": run.key, "auc": low + 0.01, "auc_ci_delong": [low, low + 0.02]}


@pytest.mark.parametrize(
    ("noise0", "spearman", "low", "decision"),
    [
        ((12.0, 12.5, 13.0), 0.2, 0.55, "adopt"),  # sees, 90 % low about −0.9: not worse
        ((9.0, 11.0, 14.0), 0.2, 0.55, "keep: sees"),  # sees, 90 % low below −3
        ((12.0, 12.5, 13.0), 0.05, 0.55, "keep: blind"),  # Spearman under 0.10
        ((12.0, 12.5, 13.0), 0.2, 0.49, "keep: blind"),  # the AUC's interval reaches 0.5
    ],
)
def test_rule_1s_next_step_applies_its_declared_rule(tmp_path, noise0, spearman, low, decision):
    default = (12.2, 12.6, 12.4)
    found = _noise0_found(tmp_path, noise0, default, spearman)
    runs, twins = mech.variant_pairs(mech.VARIANTS[0], found)
    assert sorted(runs) == sorted(twins) == [0, 1, 2]
    out = mech.variant_decision(mech.VARIANTS[0], runs, twins, [_paired_for(runs[0], low)])
    assert out["decision"] == decision, out["text"]
    a, b = np.array(noise0), np.array(default)
    assert out["interval_90"][0] == pytest.approx(difference_interval(a, b, 0.90)[0], abs=0.05)
    assert out["spearman_mean"] == pytest.approx(spearman)  # the untrained record is dropped


def test_rule_1s_next_step_needs_two_seeds_a_side_and_shows_in_the_section(tmp_path) -> None:
    found = _noise0_found(tmp_path, (12.0,), (12.2,), 0.2)
    runs, twins = mech.variant_pairs(mech.VARIANTS[0], found)
    assert mech.variant_decision(mech.VARIANTS[0], runs, twins, [])["decision"] == "not built"
    found = _noise0_found(tmp_path / "three", (12.0, 12.5, 13.0), (12.2, 12.6, 12.4), 0.2)
    runs, _ = mech.variant_pairs(mech.VARIANTS[0], found)
    checks = tmp_path / "checks"
    checks.mkdir()
    (checks / "paired-hopper.json").write_text(json.dumps(_paired_for(runs[0], 0.55)))
    ctx = ReportContext("cpu", tmp_path, found, {}, 10, 0,
                        {mech.CHECKS_DIR: sorted(checks.glob("*.json"))})  # fmt: skip
    section = mech.mechanism_section(ctx)
    assert section.built and section.numbers["noise0"]["decision"] == "adopt"
    assert (
        "| noise 0 − default |" in section.markdown and "| DOMAIN (noise 0) |" in section.markdown
    )
    assert (
        "**Rule 1's next step" in section.markdown
        and "adopt: without input noise" in section.markdown
    )
    assert "DOMAIN, noise 0 `" in section.markdown  # the paired table names the run


def test_the_two_layer_setting_is_read_by_the_same_rule_in_its_own_words(tmp_path) -> None:
    """mechanism-2layers beside mechanism-noise0: each its own table, sentence and numbers, the
    same default runs for both, and neither variant's paired test enters the main rule."""
    layers2 = mech.VARIANTS[1]
    assert layers2.target == "mechanism-2layers" and layers2.prefix == "layers2-domain-"
    found = _noise0_found(tmp_path / "n0", (12.0, 12.5, 13.0), (12.2, 12.6, 12.4), 0.02)
    deep = _noise0_found(tmp_path / "l2", (12.3, 12.9, 12.5), (12.2, 12.6, 12.4), 0.2, layers2)
    found[layers2.target] = deep[layers2.target]
    runs, twins = mech.variant_pairs(layers2, found)
    assert sorted(runs) == sorted(twins) == [0, 1, 2]
    assert all(r.manifest["node"].startswith("layers2-") for r in runs.values())
    checks = tmp_path / "checks"
    checks.mkdir()
    (checks / "paired-hopper-2layers.json").write_text(json.dumps(_paired_for(runs[0], 0.55)))
    ctx = ReportContext("cpu", tmp_path, found, {}, 10, 0,
                        {mech.CHECKS_DIR: sorted(checks.glob("*.json"))})  # fmt: skip
    section = mech.mechanism_section(ctx)
    assert section.numbers["layers2"]["decision"] == "adopt"
    assert section.numbers["noise0"]["decision"] == "keep: blind"  # no paired test, 0.02
    assert "| 2 layers − default |" in section.markdown
    assert "adopt: with 2-layer discriminators on standardised inputs ℓ sees" in section.markdown
    assert "keep 0.1: the grid's setting did not make ℓ see" in section.markdown
    assert "DOMAIN, 2 layers `" in section.markdown
    assert section.numbers["conclusion"]["rule"] != 2  # the variant's AUC is context only
    from domain_pipe.report.summary import mechanism as summary_of

    said = summary_of(ctx, section)
    assert "rule 1's settings measured with DOMAIN" in said
    assert "noise 0: not adopted (ℓ does not see" in said and "2 layers: the new default" in said


def test_an_empty_section_is_not_built(tmp_path) -> None:
    ctx = ReportContext("cpu", tmp_path, {}, {"mechanism": ["oracle-x"]}, 10, 0)
    section = mech.mechanism_section(ctx)
    assert not section.built and section.numbers["conclusion"]["rule"] == 4


def test_the_poorer_models_run_is_context_beside_the_evidences_models() -> None:
    def probe(role, spearman, key="k"):
        return {"role": role, "dataset": "halfcheetah-medium-replay", "key": key, "score": 6.1,
                "spearman_ell": spearman, "true_error_mean": 6.2, "sigma_model": 1.5}  # fmt: skip

    probes = [probe("DOMAIN (state)", 0.06), probe("DOMAIN (batch)", 0.08),
              probe("DOMAIN, poorer model", 0.11, key="poor")]  # fmt: skip
    paired = [{"run": "poor", "auc": 0.594, "auc_ci_delong": [0.58, 0.609]}]
    note = mech.poorer_model_note(probes, paired)
    assert "Spearman(ℓ, true error) is +0.110 (the evidence's models: +0.060 to +0.080)" in note
    assert "paired AUC 0.594 [0.580, 0.609]" in note
    assert mech.poorer_model_note(probes[:2], paired) == ""
