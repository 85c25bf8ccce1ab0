"""The report from small synthetic artifacts: the paper's numbers exactly as printed, every
figure rendered, every shown number identical in Markdown, LaTeX and results.json, and the
aggregates equal to a direct rliable call."""

from __future__ import annotations

import json
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

from domain_pipe.agents.model_based_config import method_of
from domain_pipe.report import paper_numbers as paper
from domain_pipe.report.figures import save_png
from domain_pipe.report.paper_report import ReportContext, build_report
from domain_pipe.report.table2_sections import paper_selection_note, score_matrices
from domain_pipe.report.tables import from_json, to_latex, to_markdown

REPS = 500
READINGS_REACHED = {"state": 128.0, "action": 128.0, "batch": 12.0, "factored": 90.0}
BEHAVIOUR = {  # datasets' own scores
    "hopper-medium-replay": 21.4,
    "walker2d-medium": 37.0,
    "halfcheetah-medium-replay": 23.0,
}
# the tables the synthetic report writes as LaTeX
TEX_TABLES = {"table2", "rliable", "readings-halfcheetah", "readings", "table5", "table44", "cost"}
# the halfcheetah readings' seed scores: state 10 above batch (sd 1), factored 0.5 above
HALFCHEETAH_READINGS = {
    "state": (50.0, 51.0, 52.0),
    "batch": (40.0, 41.0, 42.0),
    "factored": (40.5, 41.5, 42.5),
}


class FakeStore:
    """Artifacts as the report reads them: stage, key, manifest, file(output), path."""

    def __init__(self, root: Path):
        self.root = root
        self.count = 0

    def artifact(self, stage: str, manifest: dict, files: dict[str, tuple[str, bytes | str]]):
        self.count += 1
        key = f"{self.count:020d}"
        path = self.root / stage / key
        path.mkdir(parents=True)
        outputs = {}
        for name, (rel, data) in files.items():
            (path / rel).write_bytes(data if isinstance(data, bytes) else data.encode())
            outputs[name] = rel
        manifest = {"outputs": outputs, "timing": {"wall_s": 10.0 * self.count}, **manifest}
        return SimpleNamespace(
            stage=stage, key=key, manifest=manifest, path=path, file=lambda n: path / outputs[n]
        )


def _png(path: Path) -> bytes:
    fig = Figure(figsize=(2, 2))
    fig.subplots().plot([0, 1], [0, 1])
    save_png(fig, path)
    return path.read_bytes()


