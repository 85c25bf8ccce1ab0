"""The benchmarks run and report what they promise (their numbers are read by people, not
asserted: speed is never a unit test). The work per update is not a speed, so it is checked.

``bench_update`` runs in process (as ``__main__``, its argv patched)."""

from __future__ import annotations

import json
import runpy
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _bench_in_process(script: str, *args: str, monkeypatch, capsys) -> str:
    """stdout of ``benchmarks/SCRIPT --threads 1 ARGS`` run as ``__main__`` in this process."""
    import torch

    monkeypatch.setattr(sys, "argv", [script, "--threads", "1", *args])
    threads = torch.get_num_threads()
    capsys.readouterr()
    try:
        runpy.run_path(str(REPO / "benchmarks" / script), run_name="__main__")
    finally:
        torch.set_num_threads(threads)
    return capsys.readouterr().out


FP32_ROWS = {"domain", "domain_state", "domain_action", "domain_omega_uniform", "combo", "mopo"}
BF16_ROWS = {"domain_bf16", "combo_bf16", "mopo_bf16"}
STACKED_ROWS = {"domain_seeds5", "combo_seeds5", "mopo_seeds5"}


def test_bench_update_json_times_every_method_and_row_at_the_smoke_sizes(
    monkeypatch, capsys
) -> None:
    """The timed report (smoke sizes only: a bf16 row at the paper's sizes is 16–24× slower on a
    CPU without bf16 units, and the paper sizes' work is pinned by the next test)."""
    out = _bench_in_process(
        "bench_update.py",
        "--json",
        "--quick",
        "--updates",
        "1",
        "--sizes",
        "smoke",
        "--bf16",
        "--stacked",
        monkeypatch=monkeypatch,
        capsys=capsys,
    )
    report = json.loads(out)
    assert report["device"] == "cpu" and report["threads"] == 1 and report["matmul_gflops"] > 0
    assert report["matmul_gflops_bf16"] > 0
    assert set(report["cpu"]) == {"model", "flags"}
    assert set(report["cpu"]["flags"]) <= {"avx512f", "amx_bf16", "avx512_bf16"}
    assert list(report["sizes"]) == ["smoke"]
    smoke = report["sizes"]["smoke"]
    assert smoke["networks"] == {"hidden": 64, "disc_hidden": 64, "ensemble": [64] * 4}
    assert set(smoke["methods"]) == FP32_ROWS | BF16_ROWS | STACKED_ROWS | {"sac_online"}
    for name, row in smoke["methods"].items():
        assert row["updates_per_s"] > 0, name
        assert row["gflops"] == row["gflop_per_update"] * row["updates_per_s"], name
        fraction = row["gflops"] / report["matmul_gflops"]
        assert row["fraction_of_bare_matmul"] == pytest.approx(fraction), name
        assert 0 < row["matmul_share"] <= 1, name
    # at the smoke sizes COMBO keeps its third layer: 3 × 64 against the others' 2 × 64
    methods = smoke["methods"]
    assert (
        methods["combo"]["gflop_per_update"] > methods["domain_omega_uniform"]["gflop_per_update"]
    )


