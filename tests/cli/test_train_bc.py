"""``train-policy --algo bc``: behaviour cloning on the dataset alone (stage train-bc, no model),
end to end in process, the options it has no use for refused, and its graph nodes outside
Table 2's globs (docs/design.md §5.6)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from domain_pipe.store.pipeline import load_pipeline

REPO = Path(__file__).resolve().parents[2]
BC = ("train-policy", "--env", "toy", "--algo", "bc", "--profile", "smoke", "--device", "cpu")


def test_a_bc_run_trains_without_a_model_and_records_its_score_and_eval_log(run_cli, tmp_path):
    store = tmp_path / "store"
    res = run_cli(*BC, "--steps", "200", "--json", "--store", str(store))
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["stage"] == "train-bc"
    manifest = json.loads((Path(out["path"]) / "manifest.json").read_text())
    metrics = manifest["metrics"]
    assert "final_score" in metrics  # None on the toy: it has no normalisation
    assert metrics["final_return"] is not None and metrics["evaluations"] == 2
    assert metrics["score_of"] == "mean of the last 2 evaluations"
    assert set(manifest["inputs"]) == {"dataset"}
    log = [json.loads(x) for x in (Path(out["path"]) / "eval.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [100, 200] and all(r["returns"] for r in log)
    assert not (store / "fit-model").exists()  # no dynamics model was fitted


@pytest.mark.parametrize(
    "option", [("--omega", "kl"), ("--lambda", "1"), ("--model", "abcd"), ("--shared-model",)]
)
def test_options_bc_has_no_use_for_are_refused_in_one_line(run_cli, tmp_path, option):
    res = run_cli(*BC, *option, "--store", str(tmp_path / "store"))
    assert res.returncode == 2
    (line,) = [x for x in res.stderr.splitlines() if x.strip()]
    assert f"{option[0]} has no meaning for --algo bc" in line
    assert not (tmp_path / "store").exists()


def test_the_bc_nodes_are_the_references_target_and_outside_table2():
    spec = load_pipeline(REPO / "stages.yaml")
    for profile in ("paper", "cpu", "smoke"):
        assert not any(n.startswith("ref-bc-") for n in spec.order("table2", profile))
        assert not any(n.startswith("ref-bc-") for n in spec.order("evidence", profile))
    cpu = [n for n in spec.order("references", "cpu") if spec.nodes[n].stage == "train-bc"]
    assert cpu == [
        f"ref-bc-{env}-medium-replay-s{s}" for env in ("halfcheetah", "hopper") for s in range(3)
    ]
    assert all(set(spec.nodes[n].inputs) == {"dataset"} for n in cpu)
    smoke = [n for n in spec.order("references", "smoke") if spec.nodes[n].stage == "train-bc"]
    assert smoke == ["ref-bc-hopper-medium-replay-s0"]