def policy(
    store: FakeStore,
    algo: str,
    dataset: str,
    seed: int,
    score: float,
    model_key: str,
    omega: str | None = None,
):
    env, level = dataset.split("-", 1)
    hidden = [128] * (3 if algo == "combo" else 2)  # COMBO keeps its extra layer
    log = "\n".join(
        json.dumps({"step": s, "normalized_score": score * s / 300, "return_mean": 1.0})
        for s in (100, 200, 300)
    )
    manifest = {
        "params": {
            "seed": seed,
            "method": {
                "algo": algo,
                "omega": omega,
                "total_steps": 300,
                "eval_episodes": 2,
                "sac": {"actor_hidden": hidden, "critic_hidden": hidden},
            },
        },
        "dataset": {
            "env": env,
            "level": level,
            "source": "generated:make-dataset-mujoco/x",
            "behaviour_score": BEHAVIOUR[dataset],
        },
        "metrics": {"final_score": score, "steps": 300},
        "inputs": {"model": {"stage": "fit-model", "key": model_key}},
    }
    return store.artifact("train-policy", manifest, {"eval_log": ("eval.jsonl", log)})


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> tuple[dict, dict]:
    """found (target -> node -> artifact) with every section's artifacts, and what is missing
    (read only by the tests: one set for the module)."""
    tmp_path = tmp_path_factory.mktemp("synthetic")
    store = FakeStore(tmp_path / "store")
    rng = np.random.default_rng(0)
    found: dict[str, dict] = {
        t: {} for t in ("table2", "cost", "fig7", "table5", "table44", "fig4", "fig6", "fig8")
    }
    for dataset in ("hopper-medium-replay", "walker2d-medium"):
        ensemble = {"hidden": [200] * 4, "num_members": 7, "num_elites": 5}
        model = store.artifact("fit-model", {"dataset": {}, "params": {"ensemble": ensemble}}, {})
        found["cost"][f"model-{dataset}"] = model
        for algo, omega, shift in (
            ("domain", None, 10.0),
            ("combo", None, 0.0),
            ("mopo", None, -5.0),
            ("domain", "uniform", 5.0),  # the same-engine ablation
        ):
            for seed in range(3):
                score = 50 + shift + rng.normal()
                ref = policy(store, algo, dataset, seed, score, model.key, omega)
                node = f"t2-{algo}{'-omega-uniform' if omega else ''}-{dataset}-s{seed}"
                for target in ("table2", "cost", "fig7"):
                    found[target][node] = ref
    cells = pd.DataFrame(
        [
            {
                "dataset": "hopper-medium-replay",
                "cql_lambda": lam,
                "rollout_length": h,
                "final_score": 10 * lam + h + 0.25,
                "key": f"k{lam}{h}",
            }
            for lam in (0.1, 0.5, 1.0, 5.0)
            for h in (1, 3, 5, 7)
        ]
    )
    for target in ("table5", "table44"):
        found[target][f"{target}-smoke"] = store.artifact(
            "sweep-table", {}, {"cells_csv": ("cells.csv", cells.to_csv(index=False))}
        )
    errors = (
        "horizon,mean,std,starts\n1,0.01,0.002,20\n3,0.05,0.01,20\n5,0.1,0.02,20\n7,0.2,0.03,20\n"
    )
    found["fig4"]["model-error-hopper-medium"] = store.artifact(
        "eval-model-error",
        {"dataset": {"env": "hopper", "level": "medium"}},
        {"table": ("model_error.csv", errors)},
    )
    png = _png(tmp_path / "p.png")
    claims = {
        a: {"mean_q_accurate_in_distribution_mean": q, "mean_q_accurate_in_distribution_std": 0.5}
        for a, q in (("domain", 19.9), ("combo", 17.2))
    }
    claims.update(
        domain_less_conservative=True,
        model_data_error_inside_mean=0.014,
        model_data_error_outside_mean=0.028,
    )
    found["fig6"]["toy-fig6a"] = store.artifact("plot-toy-data", {}, {"figure": ("a.png", png)})
    found["fig6"]["toy-fig6b"] = store.artifact("plot-toy-model", {}, {"figure": ("b.png", png)})
    found["fig6"]["toy-fig6cd"] = store.artifact(
        "toy-q-analysis",
        {},
        {
            "fig6c": ("c.png", png),
            "fig6d": ("d.png", png),
            "claims": ("claims.json", json.dumps(claims)),
        },
    )
    found["fig8"]["fig8-smoke"] = store.artifact(
        "robustness",
        {},
        {
            "figure_png": ("fig8.png", png),
            "figure_svg": ("fig8.svg", "<svg/>"),
            "table": ("robustness.md", "### hopper\n"),
        },
    )
    found["toy-ablation"] = {
        "toy-ablation": store.artifact(
            "toy-ablation",
            {},
            {
                "runs": ("ablation_runs.csv", "variant,seed\n"),
                "summary": ("ablation.csv", "variant\n"),
                "claims": ("claims.json", "{}"),
                "table": ("ablation.md", "| variant | seeds |\n|---|---|\n| combo | 5 |\n"),
            },
        )
    }
    found["readings-hopper"] = {}
    for at, reached in READINGS_REACHED.items():
        for seed in range(3):
            ref = policy(store, "domain", "hopper-medium-replay", seed, 40.0 + seed, "m")
            ref.manifest["resolved"] = {"omega": "kl", "omega_at": at}
            ref.manifest["metrics"].update(
                penalty_states_effective=reached + seed,
                g_floor_share=0.1,
                true_error_spearman=0.25 if at != "state" else None,
            )
            found["readings-hopper"][f"readings-hopper-medium-replay-{at}-s{seed}"] = ref
    found["readings-halfcheetah"] = {}
    for at, scores in HALFCHEETAH_READINGS.items():
        for seed, score in enumerate(scores):
            ref = policy(store, "domain", "halfcheetah-medium-replay", seed, score, "m")
            ref.manifest["resolved"] = {"omega": "kl", "omega_at": at}
            node = f"readings-halfcheetah-medium-replay-{at}-s{seed}"
            found["readings-halfcheetah"][node] = ref
    found["mechanism"] = {}  # the oracle beside ω uniform and DOMAIN's state reading
    for prefix, scores in (
        ("oracle-hopper-medium-replay", (20.0, 21.0, 22.0)),
        ("t2-domain-omega-uniform-hopper-medium-replay", (14.0, 15.0, 16.0)),
        ("readings-hopper-medium-replay-state", (15.0, 16.0, 18.0)),
    ):
        for seed, score in enumerate(scores):
            ref = policy(store, "domain", "hopper-medium-replay", seed, score, "m")
            found["mechanism"][f"{prefix}-s{seed}"] = ref
    missing = {"table2": ["t2-domain-hopper-medium-s0"], "fig8": []}
    return found, missing


def _report(tmp_path, found, missing, profile="smoke") -> tuple[Path, dict]:
    out = tmp_path / "out"
    out.mkdir()
    return out, build_report(ReportContext(profile, out, found, missing, REPS, 0))


@pytest.fixture(scope="module")
def report(synthetic, tmp_path_factory) -> tuple[Path, dict]:
    """The report of ``synthetic`` (its out dir and results), built once: the tests only read
    it, and each build runs the rliable bootstraps again."""
    found, missing = synthetic
    return _report(tmp_path_factory.mktemp("report"), found, missing)


def _numbers(tree) -> list[float]:
    if isinstance(tree, dict):
        return [x for v in tree.values() for x in _numbers(v)]
    if isinstance(tree, (list, tuple)):
        return [x for v in tree for x in _numbers(v)]
    return [tree] if isinstance(tree, float) else []


def test_results_hold_the_papers_table2_exactly_as_printed(tmp_path):
    _, results = _report(tmp_path, {}, {})
    t2 = results["tables"]["table2"]
    assert t2["paper"]["hopper-medium-replay"]["DOMAIN"] == 102.7
    assert t2["paper"]["walker2d-medium-expert"]["ARMOR"] == 112.2
    assert t2["paper"] == {d: dict(paper.TABLE2[d]) for d in paper.DATASETS}
    assert len(t2["paper"]) == 9 and all(len(row) == 9 for row in t2["paper"].values())
    assert t2["paper_printed_average"] == {
        "DOMAIN": 89.2,
        "ARMOR": 87.6,
        "RAMBO": 83.7,
        "COMBO": 82.0,
        "MOReL": 72.9,
        "MAPLE": 60.4,
        "MOAC": 84.8,
        "IQL": 77.0,
        "GORL": 76.3,
    }
    for method in paper.TABLE2_METHODS:  # recomputed from the printed cells
        expected = np.mean([paper.TABLE2[d][method] for d in paper.DATASETS])
        assert t2["paper_recomputed_average"][method] == pytest.approx(expected, abs=0.005)
    assert results["tables"]["cost"]["paper_recomputed_average"]["COMBO"] == 45057.2
    assert results["tables"]["cost"]["paper_printed_average"]["COMBO"] == 43908.6