def test_bench_update_flops_only_pins_the_papers_work_per_update(monkeypatch, capsys) -> None:
    """``--flops-only`` times nothing and counts each row's matmul GFLOP (one update each); the
    cpu profile has the paper's networks, so it is not measured twice."""
    out = _bench_in_process(
        "bench_update.py",
        "--json",
        "--flops-only",
        "--sizes",
        "paper,cpu",
        "--stacked",
        monkeypatch=monkeypatch,
        capsys=capsys,
    )
    report = json.loads(out)
    assert report["matmul_gflops"] is None and "matmul_gflops_bf16" not in report
    assert list(report["sizes"]) == ["paper", "cpu"]
    paper = report["sizes"]["paper"]
    assert paper["networks"] == {"hidden": 256, "disc_hidden": 256, "ensemble": [200] * 4}
    if report["sizes"]["cpu"].get("same_as") is None:  # the cpu profile has its own networks
        assert report["sizes"]["cpu"]["networks"] != paper["networks"]
    assert all(set(row) == {"gflop_per_update"} for row in paper["methods"].values())
    # matmul GFLOP per update (FlopCounterMode, forward + backward) at the paper's sizes: the
    # batch reading evaluates g at 20 actions per state, so it adds a 5-elite ensemble forward
    # on 2560 pairs to the state reading's work; COMBO as published values 3×256 critics at 30
    # actions on all 256 rows (COMBO's penalty on DOMAIN's settings: 20 on 128 rows, 2×256).
    # bf16 rows count the same matmuls (not rerun here: emulated bf16 is slow on most CPUs).
    gflop = {name: round(row["gflop_per_update"], 2) for name, row in paper["methods"].items()}
    expected = {
        "domain": 6.48,
        "domain_state": 3.04,
        "domain_action": 6.48,
        "domain_omega_uniform": 2.84,
        "combo": 14.81,
        "mopo": 0.56,
        # 5 seeds as one stack: 5 seeds' matmuls, counted (vmap adds no matmul work)
        "domain_seeds5": 32.41,
        "combo_seeds5": 74.06,
        "mopo_seeds5": 2.82,
        "sac_online": 0.56,  # one SAC update (2×256, as MOPO's) per env step, acting on one state
    }
    bf16 = {name: expected[name.removesuffix("_bf16")] for name in BF16_ROWS}
    assert gflop in (expected, {**expected, **bf16})  # bf16 rows where the CPU has bf16 units


def test_bench_update_reads_a_profiles_sizes_or_a_candidates(tmp_path) -> None:
    """``--sizes`` names the paper's, a stages.yaml profile's (over the paper's defaults), or
    a sizing candidate ``WIDTH/UNITSxLAYERS``, discriminators as wide as the networks."""
    sizes = runpy.run_path(str(REPO / "benchmarks" / "bench_update.py"))["profile_sizes"]
    assert sizes("128/200x4") == {"hidden": 128, "disc_hidden": 128, "ensemble": (200,) * 4}
    assert sizes("paper") == {"hidden": 256, "disc_hidden": 256, "ensemble": (200,) * 4}
    graph = tmp_path / "stages.yaml"
    graph.write_text(
        "stages:\n  train-policy: {params: {p: {method: {sac: {critic_hidden: [64, 64]}}}}}\n"
        "  fit-model: {params: {p: {ensemble: {hidden: [32, 32]}}}}\n"
    )
    assert sizes("p", graph) == {"hidden": 64, "disc_hidden": 256, "ensemble": (32, 32)}


def test_bench_update_times_bf16_only_where_the_cpu_has_bf16_units(monkeypatch) -> None:
    bench = runpy.run_path(str(REPO / "benchmarks" / "bench_update.py"))
    monkeypatch.setitem(bench["parse_args"].__globals__, "cpu_info", lambda: {"flags": []})
    assert not bench["parse_args"]([]).bf16_rows
    assert bench["parse_args"](["--bf16"]).bf16_rows
    assert bench["parse_args"](["--device", "cuda"]).bf16_rows
    flags = {"flags": ["avx512f", "amx_bf16"]}
    monkeypatch.setitem(bench["parse_args"].__globals__, "cpu_info", lambda: flags)
    assert bench["parse_args"]([]).bf16_rows


def test_bench_beside_times_every_row_alone_and_beside_each_load(monkeypatch, capsys) -> None:
    """One run gives each row's ms alone and beside every load (a second process), so the
    ratio is measured side by side; an unknown row is one line."""
    import torch

    threads = torch.get_num_threads()
    argv = ["bench_beside.py", "--sizes", "smoke", "--updates", "1", "--rounds", "1"]
    monkeypatch.setattr(sys, "argv", [*argv, "--beside", "matmul", "--settle", "1", "--json"])
    capsys.readouterr()
    try:
        runpy.run_path(str(REPO / "benchmarks" / "bench_beside.py"), run_name="__main__")
    finally:
        torch.set_num_threads(threads)
    report = json.loads(capsys.readouterr().out)
    rows = {
        f"{m}{p}"
        for p in ("", "-bf16")
        for m in ("domain", "domain-state", "domain-omega-uniform", "combo", "mopo", "matmul")
    }
    assert set(report["alone"]) == rows and list(report["beside"]) == ["matmul"]
    assert set(report["beside"]["matmul"]) == rows
    assert all(ms > 0 for ms in report["alone"].values())
    bench = runpy.run_path(str(REPO / "benchmarks" / "bench_beside.py"))
    with pytest.raises(SystemExit, match="unknown row 'sac'"):
        bench["make_runners"](bench["profile_sizes"]("smoke"), ["sac"])


