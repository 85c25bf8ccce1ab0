"""Table 2's policy-level references (issue 44 item 2): BC's row (mean ± sd over its seeds) and
the medium policy's (one evaluation, a known value), each compared with every method by name,
in the section's one Holm family."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

from domain_pipe.report.section import ReportContext
from domain_pipe.report.table2_sections import table2_section

DATASET = "hopper-medium-replay"
BEHAVIOUR = {"medium_eval_score": 60.0, "sac": "sackey"}


def _ref(stage, key, manifest):
    return SimpleNamespace(
        stage=stage,
        key=key,
        manifest=manifest,
        path=None,
        file=lambda name: Path("/nonexistent") / name,
    )


def _data() -> dict:
    return {
        "env": "hopper",
        "level": "medium-replay",
        "source": "generated:hopper-medium-replay",
        "behaviour_score": 20.0,
        "behaviour": dict(BEHAVIOUR),
    }


def _policy(algo, seed, score):
    hidden = [64, 64]
    return _ref(
        "train-policy",
        f"{algo}{seed}",
        {
            "params": {
                "seed": seed,
                "method": {"algo": algo, "sac": {"actor_hidden": hidden, "critic_hidden": hidden}},
            },
            "dataset": _data(),
            "metrics": {"final_score": score, "steps": 300},
            "inputs": {"model": {"stage": "fit-model", "key": "m"}},
        },
    )


def _bc(seed, score):
    return _ref(
        "train-bc",
        f"bc{seed}",
        {"params": {"seed": seed}, "dataset": _data(), "metrics": {"final_score": score}},
    )


# DOMAIN far above BC and the medium policy; COMBO within BC's spread and below the medium policy
SCORES = {"domain": (90.0, 91.0, 92.0), "combo": (39.0, 41.0, 40.5), "mopo": (10.0, 11.0, 12.0)}
BC_SCORES = (40.0, 42.0, 41.0)


def _context(with_bc: bool = True, with_sac: bool = True) -> ReportContext:
    found: dict = {"table2": {}, "references": {}, "cost": {}}
    for algo, scores in SCORES.items():
        for seed, score in enumerate(scores):
            found["table2"][f"t2-{algo}-{DATASET}-s{seed}"] = _policy(algo, seed, score)
    if with_bc:
        for seed, score in enumerate(BC_SCORES):
            found["references"][f"ref-bc-{DATASET}-s{seed}"] = _bc(seed, score)
    if with_sac:
        sac = _ref("train-sac-online", "sackey", {"params": {"online": {"eval_episodes": 5}}})
        found["cost"]["sac-hopper"] = sac
    missing = {} if with_bc else {"references": [f"references/ref-bc-{DATASET}-s0"]}
    return ReportContext("cpu", None, found, missing, 100, 0)


def test_table2_has_a_bc_and_a_medium_policy_column_per_dataset():
    section = table2_section(_context())
    (table,) = section.tables
    row = next(r for r in table.rows if r[0] == DATASET)
    bc = table.header.index("BC (ours, same data and steps)")
    medium = table.header.index("medium policy (its SAC run's evaluation)")
    assert row[bc] == "41.0 ± 1.0 (3)"
    assert row[medium] == "60.0 (5 episodes)"
    refs = section.numbers["references"][DATASET]
    assert refs["BC"] == {"mean": 41.0, "std": 1.0, "seeds": 3}
    assert refs["medium policy"] == {"score": 60.0, "episodes": 5}
    other = next(r for r in table.rows if r[0] == "walker2d-medium")
    assert other[bc] is None and other[medium] is None  # not built: "missing" when printed


def test_each_method_is_compared_with_each_reference_by_name_in_one_family():
    section = table2_section(_context())
    against = section.extra["reference_verdicts"][DATASET]
    assert set(against) == {"DOMAIN", "COMBO", "MOPO"}
    assert against["DOMAIN"]["BC"]["verdict"] == "holds"
    assert against["DOMAIN"]["BC"]["seeds"] == [3, 3]  # Welch: seeds of both sides
    assert against["DOMAIN"]["medium policy"]["verdict"] == "holds"
    assert against["DOMAIN"]["medium policy"]["seeds"] == 3  # one-sample against a known value
    assert against["COMBO"]["BC"]["verdict"] == "inconclusive"
    assert against["COMBO"]["medium policy"]["verdict"] == "does not hold"
    assert against["MOPO"]["BC"]["verdict"] == "does not hold"
    # 2 rivals + 3 against the data's mean + 3 × 2 against the references
    assert section.extra["family"] == 11
    text = section.markdown
    assert "11 comparisons read as one family" in text
    assert "and against the policy references (BC, the medium policy)" in text
    line = next(x for x in text.splitlines() if x.startswith(f"- **{DATASET}** (BC "))
    assert line.startswith(
        f"- **{DATASET}** (BC 41.0 ± 1.0 over 3 seeds; medium policy 60.0, one evaluation of "
        "5 episodes): DOMAIN scores above BC (+50.0, 95 % interval ["
    )
    assert "DOMAIN scores above the medium policy (+31.0" in line
    assert "COMBO inconclusive against BC" in line
    assert "COMBO scores below the medium policy (-19.8" in line
    assert "MOPO scores below BC" in line
    assert "DOMAIN scores above the data's mean episode score" in text
    assert section.extra["bc_runs"][f"{DATASET}/s0"]["score"] == 40.0


def test_without_bc_runs_the_medium_policy_still_enters_and_bc_is_missing():
    section = table2_section(_context(with_bc=False, with_sac=False))
    against = section.extra["reference_verdicts"][DATASET]
    assert all(set(v) == {"medium policy"} for v in against.values())
    assert section.extra["family"] == 2 + 3 + 3
    assert section.numbers["references"][DATASET]["BC"]["mean"] is None
    assert section.numbers["references"][DATASET]["medium policy"]["episodes"] is None
    assert "medium policy 60.0, one evaluation)" in section.markdown
    assert "domain-pipe repro references --profile cpu" in section.markdown