def test_table2_says_that_the_papers_domain_cells_are_table5s_best():
    """Every DOMAIN cell of the paper's Table 2 is the best cell of its Table 5 row (e.g.
    hopper-medium-replay 102.7 = λ 0.5, H 5's 102.68), and the report says so."""
    from domain_pipe.report.table2_sections import table2_selected_on_table5

    assert table2_selected_on_table5() == list(paper.TABLE5)
    assert max(paper.TABLE5["hopper-medium-replay"].values()) == 102.68
    assert "in 9 of 9 datasets" in paper_selection_note()


def test_an_empty_store_gives_a_report_of_what_is_not_built(tmp_path):
    """Nothing built: the README is a summary that says so and one "Not built here" list, each
    section with the command that builds it; no all-"missing" tables. The paper's numbers
    stay in results.json and the LaTeX tables."""
    missing = {"table2": ["t2-domain-hopper-medium-s0"], "fig4": ["model-error-hopper-medium"]}
    out, results = _report(tmp_path, {}, missing, profile="cpu")
    text = (out / "README.md").read_text()
    headings = [line for line in text.splitlines() if line.startswith("## ")]
    assert headings == ["## Summary", "## Not built here"], headings
    summary = text.split("## Not built here")[0]
    assert summary.count("\n- ") == 1 and "- Not built here: Table 2; Aggregates (rliable);" in text
    assert "- Table 2: D4RL-style scores: `domain-pipe repro table2 --profile cpu` (1 " in text
    assert "- Fig. 4: cumulative model error: `domain-pipe repro fig4 --profile cpu` (1 " in text
    assert "- Fig. 8: robustness: `domain-pipe repro fig8 --profile cpu`\n" in text
    assert "| hopper-medium |" not in text
    assert results["tables"]["table2"]["ours"]["hopper-medium"]["DOMAIN"]["mean"] is None
    assert results["tables"]["table2"]["paper"]["hopper-medium"]["DOMAIN"] == 70.3
    assert "70.3" in (out / "tables" / "table2.tex").read_text()


def test_every_figure_renders_and_every_number_is_in_both_tables(report):
    out, results = report
    for name in ("fig4", "fig7"):
        assert (out / f"{name}.png").stat().st_size > 5000 and (out / f"{name}.svg").exists()
    for name in ("fig6a", "fig6b", "fig6c", "fig6d", "fig8"):
        assert (out / f"{name}.png").exists()
    assert (out / "ablation" / "ablation.md").exists()
    markdown = (out / "README.md").read_text()
    latex = {p.stem: p.read_text() for p in (out / "tables").glob("*.tex")}
    assert set(latex) == TEX_TABLES
    shown_md = {float(x) for x in re.findall(r"-?\d+\.\d+", markdown)}
    for section, text in latex.items():
        shown_tex = {float(x) for x in re.findall(r"-?\d+\.\d+", text)}
        for value in _numbers(results["tables"][section]):
            assert value in shown_md, (section, value)
            assert value in shown_tex, (section, value)
    assert "Generated data is not D4RL data" in markdown
    assert paper_selection_note() in markdown
    assert "higher than COMBO's: holds" in markdown and "0.0140 inside, 0.0280 outside" in markdown
    assert results["tables"]["table2"]["ours"]["hopper-medium-replay"]["DOMAIN"]["seeds"] == 3


def test_table2_has_the_behaviour_score_sample_stds_and_a_verdict_per_dataset(report):
    out, results = report
    text = (out / "README.md").read_text()
    table = results["tables"]["table2"]
    assert table["behaviour"]["hopper-medium-replay"] == 21.4
    assert table["behaviour"]["hopper-medium"] is None  # no runs there
    runs = results["extra"]["table2"]["runs"]
    combo = [runs[f"hopper-medium-replay/combo/s{s}"]["score"] for s in range(3)]
    cell = table["ours"]["hopper-medium-replay"]["COMBO"]
    assert cell["std"] == round(float(np.std(combo, ddof=1)), 1) and cell["seeds"] == 3
    # DOMAIN is 10 above COMBO and 5 above DOMAIN, ω uniform, with noise of std 1
    verdicts = results["extra"]["table2"]["verdicts"]["hopper-medium-replay"]
    # and 15 above MOPO: each rival gets its verdict, the family's rule and size said
    assert {v["verdict"] for v in verdicts.values()} == {"holds"} and len(verdicts) == 3
    assert {v["verdict_alone"] for v in verdicts.values()} == {"holds"}
    # 3 rivals and 4 methods against the data's mean on each of 2 datasets: one family
    assert results["extra"]["table2"]["family"] == 14
    assert (
        "14 comparisons read as one family: Holm's rule at a family-wise 5 %; each interval is "
        "its own 95 %" in text
    )
    assert verdicts["COMBO"]["low"] > 5 and verdicts["COMBO"]["seeds"] == [3, 3]
    assert (
        "- **hopper-medium-replay** (data's mean 21.4), 3 DOMAIN seeds: DOMAIN scores above COMBO"
        in text
    )
    assert "| hopper-medium-replay | generated, 300 steps | 21.4 |" in text