@pytest.mark.slow  # ~60 s: each of its parts has its fast test (reference, bench, CLI end to end)
def test_gpu_check_quick_on_the_cpu_runs_every_part(tmp_path, monkeypatch) -> None:
    """``gpu_check.py --device cpu --quick`` (what a GPU window runs, small): the reference on
    CPU against CPU is exact, the bench rows are there, the end-to-end run scored, and the JSON
    and the log are written under --out."""
    import torch

    threads = torch.get_num_threads()
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    torch.set_num_threads(1)
    try:
        check = runpy.run_path(str(REPO / "benchmarks" / "gpu_check.py"))
        result = check["main"](["--device", "cpu", "--quick", "--out", str(tmp_path / "out")])
    finally:
        torch.set_num_threads(threads)
    written = json.loads((tmp_path / "out" / "gpu_check.json").read_text())
    assert written == json.loads(json.dumps(result))
    assert "end_to_end" in (tmp_path / "out" / "gpu_check.log").read_text()
    for part in ("reference", "bench", "end_to_end"):
        assert "error" not in result[part], result[part]
    reference = result["reference"]
    assert reference["passed"] and len(reference["cases"]) == 11
    for case in reference["cases"].values():  # the same draws on the same device: bit for bit
        assert case["state"]["max_abs"] == 0 and case["metrics"]["max_abs"] == 0
        assert case["cpu_vs_pinned"]["close"]
    assert {"domain", "combo", "mopo", "domain_seeds5"} <= set(
        result["bench"]["sizes"]["smoke"]["methods"]
    )
    end = result["end_to_end"]
    assert end["steps"] == 200 and end["final_score"] is not None
    assert set(end["wall_s"]) == {"make-dataset", "fit-model", "train-policy", "report"}


def test_verdicts_before_after_recomputes_both_intervals_from_the_runs(tmp_path, capsys) -> None:
    """``verdicts_before_after.py`` on a per-run table: the old percentile bootstrap and
    Welch's interval side by side; a variant whose 2 seeds differ little from the baseline's is
    a claim under the bootstrap and inconclusive under Welch (the audit's failure mode)."""
    import pandas as pd

    config = {"omega_at": "state", "penalty_states": "model", "next_actions": 0}
    runs = pd.DataFrame(
        [
            {
                "variant": v,
                "seed": s,
                "omega": o,
                "cql_lambda": 5.0,
                "backup": "entropy",
                **config,
                "q_accurate": q,
                "selective": sel,
            }  # fmt: skip
            for v, o, values in (
                ("baseline", "uniform", [(16.0, 1.0), (16.2, 1.1)]),
                ("close", "kl", [(16.3, 1.12), (16.5, 1.2)]),
            )
            for s, (q, sel) in enumerate(values)
        ]
    )
    runs.to_csv(tmp_path / "ablation_runs.csv", index=False)
    bench = runpy.run_path(str(REPO / "benchmarks" / "verdicts_before_after.py"))
    found = bench["main"]([str(tmp_path / "ablation_runs.csv")])
    assert [(r["variant"], r["claim"]) for r in found] == [
        ("close", "q_accurate"),
        ("close", "selective"),
    ]
    q = found[0]
    assert q["difference"] == pytest.approx(0.3)
    assert q["bootstrap_verdict"] == "holds" and q["welch_verdict"] == "inconclusive"
    assert q["welch"][0] < q["bootstrap"][0] and q["welch"][1] > q["bootstrap"][1]
    assert "2 comparisons" in capsys.readouterr().out


def _peer_check():
    return runpy.run_path(str(REPO / "benchmarks" / "peer_check.py"))