def test_table2_says_our_sizes_beside_the_papers(report):
    """Each method's networks from its runs' params, the ensemble from their models' records,
    and the paper's sizes beside them."""
    out, _ = report
    text = (out / "README.md").read_text()
    assert (
        "Sizes: ours networks (hidden layers of the actor and of each critic) COMBO 3 × 128, "
        "DOMAIN 2 × 128, DOMAIN, ω uniform 2 × 128, MOPO 2 × 128; ensemble 7 × (4 × 200), 5 "
        "elites; policies trained at fp32. The paper's: networks 2 × 256 (COMBO, as published, "
        "3 × 256), ensemble 7 × (4 × 200), 5 elites." in text
    ), text


def test_the_sizes_sentence_says_each_precision_the_runs_trained_at() -> None:
    from types import SimpleNamespace as NS

    from domain_pipe.report.table2_sections import sizes_sentence

    def run(algo: str, precision: str | None):
        params = {"method": {"algo": algo, "sac": {"actor_hidden": [8], "critic_hidden": [8]}}}
        if precision:
            params["precision"] = precision
        manifest = {"params": params, "inputs": {"model": {"key": "m"}}}
        return NS(stage="train-policy", manifest=manifest)

    bf16 = sizes_sentence([run("mopo", "bf16"), run("combo", "bf16")], {})
    assert "; policies trained at bf16 (bf16: the matmuls under autocast;" in bf16
    mixed = sizes_sentence([run("mopo", "bf16"), run("combo", None)], {})  # old: no field
    assert "policies trained at bf16 / fp32 (bf16:" in mixed
    assert "trained at fp32. The paper's" in sizes_sentence([run("mopo", "fp32")], {})


def test_the_readings_table_shows_each_readings_diagnostics_over_its_seeds(report):
    out, results = report
    readings = results["tables"]["readings"]
    assert list(readings) == ["state", "action", "batch", "factored"]
    assert readings["batch"]["seeds"] == 3
    assert readings["batch"]["penalty_states_effective"] == {"mean": 13.0, "std": 1.0}
    assert readings["state"]["true_error_spearman"] == {"mean": None, "std": None}  # unlogged
    text = (out / "README.md").read_text()
    assert "| batch | 3 | 41.000 ± 1.000 | 13.000 ± 1.000 | 0.100 ± 0.000 | 0.250 ± 0.000 |" in text


def test_each_reading_is_compared_with_the_batch_default_by_welchs_interval(report):
    """The halfcheetah readings: state 10 above batch (sd 1 a side, 3 seeds) holds, factored
    0.5 above is inconclusive; batch is not compared with itself."""
    from scipy import stats as scipy_stats

    out, results = report
    readings = results["tables"]["readings-halfcheetah"]
    assert list(readings) == ["state", "batch", "factored"]
    assert readings["batch"]["beside_batch"] is None
    state, factored = readings["state"]["beside_batch"], readings["factored"]["beside_batch"]
    welch = scipy_stats.ttest_ind(
        HALFCHEETAH_READINGS["factored"], HALFCHEETAH_READINGS["batch"], equal_var=False
    ).confidence_interval(0.95)
    assert (factored["low"], factored["high"]) == (round(welch.low, 1), round(welch.high, 1))
    assert factored["verdict"] == "inconclusive" and factored["difference"] == 0.5
    assert state["verdict"] == "holds" and state["difference"] == 10.0 and state["seeds"] == [3, 3]
    text = (out / "README.md").read_text()
    assert "## Penalty readings on halfcheetah-medium-replay" in text
    assert "| state | 3 | 51.000 ± 1.000 |" in text and "| above batch |" in text
    assert "| inconclusive |" in text and "| the default |" in text
    assert "supports: 2 comparisons read as one family: Holm's rule at a family-wise 5 %" in text
    assert state["verdict_alone"] == "holds" and factored["verdict_alone"] == "inconclusive"
    assert "supports: 3 comparisons read as one family" in text  # hopper's 3 beside batch
    assert "**The dataset's pick (docs/design.md §6.4e's rule):** state (state above batch" in text
    # hopper's readings tie with batch: every one is a candidate, state the cheapest; both pick
    # state, so the rule's default is state
    assert results["extra"]["readings"]["default"]["reading"] == "state"
    assert "by the rule it replaces batch" in text


def _reading_numbers(seeds=3, **verdicts):
    """A readings section's numbers: batch and each reading with ``seeds`` seeds and the family's
    verdict against batch (None: not compared)."""
    cells = {"batch": {"seeds": seeds, "beside_batch": None}}
    for reading, v in verdicts.items():
        cells[reading] = {"seeds": seeds, "beside_batch": {"verdict": v} if v else None}
    return cells


def test_a_dataset_picks_by_the_declared_rule():
    """§6.4e: above batch under the family → the cheapest of those; none above → the cheapest
    of batch and every reading not shown below; fewer than 3 seeds a side → no pick."""
    from domain_pipe.report.readings_sections import reading_pick

    assert reading_pick(_reading_numbers(state=None))["pick"] is None  # not compared yet
    assert reading_pick(_reading_numbers(seeds=2, state="holds"))["pick"] is None  # 3 seeds a side
    tie = reading_pick(_reading_numbers(state="inconclusive", factored="inconclusive"))
    assert tie["pick"] == "state" and tie["candidates"] == ["batch", "state", "factored"]
    below = reading_pick(_reading_numbers(state="does not hold", factored="inconclusive"))
    assert below["pick"] == "batch" and "state below it" in below["text"]
    above = reading_pick(_reading_numbers(state="inconclusive", action="holds", factored="holds"))
    assert above["pick"] == "action" and above["candidates"] == ["action", "factored"]
    # action costs batch's per update (82.4 vs 82.5 ms): the tie goes to the code's default
    assert (
        reading_pick(_reading_numbers(action="inconclusive", state="does not hold"))["pick"]
        == "batch"
    )


def test_the_default_is_what_every_dataset_picks_then_the_majority_then_the_cheaper():
    from domain_pipe.report.readings_sections import default_reading

    def picks(*chosen):
        return {f"readings-d{i}": {"pick": r} for i, r in enumerate(chosen)}

    assert default_reading(picks("state", "state"))["reading"] == "state"
    assert default_reading(picks("state", "batch"))["reading"] == "state"  # tie: the cheaper
    assert default_reading(picks("factored", "factored", "state"))["reading"] == "factored"
    undecided = default_reading(picks("state", None))
    assert undecided["reading"] is None and "the code's default stays batch" in undecided["text"]
    kept = default_reading(picks("batch", "batch"))
    assert "it stays the code's default" in kept["text"]


def test_the_build_time_sums_each_stage_kinds_artifacts_once(synthetic, report):
    out, results = report
    found, _ = synthetic
    build = results["extra"]["cost"]["build_time"]
    refs = {(r.stage, r.key): r for r in found["cost"].values()}  # a run may sit in many nodes
    walls = [r.manifest["timing"]["wall_s"] for r in refs.values()]
    policies = [r.manifest["timing"]["wall_s"] for (s, _), r in refs.items() if s == "train-policy"]
    assert build["train-policy"] == {
        "artifacts": 24,
        "total_s": round(sum(policies), 1),
        "mean_s": round(sum(policies) / 24, 1),
    }
    assert build["fit-model"]["artifacts"] == 2
    assert build["all"] == {"artifacts": 26, "total_s": round(sum(walls), 1), "mean_s": None}
    text = (out / "README.md").read_text()
    hours = sum(policies) / 3600
    assert f"| train-policy | 24 | {hours:.2f} | {sum(policies) / 24 / 60:.1f} |" in text


def test_the_evidence_build_counts_each_artifact_once_against_its_budget(tmp_path):
    """The cost section's evidence table: core time per stage kind over the evidence target's
    distinct artifacts, how many are built and missing, the total against 12 core-hours."""
    store = FakeStore(tmp_path / "store")
    model = store.artifact("fit-model", {"dataset": {}, "params": {}}, {})
    run = policy(store, "domain", "hopper-medium-replay", 0, 30.0, model.key)
    model.manifest["timing"]["wall_s"], run.manifest["timing"]["wall_s"] = 1800.0, 5400.0
    found = {"evidence": {"model-s0": model, "t2-domain-s0": run, "readings-batch-s0": run}}
    missing = {"evidence": ["t2-combo-s0", "t2-mopo-s0"]}
    _, results = _report(tmp_path, found, missing, profile="cpu")
    evidence = results["extra"]["cost"]["evidence_build"]
    assert evidence["built"] == 2 and evidence["missing"] == 2
    assert evidence["total_h"] == 2.0 and evidence["budget_h"] == 12.0
    assert evidence["stages"]["train-policy"]["artifacts"] == 1
    text = (tmp_path / "out" / "README.md").read_text()
    assert "2 of its 4 artifacts built, the 2 missing not counted; **2.00 core-hours**" in text
    assert "`domain-pipe repro evidence --profile cpu`" in text
    assert results["printed"]["evidence_build_time"]["rows"][-1][0] == "all"
    (tmp_path / "empty").mkdir()
    _, none_built = _report(tmp_path / "empty", {}, missing, profile="cpu")
    assert none_built["extra"]["cost"]["evidence_build"] is None


def test_a_dataset_verdict_is_inconclusive_when_the_interval_covers_0():
    from domain_pipe.report.table2_sections import dataset_verdicts, verdict_sentences

    rows = [
        {"dataset": "hopper-medium", "method": method, "seed": seed, "score": score}
        for method, scores in (("domain", [40.0, 60.0, 50.0]), ("combo", [45.0, 55.0, 52.0]))
        for seed, score in enumerate(scores)
    ]
    rows.append({"dataset": "walker2d-medium", "method": "domain", "seed": 0, "score": 1.0})
    verdicts = dataset_verdicts(pd.DataFrame(rows))
    assert set(verdicts) == {"hopper-medium"}  # one seed and no COMBO: no verdict
    assert verdicts["hopper-medium"]["COMBO"]["verdict"] == "inconclusive"
    (sentence,) = verdict_sentences(verdicts, {"hopper-medium": 44.1})
    assert "against COMBO inconclusive (-0.7, 95 % interval [" in sentence
    assert "covers 0)" in sentence and "(data's mean 44.1)" in sentence