def test_peer_check_gives_both_sides_kits_suggested_h_and_weight_per_algo_and_dataset() -> None:
    """Kit's side is run_combo.py's or run_mopo.py's defaults with the dataset's suggested H
    and weight; ours gets the same H and weight (the only settings forced on both)."""
    check = _peer_check()
    mopo = check["kit_defaults"]("mopo", "hopper-medium-replay")
    assert mopo == {"rollout_length": 5, "penalty_coef": 2.5, "hidden_dims": (256, 256),
                    "real_ratio": 0.05}  # fmt: skip
    assert check["kit_defaults"]("mopo", "halfcheetah-medium-replay")["penalty_coef"] == 0.5
    assert check["kit_defaults"]("combo", "hopper-medium-replay") == {
        "rollout_length": 5,
        "cql_weight": 0.5,
    }
    settings = check["KitSettings"](
        algo="mopo", dataset="halfcheetah-medium-replay", epoch=3, step_per_epoch=1000,
        eval_episodes=5, **check["kit_defaults"]("mopo", "halfcheetah-medium-replay"),
    )  # fmt: skip
    assert (settings.env, settings.task, settings.steps) == (
        "halfcheetah",
        "halfcheetah-medium-replay-v2",
        3000,
    )
    args = check["parse_args"](["--algo", "mopo", "--dataset", "halfcheetah-medium-replay"])
    assert args.out == Path("docs/peer-check-mopo-halfcheetah-medium-replay.png")


def test_peer_check_at_the_evidences_settings_gives_kit_ours_h_weight_and_rollout_batch(
    monkeypatch,
) -> None:
    """--settings evidence: ours runs with no --set (the evidence's own run, its key the
    graph node's) and Kit gets what ours ran (H, c, rollout batch) with ours's schedule; the
    default (kit) forces Kit's suggested H and c on ours and keeps Kit's 50 000 rollouts."""
    import sys

    check = _peer_check()
    ours_module = sys.modules["peer_check_ours"]
    seen: list[list[str]] = []

    def fake_cli(argv):
        seen.append(argv)
        raise check["CheckError"]("stop here")

    monkeypatch.setattr(ours_module, "run_cli", fake_cli)
    for settings in ("kit", "evidence"):
        args = check["parse_args"](["--algo", "mopo", "--settings", settings])
        with pytest.raises(check["CheckError"]):
            check["run_ours"](args, 0)
    assert "method.mopo_penalty=2.5" in seen[0] and "--set" not in seen[1]
    assert args.out == Path("docs/peer-check-mopo-hopper-medium-replay-evidence.png")

    method = {"total_steps": 16000, "eval_every": 1000, "eval_episodes": 5,
              "rollout_length": 5, "mopo_penalty": 1.0, "rollout_batch": 5000}  # fmt: skip

    def run(seed, **changed):
        return check["OurRun"](seed, "k", False, [], {"method": method | changed}, {}, Path("d"),
                               "dk", {}, None)  # fmt: skip

    evidence = check["kit_settings"](args, [run(0), run(1)])
    assert (evidence.rollout_length, evidence.penalty_coef, evidence.rollout_batch_size) == (
        5,
        1.0,
        5000,
    )
    assert (evidence.epoch, evidence.step_per_epoch, evidence.eval_episodes) == (16, 1000, 5)
    kit = check["kit_settings"](check["parse_args"](["--algo", "mopo"]), [run(0)])
    assert (kit.penalty_coef, kit.rollout_batch_size) == (2.5, 50_000)
    with pytest.raises(check["CheckError"], match="different H, weight or rollout batch"):
        check["kit_settings"](args, [run(0), run(1, mopo_penalty=2.0)])