def test_each_method_is_judged_against_its_datas_behaviour_score(report):
    """The synthetic runs score about 50 + shift on data whose behaviour score is 21.4:
    every method scores above it, with its one-sample interval, and the sentence says so."""
    out, results = report
    beyond = results["extra"]["table2"]["behaviour_verdicts"]["hopper-medium-replay"]
    assert set(beyond) == {"DOMAIN", "COMBO", "MOPO", "DOMAIN, ω uniform"}
    assert all(v["verdict"] == "holds" and v["seeds"] == 3 for v in beyond.values())
    runs = results["extra"]["table2"]["runs"]
    mopo = [runs[f"hopper-medium-replay/mopo/s{s}"]["score"] - 21.4 for s in range(3)]
    assert beyond["MOPO"]["difference"] == round(float(np.mean(mopo)), 1)
    text = (out / "README.md").read_text()
    assert (
        "- **hopper-medium-replay** (data's mean 21.4): DOMAIN scores above the data's mean "
        "episode score (" in text
    )
    assert "behaviour policy" not in text.split("## Table 2")[1].split("\n## ")[0]


def test_a_method_near_its_behaviour_score_is_inconclusive_and_one_below_says_so():
    from domain_pipe.report.table2_sections import behaviour_sentences, behaviour_verdicts

    rows = [
        {"dataset": "hopper-medium", "method": method, "seed": seed, "score": score}
        for method, scores in (("mopo", [43.0, 46.0, 44.0]), ("combo", [20.0, 21.0, 22.0]))
        for seed, score in enumerate(scores)
    ]
    verdicts = behaviour_verdicts(pd.DataFrame(rows), {"hopper-medium": 44.0})
    assert verdicts["hopper-medium"]["MOPO"]["verdict"] == "inconclusive"
    assert verdicts["hopper-medium"]["COMBO"]["verdict"] == "does not hold"
    assert behaviour_verdicts(pd.DataFrame(rows), {"hopper-medium": None}) == {}
    (sentence,) = behaviour_sentences(verdicts, {"hopper-medium": 44.0})
    assert "MOPO inconclusive against the data's mean (+0.3, 95 % interval [" in sentence
    assert "COMBO scores below the data's mean (-23.0" in sentence


# DOMAIN against COMBO: p between 0.05 / 3 and 0.05 (near test_stats' marginal pair), shifted
# so that DOMAIN's mean is the data's (21.4); MOPO far below both
MARGINAL = {
    "domain": (20.5, 21.5, 22.5, 21.5, 21.0),
    "combo": (19.3, 20.3, 21.3, 19.8, 19.3),
    "mopo": (0.0, 0.1, -0.1, 0.2, -0.2),
}


def test_table2s_comparisons_are_one_holm_family(tmp_path):
    """DOMAIN − MOPO is clear and holds; DOMAIN − COMBO excludes 0 at its own 95 % (so
    ``verdict_alone`` holds) but misses its Holm bound in the section's family of 5 (2 rivals,
    3 methods against the data's mean), so its verdict is inconclusive and the sentence says
    why; the lead-in names Holm and the family's size, and so does the summary."""
    from domain_pipe.report.stats import difference_p_value

    store = FakeStore(tmp_path / "store")
    found = {"table2": {}}
    for algo, scores in MARGINAL.items():
        for seed, score in enumerate(scores):
            ref = policy(store, algo, "hopper-medium-replay", seed, score, "m")
            found["table2"][f"t2-{algo}-hopper-medium-replay-s{seed}"] = ref
    p = difference_p_value(np.array(MARGINAL["domain"]), np.array(MARGINAL["combo"]))
    assert 0.05 / 3 < p < 0.05  # Holm's third bound in a family of 5 is 0.05 / 3
    out, results = _report(tmp_path, found, {}, profile="cpu")
    extra = results["extra"]["table2"]
    rivals, beyond = extra["verdicts"]["hopper-medium-replay"], extra["behaviour_verdicts"]
    assert extra["family"] == 5
    assert rivals["MOPO"]["verdict"] == rivals["MOPO"]["verdict_alone"] == "holds"
    assert rivals["COMBO"]["verdict_alone"] == "holds" and rivals["COMBO"]["low"] > 0
    assert rivals["COMBO"]["verdict"] == "inconclusive"
    data = beyond["hopper-medium-replay"]  # COMBO 1.4 below the data's mean: p about 0.02
    assert data["COMBO"]["verdict_alone"] == "does not hold"
    assert data["COMBO"]["verdict"] == "inconclusive"
    assert data["MOPO"]["verdict"] == "does not hold"
    assert data["DOMAIN"]["verdict"] == "inconclusive"
    text = (out / "README.md").read_text()
    assert (
        "5 comparisons read as one family: Holm's rule at a family-wise 5 %; each interval is "
        "its own 95 %" in text
    )
    assert (
        f"against COMBO inconclusive (+1.4, 95 % interval [{rivals['COMBO']['low']:+.1f}, "
        f"{rivals['COMBO']['high']:+.1f}]; above 0 alone, not under Holm)" in text
    )
    assert "DOMAIN scores above MOPO (+21.4, 95 % interval [" in text
    assert "COMBO inconclusive against the data's mean (-1.4, 95 % interval [" in text
    assert "5 seeds; below 0 alone, not under Holm)" in text
    summary = next(line for line in text.splitlines() if line.startswith("- **Table 2**: "))
    assert "verdicts by Holm over the section's 5 comparisons at a family-wise 5 %" in summary
    assert "above in 1 (MOPO on hopper-medium-replay)" in summary
    assert (
        "inconclusive in 1 (COMBO on hopper-medium-replay above 0 alone, not under Holm)" in summary
    )


def test_the_aggregates_are_labelled_descriptive_and_carry_no_verdict(report):
    """The rliable intervals (a percentile bootstrap at 3 seeds, coverage untested) say so in
    the table's note and the summary, and no verdict word is read from them."""
    out, results = report
    text = (out / "README.md").read_text()
    caveat = "a percentile bootstrap at 3 seeds, coverage not tested; no verdict rests on it"
    section = text.split("## Aggregates (rliable)")[1].split("\n## ")[0]
    assert f"Descriptive: {caveat}." in section
    assert results["printed"]["rliable"]["header"][2] == "95% interval (descriptive)"
    summary = next(line for line in text.splitlines() if line.startswith("- **Aggregates"))
    assert f"(descriptive: {caveat})" in summary
    for word in ("holds", "does not hold", "inconclusive", "above", "below"):
        assert word not in summary and word not in section, word


def test_fig7_is_drawn_on_0_to_100_with_n_missing_panels_and_the_budget(synthetic):
    """Scores of 0–55 on 2 of 9 datasets: every panel spans 0–100, the 7 others say "missing",
    each line names its n = 3 seeds with a band, the behaviour data's score is a flat line, and
    the title carries profile and budget."""
    from domain_pipe.report.figure_sections import fig7_figure

    found, _ = synthetic
    fig = fig7_figure(found["fig7"], "smoke")
    panels = fig.axes
    assert len(panels) == 9
    for ax in panels:
        low, high = ax.get_ylim()
        assert low <= 0 and high >= 100, ax.get_title()
    drawn = [ax for ax in panels if ax.get_legend() is not None]
    assert sorted(ax.get_title() for ax in drawn) == ["hopper-medium-replay", "walker2d-medium"]
    for ax in drawn:
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert labels == [
            "DOMAIN (n=3)",
            "COMBO (n=3)",
            "MOPO (n=3)",
            "DOMAIN, ω uniform (n=3)",
            f"behaviour data ({BEHAVIOUR[ax.get_title()]:.1f})",
        ]
        assert len(ax.collections) == 4  # one band per method
        assert ax.lines[-1].get_ydata()[0] == BEHAVIOUR[ax.get_title()]  # dashed, flat
    missing = [ax for ax in panels if ax not in drawn]
    assert all([t.get_text() for t in ax.texts] == ["missing"] for ax in missing)
    title = fig.texts[0].get_text()
    assert "profile smoke · 300 steps · seeds 0,1,2 · 2 episodes per evaluation" in title


def test_fig7_of_the_datasets_that_ran_is_one_row_with_a_colour_per_method(synthetic, report):
    """The README's picture: only the panels with runs, in a row; a method keeps its colour in
    every panel (matplotlib's cycle would colour by plotting order); the full figure's link
    counts its empty panels."""
    from domain_pipe.report.figure_sections import fig7_figure

    found, _ = synthetic
    datasets = ["hopper-medium-replay", "walker2d-medium"]
    runs = {n: r for n, r in found["fig7"].items() if n != "t2-domain-walker2d-medium-s0"}
    fig = fig7_figure(runs, "smoke", datasets)
    assert [ax.get_title() for ax in fig.axes] == datasets
    assert fig.axes[0].get_position().y0 == fig.axes[1].get_position().y0  # one row
    colours = [{ln.get_label(): ln.get_color() for ln in ax.lines} for ax in fig.axes]
    assert colours[0]["COMBO (n=3)"] == colours[1]["COMBO (n=3)"]
    assert colours[0]["DOMAIN (n=3)"] == colours[1]["DOMAIN (n=2)"]
    out, results = report
    assert (out / "fig7-ran.png").stat().st_size > 5000
    text = (out / "README.md").read_text()
    section = text[text.index("## Fig. 7") :].split("\n## ")[0]
    assert section.startswith("## Fig. 7: learning curves\n\n![Fig. 7, the datasets with runs]"
                              "(fig7-ran.png)")  # fmt: skip
    ran = results["extra"]["fig7"]["datasets"]
    assert f"[fig7.png](fig7.png) ({9 - len(ran)} of its 9 panels empty, no runs)" in section


def test_results_print_each_table_as_the_readme_and_its_tex_file_show_it(report):
    out, results = report
    markdown = (out / "README.md").read_text()
    printed = results["printed"]
    # without .tex: the build time, the toy's Q table and the mechanism section's tables
    assert set(printed) == TEX_TABLES | {
        "build_time",
        "fig6_q",
        "mechanism-oracle",
        "mechanism-probe",
    }
    for key, data in printed.items():
        table = from_json(data)
        assert to_markdown(table) in markdown, key
        tex = out / "tables" / f"{key}.tex"
        assert tex.exists() == table.tex, key
        if table.tex:
            assert tex.read_text() == to_latex(table), key
    assert printed["table2"]["rows"][4][:2] == ["hopper-medium-replay", "generated, 300 steps"]


def _direct(scores: dict, aggregate):
    """rliable's own call, seeded as its bootstraps need (numpy's global RNG, see stats.py)."""
    from rliable import library

    np.random.seed(0)
    return library.get_interval_estimates(
        scores, aggregate, reps=REPS, random_state=np.random.RandomState(0)
    )