def test_peer_check_without_a_kit_checkout_is_one_line_and_exit_2(tmp_path, capsys) -> None:
    main = _peer_check()["main"]
    code = main(["--algo", "mopo", "--kit", str(tmp_path / "none"), "--store", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("error: --kit"), err


def _peer_part(check: dict, seeds: list[int], ours: list[float], kit: list[float]) -> dict:
    """A peer-check JSON of one or more seeds: flat curves of 6 evaluations at the given
    scores (so each seed's score, the mean of its last 5, is that score)."""
    from dataclasses import asdict

    settings = check["KitSettings"](
        algo="mopo", dataset="hopper-medium-replay", epoch=6, step_per_epoch=1000,
        eval_episodes=5, **check["kit_defaults"]("mopo", "hopper-medium-replay"),
    )  # fmt: skip

    def curve(score: float) -> list[list[float]]:
        return [[1000 * (i + 1), score + (10.0 if i == 0 else 0.0)] for i in range(6)]

    return {
        "algo": "mopo", "profile": "cpu", "steps": 6000, "eval_every": 1000,
        "eval_episodes": 5, "seeds": seeds,
        "dataset": {"name": "hopper-medium-replay", "key": "k", "source": "generated: x"},
        "ours": {"settings": {"lr": 1}, "runs": [{"seed": s, "curve": curve(x)}
                                                  for s, x in zip(seeds, ours)]},
        "kit": {"commit": "e3ce697", "settings": json.loads(json.dumps(asdict(settings))),
                "runs": [{"seed": s, "curve": curve(x)} for s, x in zip(seeds, kit)]},
        "wall_s": {"total": 1.0},
    }  # fmt: skip


def test_peer_check_merges_seeds_run_apart_into_scores_with_welchs_interval(
    tmp_path, capsys
) -> None:
    """Seeds run in separate processes merge into one check: each seed's score is the mean of
    its last 5 evaluations, ours − Kit gets Welch's interval (here ours [20, 22, 24] vs Kit
    [10, 11, 12]: difference 11, standard error √(5/3), 2.94 dof, half-width 4.16 → ahead),
    and parts that ran other settings, or a seed twice, are refused with one line, exit 2."""
    check = _peer_check()
    parts = [
        _peer_part(check, [0], [20.0], [10.0]),
        _peer_part(check, [1, 2], [22.0, 24.0], [11.0, 12.0]),
    ]
    paths = []
    for i, part in enumerate(parts):
        paths.append(tmp_path / f"part{i}.json")
        paths[-1].write_text(json.dumps(part))
    out = tmp_path / "merged.png"
    assert check["main"](["--merge", *map(str, paths), "--out", str(out)]) == 0
    merged = json.loads(out.with_suffix(".json").read_text())
    final = merged["difference_ours_minus_kit"]["final"]
    assert merged["seeds"] == [0, 1, 2] and out.stat().st_size > 0
    assert final["ours"] == [20.0, 22.0, 24.0] and final["kit"] == [10.0, 11.0, 12.0]
    low, high = final["interval_95"]
    assert final["difference"] == pytest.approx(11.0) and final["reads"] == "ours ahead"
    assert (low, high) == pytest.approx((11.0 - 4.155, 11.0 + 4.155), abs=0.01)
    assert "Welch 95 % interval" in capsys.readouterr().out

    one = _peer_part(check, [0], [20.0], [10.0])
    (tmp_path / "one.json").write_text(json.dumps(one))
    assert check["main"](["--merge", str(tmp_path / "one.json"), "--out", str(out)]) == 0
    assert "no interval (it needs 2 seeds a side)" in capsys.readouterr().out

    moved = _peer_part(check, [4], [20.0], [10.0])
    moved["dataset"]["path"] = "/elsewhere/dataset.hdf5"  # the same data in another store
    (tmp_path / "moved.json").write_text(json.dumps(moved))
    moved_out = ["--out", str(tmp_path / "moved.png")]
    assert check["main"](["--merge", str(paths[0]), str(tmp_path / "moved.json"), *moved_out]) == 0
    other = _peer_part(check, [3], [20.0], [10.0])
    other["kit"]["settings"]["penalty_coef"] = 1.0
    (tmp_path / "other.json").write_text(json.dumps(other))
    rebuilt = _peer_part(check, [5], [20.0], [10.0])
    rebuilt["dataset"]["behaviour_score"] = 11.2  # one key, other bytes (another CPU's build)
    (tmp_path / "rebuilt.json").write_text(json.dumps(rebuilt))
    # other settings; the dataset rebuilt under its key; seed 0 twice
    for bad in (["other.json"], ["rebuilt.json"], ["part0.json"]):
        code = check["main"](["--merge", str(paths[0]), *(str(tmp_path / b) for b in bad)])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and err[0].startswith("error: --merge"), err


def test_sizing_check_reads_candidates_as_nets_and_ensemble_apart() -> None:
    import argparse

    sizing = runpy.run_path(str(REPO / "benchmarks" / "sizing_check.py"))
    c = sizing["parse_candidate"]("n128e64=128x2/64x4")
    assert (c.name, c.nets, c.ensemble) == ("n128e64", (128, 128), (64, 64, 64, 64))
    assert c.label == "n128e64: nets 2 x 128, ensemble 4 x 64"
    for bad in ("n128=128x2", "=128x2/64x4", "n=0x2/64x4", "n=ax2/64x4"):
        with pytest.raises(argparse.ArgumentTypeError):
            sizing["parse_candidate"](bad)
    args = sizing["parse_args"](["--store", "s"])
    assert args.methods == ["mopo", "domain-omega-uniform"]
    assert [c.name for c in args.candidates] == ["paper"]
    assert args.candidates[0].precision == "fp32"
    b = sizing["parse_candidate"]("p16=256x2/200x4:bf16")
    assert (b.precision, b.label) == ("bf16", "p16: nets 2 x 256, ensemble 4 x 200, bf16")
    with pytest.raises(argparse.ArgumentTypeError):
        sizing["parse_candidate"]("p=256x2/200x4:fp16")
    assert sizing["parse_args"](["--store", "s", "--at", "10000,20000"]).at == [10000, 20000]


def test_sizing_checks_score_after_s_steps_is_the_trainers_rule_on_the_first_s_steps() -> None:
    """A shorter run is the first steps of a longer one: its score is the mean of the last 5
    evaluations up to S, none before 5 evaluations."""
    sizing = runpy.run_path(str(REPO / "benchmarks" / "sizing_check.py"))
    curve = [{"step": 1000 * i, "normalized_score": float(i)} for i in range(1, 9)]
    assert sizing["score_at"](curve, 8000) == pytest.approx(6.0)  # (4 + … + 8) / 5
    assert sizing["score_at"](curve, 6500) == pytest.approx(4.0)  # evaluations 2-6
    assert sizing["score_at"](curve, 4000) is None


def test_plot_curves_labels_runs_of_a_bundle_and_refuses_an_unknown_key(tmp_path) -> None:
    main = runpy.run_path(str(REPO / "benchmarks" / "plot_curves.py"))["main"]
    for key, scores in (("aaaa1111", [1.0, 5.0]), ("bbbb2222", [2.0, 3.0])):
        run = tmp_path / "train-policy" / key
        run.mkdir(parents=True)
        lines = [
            json.dumps({"step": 1000 * (i + 1), "normalized_score": s})
            for i, s in enumerate(scores)
        ]
        (run / "eval.jsonl").write_text("\n".join(lines) + "\n")
    out = tmp_path / "fig.png"
    assert (
        main([str(tmp_path), "aaaa=lr 1e-4", "bbbb=lr 1e-3", "--title", "t", "--out", str(out)])
        == 0
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(SystemExit, match="names 0 train-policy runs"):
        main([str(tmp_path), "cccc=x", "--title", "t", "--out", str(out)])
    with pytest.raises(SystemExit, match="give KEY=LABEL"):
        main([str(tmp_path), "aaaa", "--title", "t", "--out", str(out)])


def test_precision_check_compares_each_node_family_built_at_both_precisions(tmp_path, capsys):
    """bf16 − fp32 per node family from bundle records, Welch's interval where both sides have
    2+ seeds; a family at one precision only is left out; a key in two bundles counts once."""

    def record(bundle: str, key: str, node: str, precision: str, seed: int, score, wall):
        path = tmp_path / bundle / "train-policy" / key / "record.json"
        path.parent.mkdir(parents=True)
        path.write_text(json.dumps({
            "key": key, "node": node, "params": {"precision": precision, "seed": seed},
            "metrics": {"final_score": score}, "wall_s": wall, "machine": {"cpu": "cpu X"},
        }))  # fmt: skip

    for seed, (new, old) in enumerate([(10.0, 11.0), (12.0, 12.5), (14.0, 13.0)]):
        record("bf16", f"b{seed}", f"t2-mopo-hopper-medium-replay-s{seed}", "bf16", seed, new, 50)
        record("fp32", f"f{seed}", f"t2-mopo-hopper-medium-replay-s{seed}", "fp32", seed, old, 100)
    record("fp32", "c0", "t2-combo-hopper-medium-replay-s0", "fp32", 0, 1.0, 10)
    record("again", "b0", "t2-mopo-hopper-medium-replay-s0", "bf16", 0, 10.0, 50)
    check = runpy.run_path(str(REPO / "benchmarks" / "precision_check.py"))
    bundles = [str(tmp_path / b) for b in ("bf16", "fp32", "again")]
    rows = check["main"]([*bundles, "--json", str(tmp_path / "rows.json")])
    assert [r["family"] for r in rows] == ["t2-mopo-hopper-medium-replay"]
    (row,) = rows
    assert row["score_bf16"] == [10.0, 12.0, 14.0] and row["difference"] == pytest.approx(-1 / 6)
    low, high = row["interval"]
    assert low < row["difference"] < high and row["verdict"] == "inconclusive"
    assert row["wall_ratio"] == pytest.approx(0.5)
    assert json.loads((tmp_path / "rows.json").read_text()) == rows
    assert "1 comparisons" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_:
        check["main"]([str(tmp_path / "absent")])
    assert exit_.value.code == 2


# ----------------------------------------------------------------------------- disc_control.py
# The positive control of ℓ (issue 43; docs/design.md §6.4c): at the size below (4000 synthetic
# hopper-dimension rows, 1000 held out, 20000 model rows, 1000 updates of 256 + 256 rows, one
# hidden layer of 64, noise 0.1, raw inputs), 30 seeds (data, u, ε, initialisation, batches)
# measured on an AMD EPYC, one thread: σ = 3, Spearman(ℓ, u) 0.838–0.890 with data pairs (mean
# 0.875, sd 0.010), 0.842–0.893 shifted (against the realised ‖ŝ′ − s′‖ ≥ 0.95); σ = 0 with data
# pairs mean −0.036, sd 0.088, range −0.158…+0.137 (ℓ is a smooth function of (s, a), so the
# null spreads wider than 1/√1000 = 0.03); shifted −0.366…+0.158 (sd 0.105; not asserted).
# D_sa's AUC on shifted pairs 0.743–0.780, D_sas's within 0.003 of it at σ = 0; at σ = 0
# Spearman against the shift's projection p: D_sa's margin 0.976–0.991, ℓ's 0.16 ± 0.13
# (−0.13…+0.41, 30 seeds: ℓ keeps a little of the shift; ℓ = z_sas's margin would follow D_sa).
# The bounds: 0.6 is 24 points under σ = 3's lowest, 0.35 about 4 null sds from the null's mean,
# 0.7 (ℓ against p) about 4 sds above ℓ's mean and far under D_sa's.
CONTROL_RANKS, CONTROL_NULL, CONTROL_CANCELS = 0.6, 0.35, 0.7


def _control_cells(model_sa: str, sigmas: tuple[float, ...]) -> list[dict]:
    import torch

    control = runpy.run_path(str(REPO / "benchmarks" / "disc_control.py"))
    rows = control["synthetic_rows"](4000, torch.Generator().manual_seed(7919))
    budget = control["Budget"](steps=1000, batch=256, lr=3e-4, model_rows=20_000)
    fixed = control["build_control"](rows, model_sa, 0, 1000, budget.model_rows)
    return [
        control["run_cell"](fixed, control["Cell"](sigma, 0.1, "raw", 64), budget, 1)
        for sigma in sigmas
    ]


def test_disc_control_ranks_a_large_injected_error_and_not_a_null_one() -> None:
    """Model rows = the offline pairs with s′ + σ·u(s, a)·ε: at σ = 3 ℓ ranks u (the error's
    size) on held-out pairs and D_sas tells the rows apart; at σ = 0 neither (D_sa never can:
    the pairs are the same)."""
    large, null = _control_cells("data", (3.0, 0.0))
    assert large["spearman"] > CONTROL_RANKS and large["spearman_realised"] > CONTROL_RANKS
    assert large["auc_sas"] > 0.9 and large["auc_sa"] == 0.5
    assert abs(null["spearman"]) < CONTROL_NULL and abs(null["auc_sas"] - 0.5) < 0.02


def test_disc_control_shifted_pairs_teach_d_sa_and_l_cancels_it() -> None:
    """Model pairs drawn with weight exp(p(s, a)): D_sa learns the shift (AUC well above 0.5),
    D_sas adds to it only where s′ carries the error, and ℓ still ranks σ = 3's error."""
    large, null = _control_cells("shifted", (3.0, 0.0))
    assert null["auc_sa"] > 0.65 and abs(null["auc_sas"] - null["auc_sa"]) < 0.03
    assert null["spearman_tilt_sa"] > 0.9 and null["spearman_tilt"] < CONTROL_CANCELS
    assert large["spearman"] > CONTROL_RANKS and large["auc_sas"] > 0.9


def test_disc_control_deeper_cells_have_two_hidden_layers_and_still_rank_the_error() -> None:
    """``--layers 2``: both classifiers get two hidden layers (their Adam over the new weights:
    training moves them) and the same large error is ranked, the null not."""
    import torch

    control = runpy.run_path(str(REPO / "benchmarks" / "disc_control.py"))
    disc = control["DynamicsDiscriminator"](11, 3, 64, generator=torch.Generator().manual_seed(0))
    control["deepen"](disc, 64, 2, 3e-4, torch.Generator().manual_seed(1))
    linears = [m for m in disc.sas_net if isinstance(m, torch.nn.Linear)]
    assert [tuple(m.weight.shape) for m in linears] == [(64, 25), (64, 64), (2, 64)]
    assert {id(p) for g in disc.optimizer.param_groups for p in g["params"]} == {
        id(p) for p in disc.parameters()
    }
    rows = control["synthetic_rows"](4000, torch.Generator().manual_seed(7919))
    budget = control["Budget"](steps=1000, batch=256, lr=3e-4, model_rows=20_000)
    fixed = control["build_control"](rows, "data", 0, 1000, budget.model_rows)
    large, null = (
        control["run_cell"](fixed, control["Cell"](sigma, 0.1, "raw", 64, 2), budget, 1)
        for sigma in (3.0, 0.0)
    )
    assert large["layers"] == 2 and large["spearman"] > CONTROL_RANKS
    assert abs(null["spearman"]) < CONTROL_NULL


def test_disc_control_reads_the_profiles_budget_and_prints_a_table_and_json(
    tmp_path, capsys
) -> None:
    """The default budget is a cpu-profile DOMAIN run's discriminators'; the CLI writes the
    table and the JSON it promises (a tiny run: the numbers are not checked here)."""
    control = runpy.run_path(str(REPO / "benchmarks" / "disc_control.py"))
    budget = control["profile_budget"]("cpu")
    assert (budget.steps, budget.batch, budget.lr, budget.model_rows) == (16000, 256, 3e-4, 125000)
    out = tmp_path / "control.json"
    args = ["--synthetic", "600", "--holdout", "200", "--steps", "3", "--model-rows", "500"]
    report = control["main"](
        [*args, "--quick", "--model-sa", "shifted", "--seed", "0,1", "--json", str(out)]
    )
    assert json.loads(out.read_text()) == json.loads(json.dumps(report))
    assert not (tmp_path / "control.json.cells.jsonl").exists()  # kept only while the grid runs
    assert [(c["seed"], c["sigma"]) for c in report["cells"]] == [
        (seed, sigma) for seed in (0, 1) for sigma in (0.0, 0.3, 3.0)
    ]
    assert report["settings"]["steps"] == 3 and report["settings"]["model_sa"] == "shifted"
    cell = report["cells"][0]
    assert set(cell) >= {"spearman", "auc_sa", "auc_sas", "bound_share", "spearman_realised"}
    assert cell["spearman_realised"] is None  # σ = 0: no error to rank
    assert [(c["sigma"], c["n"]) for c in report["summary"]] == [(0.0, 2), (0.3, 2), (3.0, 2)]
    assert "over seeds: spearman mean ± sd" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="^error: D4RL dataset .*: file not found"):
        control["main"](["--dataset", str(tmp_path / "absent.hdf5")])