def test_the_aggregates_equal_a_direct_rliable_call(synthetic, report):
    from rliable import metrics

    found, _ = synthetic
    _, results = report
    runs = pd.DataFrame(
        [
            {
                "dataset": f"{r.manifest['dataset']['env']}-{r.manifest['dataset']['level']}",
                "method": method_of(r.manifest["params"]["method"]),
                "seed": r.manifest["params"]["seed"],
                "score": r.manifest["metrics"]["final_score"],
            }
            for r in found["table2"].values()
        ]
    )
    matrices, tasks = score_matrices(runs)
    assert set(tasks) == {"hopper-medium-replay", "walker2d-medium"}
    assert matrices["DOMAIN"].shape == (3, 2)
    point, interval = _direct(matrices, lambda x: np.array([metrics.aggregate_iqm(x)]))
    iqm = results["tables"]["rliable"]["iqm"]
    for method in ("DOMAIN", "COMBO", "MOPO", "DOMAIN, ω uniform"):
        assert iqm[method]["iqm"] == round(float(point[method][0]), 1)
        assert iqm[method]["low"] == round(float(interval[method][0, 0]), 1)
        assert iqm[method]["high"] == round(float(interval[method][1, 0]), 1)
    pair = {"pair": (matrices["DOMAIN"], matrices["COMBO"])}
    p_point, p_interval = _direct(pair, metrics.probability_of_improvement)
    poi = results["tables"]["rliable"]["p_domain_over_combo"]
    assert poi["p"] == round(float(np.ravel(p_point["pair"])[0]), 2) == 1.0  # shifted by 10
    assert poi["low"] == round(float(np.ravel(p_interval["pair"][0])[0]), 2)
    assert iqm["DOMAIN"]["low"] > iqm["COMBO"]["high"]  # the known answer: DOMAIN ≈ COMBO + 10
    assert results["tables"]["rliable"]["p_domain_over_mopo"]["p"] == 1.0  # DOMAIN ≈ MOPO + 15
    ablation = results["tables"]["rliable"]["p_domain_over_omega_uniform"]
    assert ablation["p"] == 1.0  # DOMAIN ≈ its ω-uniform ablation + 5


def test_the_intervals_are_reproducible_and_leave_numpys_global_rng_alone():
    from domain_pipe.report.stats import iqm_intervals

    scores = {"A": np.arange(12.0).reshape(4, 3), "B": np.arange(12.0).reshape(4, 3) ** 1.5}
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    first, second = iqm_intervals(scores, 200, 7), iqm_intervals(scores, 200, 7)
    assert first == second
    assert (np.random.get_state()[1] == before).all()


def test_the_summary_comes_first_a_sentence_per_built_section_from_its_numbers(report):
    """The README opens with a summary: one bullet per section with something built, its
    finding computed from the section's numbers with the runs' budget and seeds; the sections
    with nothing built in one bullet, and at the end one list with the command of each."""
    out, results = report
    text = (out / "README.md").read_text()
    headings = [line for line in text.splitlines() if line.startswith("## ")]
    assert headings[0] == "## Summary" and headings[-1] == "## Not built here", headings
    summary = text.split("## Summary\n\n")[1].split("\n\n")[0].splitlines()
    assert all(line.startswith("- ") for line in summary) and len(summary) <= 13, summary
    shown = headings[1:-1]
    assert len(summary) == len(shown), (summary, shown)  # every section built here but none
    table2 = next(line for line in summary if line.startswith("- **Table 2**: "))
    domain = results["tables"]["table2"]["ours"]["hopper-medium-replay"]["DOMAIN"]["mean"]
    assert "DOMAIN scores " in table2 and f"{domain:.1f} on hopper-medium-replay" in table2
    assert "profile smoke · 300 steps · seeds 0,1,2" in table2
    verdicts = results["extra"]["table2"]["verdicts"]
    assert f"of {sum(map(len, verdicts.values()))} comparisons" in table2
    fig6 = next(line for line in summary if line.startswith("- **Fig. 6"))
    assert "(19.90 vs 17.20): holds" in fig6
    cost = next(line for line in summary if line.startswith("- **Cost"))
    ratio = results["tables"]["cost"]["ratio_domain_combo"]
    assert f"DOMAIN / COMBO wall time {ratio['ours']:.2f} over walker2d, hopper" in cost
    # the one target still missing a node is named with its command after the sections
    tail = text.split("## Not built here\n\n")[1]
    assert "table2 1 artifact(s), `domain-pipe repro table2 --profile smoke`" in tail


def test_the_cost_ratio_is_over_the_envs_where_both_methods_have_runs(report):
    """Our DOMAIN / COMBO row divides the methods' means over the envs where both ran (walker2d
    and hopper here; halfcheetah has none), named in its cell, though our averages (over every
    env) are missing."""
    _, results = report
    cost = results["tables"]["cost"]
    ours = cost["ours"]
    envs = cost["ratio_domain_combo"]["ours_envs"]
    assert envs == ["walker2d", "hopper"] and ours["DOMAIN"]["average"] is None
    expected = np.mean([ours["DOMAIN"][e] for e in envs]) / np.mean(
        [ours["COMBO"][e] for e in envs]
    )
    assert cost["ratio_domain_combo"]["ours"] == round(expected, 2)
    row = next(r for r in results["printed"]["cost"]["rows"] if r[0] == "DOMAIN / COMBO")
    assert f"{expected:.2f} (over walker2d, hopper)" in row
