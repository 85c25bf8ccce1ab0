"""The catalog behind ``list`` and ``show``: rows, key lookup, details and their plain text."""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import pytest

from domain_pipe.core.errors import UserError
from domain_pipe.core.graph_file import GRAPH_ENV, SHIPPED
from domain_pipe.orchestration import catalog
from domain_pipe.stages import train_policy
from domain_pipe.store.spec import StageRegistry, load_pipeline
from domain_pipe.store.stage import StageSpec, params_dict
from domain_pipe.store.store import StageResult, Store

DATA_KEY = "aaaa1111deadbeef0001"
MODEL_KEY = "aaaa2222deadbeef0002"
POLICY_KEY = "bbbb3333deadbeef0003"
PLOT_KEY = "cccc4444deadbeef0004"
ERROR_KEY = "dddd5555deadbeef0005"
GRAPH = {"hopper-medium", "model-hopper-medium", "toy-fig6a", "model-error-hopper-medium"}
ARGV = ["/x/.venv/bin/domain-pipe", "train-policy", "--dataset", "aaaa1111", "--algo", "combo"]


@pytest.fixture(autouse=True)
def _shipped_graph(monkeypatch):
    """``rows`` / ``describe`` without ``stages`` use the graph's registry: the shipped one."""
    monkeypatch.setenv(GRAPH_ENV, str(SHIPPED))


def _make(store, stage, key, *, node, params, files, metrics, inputs=(), extra=None, argv=None):
    """Publish an artifact through Store.build with a builder that only writes ``files``."""
    prov = {"commit": "0123456789abcdef", "dirty": False, "host": "box", "device": "cpu"}
    prov["packages"] = {"torch": "2.13.0+cpu"}
    if argv is not None:
        prov["argv"] = argv
    refs = dict(inputs)
    manifest = {
        "node": node,
        "profile": "cpu",
        "params": params,
        "seed": params.get("seed"),
        "inputs": {n: {"stage": r.stage, "key": r.key} for n, r in refs.items()},
        "provenance": prov,
    }

    def builder(out_dir, scratch_dir):
        for name, size in files.items():
            (out_dir / name).write_bytes(b"x" * size)
        outputs = {name.split(".")[0]: name for name in files}
        return StageResult(outputs=outputs, metrics=metrics, extra=extra or {})

    ref, cached = store.build(stage, key, manifest, builder, refs)
    assert not cached
    return ref


@pytest.fixture
def store(tmp_path):
    """Five artifacts, built in an order that is not the alphabetical order of their stages."""
    store = Store(tmp_path / "S")
    hopper = {"env": "hopper", "level": "medium", "source": "generated:hopper-medium"}
    data = _make(
        store,
        "make-dataset-mujoco",
        DATA_KEY,
        node="hopper-medium",
        params={"env": "hopper", "level": "medium", "transitions": 5000, "seed": 0},
        files={"dataset.hdf5": 1500},
        metrics={"transitions": 5000, "episodes": 5, "normalized_score": 30.0},
        extra={"dataset": hopper},
    )
    model = _make(
        store,
        "fit-model",
        MODEL_KEY,
        node="model-hopper-medium",
        params={"ensemble": {"max_epochs": None, "lr": 0.001, "hidden": [200, 200]}, "seed": 1},
        files={"model.pt": 1_200_000, "curves.jsonl": 300},
        metrics={"elite_holdout_mse": 0.012345, "holdout_mse": [0.01, 0.02], "epochs": 12},
        inputs={"dataset": data},
        extra={"dataset": hopper},
    )
    _make(
        store,
        "train-policy",
        POLICY_KEY,
        node="train-policy",  # a stage-command run
        params={
            "method": {
                "algo": "combo",
                "omega": None,
                "cql_lambda": 5.0,
                "rollout_length": 5,
                "total_steps": 300,
            },
            "seed": 2,
        },
        files={"agent.pt": 2000, "eval.jsonl": 100},
        metrics={
            "final_score": None,
            "final_return": 6.5,
            "steps": 300,
            "evaluations": 3,
            "score_of": "mean of the last 3 evaluations",
        },
        inputs={"dataset": data, "model": model},
        extra={"dataset": hopper},
        argv=ARGV,
    )
    _make(
        store,
        "plot-toy-data",
        PLOT_KEY,
        node="toy-fig6a",
        params={"bins": 20, "dpi": 120},  # dpi is the default: not shown
        files={"fig6a.png": 10},
        metrics={"action_std": 0.3},
    )
    _make(
        store,
        "eval-model-error",
        ERROR_KEY,
        node="model-error-hopper-medium",
        params={"horizons": [1, 3], "starts": 20, "policy": "bc", "bc_steps": 300, "seed": 0},
        files={"fig4.png": 10, "model_error.csv": 10},
        metrics={
            "rows": [{"horizon": 1, "mean": 0.0123, "std": 0.001}, {"horizon": 3, "mean": 0.25}]
        },
        inputs={"dataset": data, "model": model},
        extra={"dataset": hopper},
    )
    store.record(
        "run",
        stage="train-policy",
        key=POLICY_KEY,
        node="train-policy",
        user=True,
        command="train-policy",
    )
    store.record("run", stage="fit-model", key=MODEL_KEY, node="model-hopper-medium")
    return store


def _by_stage(rows):
    return {r.stage: r for r in rows}


def test_rows_are_oldest_first_with_their_fields(store) -> None:
    rows = catalog.rows(store)
    assert [r.stage for r in rows] == [
        "make-dataset-mujoco",
        "fit-model",
        "train-policy",
        "plot-toy-data",
        "eval-model-error",
    ]
    by = _by_stage(rows)
    data, model, policy = by["make-dataset-mujoco"], by["fit-model"], by["train-policy"]
    assert (data.key, data.node, data.profile) == (DATA_KEY, "hopper-medium", "cpu")
    assert data.params == "env=hopper level=medium transitions=5000 seed=0"
    assert data.dataset == "hopper-medium"
    assert data.score == "5000 transitions, 5 episodes"
    assert data.bytes == 1500
    assert model.params == "epochs=none lr=0.001 seed=1"
    assert model.score == "elite MSE 0.0123"
    assert model.bytes == 1_200_300
    assert policy.node == "train-policy"
    assert policy.params == "algo=combo λ=5.0 H=5 ω=uniform seed=2 steps=300"
    assert policy.score == "return 6.50 (last 3 evals)"
    assert by["plot-toy-data"].params == "bins=20"
    assert by["plot-toy-data"].dataset == "" and by["plot-toy-data"].score == ""
    assert by["eval-model-error"].params == "policy=bc starts=20 seed=0"
    assert by["eval-model-error"].score == "error H1 0.0123 H3 0.25"
    assert [r.user for r in rows] == [False, False, True, False, False]
    assert [r.made_by for r in rows] == ["", "", "train-policy", "", ""]


def test_created_is_the_iso_time_the_build_finished(store) -> None:
    for row in catalog.rows(store):
        finished = store.get(row.stage, row.key).manifest["timing"]["finished"]
        assert datetime.fromisoformat(row.created).timestamp() == pytest.approx(finished, abs=1)
    assert set(catalog.rows(store)[0].as_json()) == {
        "stage",
        "key",
        "node",
        "profile",
        "params",
        "dataset",
        "score",
        "created",
        "bytes",
        "user",
        "made_by",
        "metrics",
    }


def test_json_rows_give_the_numeric_metrics_as_numbers(store) -> None:
    """``list --json`` readers get final_return 6.5, not the text "return 6.50": the numbers
    of the manifest's metrics, without None, text (score_of) or booleans."""
    (policy,) = [r for r in catalog.rows(store) if r.stage == "train-policy"]
    assert policy.as_json()["metrics"] == {"final_return": 6.5, "steps": 300, "evaluations": 3}
    assert catalog.numeric_metrics({"metrics": {"a": True, "b": float("nan"), "c": 2}}) == {"c": 2}


def _policy(params=None, metrics=None, **manifest):
    """A train-policy manifest with ``params["method"]`` and ``metrics``."""
    return {"params": {"method": params or {}, "seed": 0}, "metrics": metrics or {}, **manifest}


def test_train_policy_score_variants() -> None:
    spec = train_policy.STAGE
    scored = {
        "final_score": 72.345,
        "final_return": 3000.0,
        "score_of": "mean of the last 5 evaluations",
    }
    assert catalog.score_summary(spec, _policy(metrics=scored)) == "score 72.3 (last 5 evals)"
    no_evals = _policy(metrics={"final_score": None, "evaluations": 0})
    assert catalog.score_summary(spec, no_evals) == "no evaluations"


def test_train_policy_row_prints_the_resolved_omega_and_its_placement() -> None:
    def shown(manifest):
        return catalog.params_summary(train_policy.STAGE, manifest)

    domain = {"algo": "domain", "omega": None}
    resolved = {"omega": "kl", "omega_at": "batch"}
    assert shown(_policy(domain, resolved=resolved)) == "algo=domain ω=kl@batch seed=0"
    # the manifest's record wins over what the params would resolve to today
    ratio = _policy(domain, resolved={"omega": "ratio", "omega_at": "state"})
    assert "ω=ratio@state" in shown(ratio)
    mopo = _policy({"algo": "mopo", "cql_lambda": 5.0}, resolved={"omega": None, "omega_at": None})
    assert "ω=none " in shown(mopo)
    # manifests from before ``resolved`` was recorded: ω from the params, placement if named
    assert "ω=none " in shown(_policy({"algo": "mopo", "cql_lambda": 5.0}))
    old = {"algo": "domain", "omega": "ratio"}
    assert shown(_policy(old)) == "algo=domain ω=ratio seed=0"
    assert "ω=kl@action " in shown(_policy({"algo": "domain", "omega_at": "action"}))
    assert "ω=uniform " in shown(_policy({"algo": "combo"}))
    assert "ω=kl " in shown(_policy({"algo": "combo", "omega": "kl"}))  # refused today: as is


def test_list_and_show_print_the_resolved_omega(store) -> None:
    data, model = store.get("make-dataset-mujoco", DATA_KEY), store.get("fit-model", MODEL_KEY)
    _make(
        store,
        "train-policy",
        "eeee6666deadbeef0006",
        node="t-domain",
        params={"method": {"algo": "domain", "omega": None, "rollout_length": 5}, "seed": 0},
        files={"agent.pt": 10},
        metrics={"final_score": 41.0, "score_of": "mean of the last 2 evaluations"},
        inputs={"dataset": data, "model": model},
        extra={"resolved": {"omega": "kl", "omega_at": "batch"}},
    )
    row = catalog.rows(store, "train-policy")[-1]
    assert (row.params, row.score) == (
        "algo=domain H=5 ω=kl@batch seed=0",
        "score 41.0 (last 2 evals)",
    )
    info = catalog.describe(catalog.find(store, "eeee"), store, GRAPH)
    assert info["summary"] == {"params": row.params, "score": row.score}
    text = "\n".join(catalog.format_show(info))
    assert re.search(r"^  main params +algo=domain H=5 ω=kl@batch seed=0$", text, re.M)
    assert re.search(r"^  score +score 41\.0 \(last 2 evals\)$", text, re.M)


@dataclass(frozen=True)
class FakeParams:
    seed: int = 0
    width: int = 3
    name: str = "a"


def _fake(name: str, **display) -> StageSpec:
    return StageSpec(name, FakeParams, (), lambda ctx: None, __name__, **display)


def test_a_row_shows_what_its_stage_declares(store) -> None:
    _make(
        store,
        "fake-stage",
        "ffff7777deadbeef0007",
        node="fake",
        params={"seed": 4, "width": 8, "name": "a"},
        files={"out.txt": 1},
        metrics={"loss": 0.5},
        extra={"noted": "wide"},
    )
    fake = _fake(
        "fake-stage",
        main_params=("width", "name", "missing"),
        param_labels={"width": "W"},
        resolved_params=lambda m: {"name": m["noted"]},
        summarise=lambda m: f"loss {m['metrics']['loss']}",
    )
    row = catalog.rows(store, "fake-stage", stages={"fake-stage": fake})[0]
    assert (row.params, row.score) == ("W=8 name=wide", "loss 0.5")
    # declaring nothing: the seed and the params that differ from the defaults, no score
    bare = catalog.rows(store, "fake-stage", stages={"fake-stage": _fake("fake-stage")})[0]
    assert (bare.params, bare.score) == ("seed=4 width=8", "")
    # not in the registry: the seed only (no defaults to compare with)
    unknown = catalog.rows(store, "fake-stage", stages={})[0]
    assert (unknown.params, unknown.score) == ("seed=4", "")
    # a hook that fails on a manifest only loses its part of the row
    broken = _fake("fake-stage", main_params=("seed",), summarise=lambda m: m["nothing"])
    assert catalog.rows(store, "fake-stage", stages={"fake-stage": broken})[0].score == ""


def test_the_catalog_asks_the_stage_not_its_name(store) -> None:
    """A stage named train-policy that declares another summary gets that one: the catalog
    has no rules of its own for any stage name."""
    other = _fake(
        "train-policy", main_params=("seed",), summarise=lambda m: f"{m['metrics']['steps']} steps"
    )
    row = catalog.rows(store, "train-policy", stages={"train-policy": other})[0]
    assert (row.params, row.score) == ("seed=2", "300 steps")
    plain = catalog.rows(store, "train-policy", stages={})[0]
    assert (plain.params, plain.score) == ("seed=2", "")
    source = Path(catalog.__file__).read_text()
    for name in load_pipeline(SHIPPED).stages:
        assert f'"{name}"' not in source and f"'{name}'" not in source, name


def test_the_pipeline_registry_gives_the_default_rows(store) -> None:
    registry = StageRegistry(load_pipeline(SHIPPED))
    assert catalog.rows(store, stages=registry) == catalog.rows(store)


def test_unknown_stage_falls_back_to_the_seed() -> None:
    manifest = {"params": {"seed": 3, "x": 1, "y": [1, 2]}}
    assert catalog.params_summary(None, manifest) == "seed=3"
    assert catalog.score_summary(None, manifest) == ""


def test_stage_filter(store) -> None:
    rows = catalog.rows(store, "fit-model")
    assert [(r.stage, r.key) for r in rows] == [("fit-model", MODEL_KEY)]
    assert catalog.rows(store, "train-sac-online", known_stages={"train-sac-online"}) == []


def test_unknown_stage_lists_the_stages_present(store) -> None:
    with pytest.raises(UserError, match="no stage 'fit-modle'") as err:
        catalog.rows(store, "fit-modle")
    assert "fit-model, make-dataset-mujoco, plot-toy-data, train-policy" in str(err.value)
    with pytest.raises(UserError, match="holds no artifacts"):
        catalog.rows(Store(store.root.parent / "empty"), "fit-model")


def test_find_by_key_prefix_and_stage(store) -> None:
    assert catalog.find(store, POLICY_KEY).key == POLICY_KEY
    assert catalog.find(store, "bbbb").key == POLICY_KEY
    assert catalog.find(store, " bbbb3333 ").key == POLICY_KEY
    assert catalog.find(store, f"fit-model/{MODEL_KEY}").stage == "fit-model"
    assert catalog.find(store, "fit-model/aaaa").key == MODEL_KEY  # the stage disambiguates


def test_find_ambiguous_lists_the_candidates(store) -> None:
    with pytest.raises(UserError, match="ambiguous") as err:
        catalog.find(store, "aaaa")
    assert f"make-dataset-mujoco/{DATA_KEY} (hopper-medium)" in str(err.value)
    assert f"fit-model/{MODEL_KEY} (model-hopper-medium)" in str(err.value)


def test_every_key_option_resolves_as_show_does(store) -> None:
    """``--model`` / ``--agent`` / ``--policy`` (``workflows.stored_artifact``): a full key, a
    unique prefix or STAGE/KEY; another stage's artifact, an unknown or an ambiguous key is a
    one-line UserError naming the option."""
    from types import SimpleNamespace

    from domain_pipe.orchestration.workflows import stored_artifact

    pipeline = SimpleNamespace(store=store)
    for given in (MODEL_KEY, "aaaa2222", f"fit-model/{MODEL_KEY}", "fit-model/aaaa22"):
        assert stored_artifact(pipeline, "fit-model", "--model", given).key == MODEL_KEY
    for given, message in [
        ("bbbb3333", "--model bbbb3333: no fit-model artifact with that key in the store"),
        (f"train-policy/{POLICY_KEY}", "that names a train-policy artifact; give a fit-model"),
        ("aa", "key prefix 'aa' is too short"),
    ]:
        with pytest.raises(UserError, match=re.escape(message)):
            stored_artifact(pipeline, "fit-model", "--model", given)


def test_find_missing_or_too_short(store) -> None:
    with pytest.raises(UserError, match="no artifact with key 'ffff'") as err:
        catalog.find(store, "ffff")
    assert str(store.root) in str(err.value)
    with pytest.raises(UserError, match="no artifact"):
        catalog.find(store, f"train-policy/{MODEL_KEY}")
    with pytest.raises(UserError, match="at least 4 characters"):
        catalog.find(store, "aaa")


def test_describe_a_graph_node(store) -> None:
    ref = catalog.find(store, MODEL_KEY)
    info = catalog.describe(ref, store, GRAPH)
    assert info["rebuild"] == (
        f"domain-pipe repro model-hopper-medium --profile cpu --store {store.root}"
    )
    assert info["inputs"] == {
        "dataset": {
            "stage": "make-dataset-mujoco",
            "key": DATA_KEY,
            "ref": f"make-dataset-mujoco/{DATA_KEY}",
            "exists": True,
        }
    }
    assert info["outputs"] == {
        "curves": str(ref.path / "curves.jsonl"),
        "model": str(ref.path / "model.pt"),
    }
    assert info["files"][1]["name"] == "model.pt" and info["files"][1]["bytes"] == 1_200_000
    assert info["files"][1]["path"] == str(ref.path / "model.pt")
    assert re.fullmatch(r"[0-9a-f]{12}", info["files"][1]["sha256"])
    assert info["params"]["ensemble"]["hidden"] == [200, 200]
    assert info["provenance"] == {
        "commit": "0123456789abcdef",
        "dirty": False,
        "host": "box",
        "device": "cpu",
        "torch": "2.13.0+cpu",
    }
    assert info["metrics"]["epochs"] == 12 and info["user"] is False


def test_describe_a_command_run(store) -> None:
    ref = catalog.find(store, POLICY_KEY)
    info = catalog.describe(ref, store, GRAPH)
    assert info["rebuild"] == "domain-pipe train-policy --dataset aaaa1111 --algo combo"
    assert info["node"] == "train-policy" and info["user"] is True
    assert info["made_by"] == "train-policy"
    assert "  user run     yes, made by train-policy" in catalog.format_show(info)
    no_argv = dict(ref.manifest, provenance={})
    bare = catalog.describe(type(ref)(ref.stage, ref.key, ref.path, no_argv), store, GRAPH)
    assert bare["rebuild"] == f"domain-pipe verify --repair --store {store.root}"


def test_describe_marks_a_removed_input(store) -> None:
    shutil.rmtree(store.artifact_dir("fit-model", MODEL_KEY))
    info = catalog.describe(catalog.find(store, POLICY_KEY), store, GRAPH)
    assert info["inputs"]["model"]["exists"] is False
    assert info["inputs"]["dataset"]["exists"] is True
    assert any("(missing from the store)" in line for line in catalog.format_show(info))


@pytest.mark.parametrize(
    "n, text",
    [
        (0, "0 B"),
        (999, "999 B"),
        (1000, "1.0 kB"),
        (28_288, "28.3 kB"),
        (999_960, "1.0 MB"),
        (1_234_567, "1.2 MB"),
        (5_000_000_000, "5.0 GB"),
        (3 * 10**15, "3000.0 TB"),
    ],
)
def test_human_size(n, text) -> None:
    assert catalog.human_size(n) == text


def test_human_duration() -> None:
    assert catalog.human_duration(None) == ""
    assert catalog.human_duration(4.24) == "4.2 s"
    assert catalog.human_duration(725) == "12m 05s"
    assert catalog.human_duration(3 * 3600 + 130) == "3h 02m"


def test_format_row_and_table(store) -> None:
    rows = catalog.rows(store)
    line = catalog.format_row(rows[1])
    assert re.match(r"\d{4}-\d{2}-\d{2} \d{2}:\d{2}  fit-model ", line)
    for text in (MODEL_KEY, "model-hopper-medium", "hopper-medium", "1.2 MB", "lr=0.001"):
        assert text in line
    table = catalog.format_rows(rows)
    assert len(table) == 1 + len(rows)
    header = table[0]
    for col in ("key", "node", "params"):
        at = header.index(col)
        assert all(line[at:].startswith(getattr(r, col)) for line, r in zip(table[1:], rows))
    made_by = header.index("user")  # the user-run column names the command that made it
    assert table[3][made_by:].startswith("train-policy") and table[2][made_by:].startswith(" ")
    assert catalog.format_rows(rows, header=False) == table[1:]


def test_format_show(store) -> None:
    lines = catalog.format_show(catalog.describe(catalog.find(store, "aaaa2"), store, GRAPH))
    assert lines[0] == f"fit-model/{MODEL_KEY}"
    text = "\n".join(lines)
    assert re.search(r"^  rebuild +domain-pipe repro model-hopper-medium --profile cpu", text, re.M)
    assert re.search(r"^  provenance +git 0123456789ab \(clean\), host box", text, re.M)
    assert re.search(r"^  ensemble\.hidden +200,200$", text, re.M)
    assert re.search(r"^  model\.pt +1\.2 MB  [0-9a-f]{12}$", text, re.M)
    assert re.search(r"^  dataset +make-dataset-mujoco/" + DATA_KEY + "$", text, re.M)
    assert re.search(r"^  holdout_mse +\[0\.01, 0\.02\]$", text, re.M)
    for section in ("params", "inputs", "outputs", "files", "metrics"):
        assert section in lines


def test_every_declared_main_param_is_a_param_of_its_stage() -> None:
    registry = StageRegistry(load_pipeline(SHIPPED))
    declaring = 0
    for name in registry.spec.stages:
        spec = registry.get(name)
        defaults = params_dict(spec.params_type())
        for dotted in spec.main_params:
            node = defaults
            for part in dotted.split("."):
                assert isinstance(node, dict) and part in node, (name, dotted)
                node = node[part]
        assert set(spec.param_labels) <= set(spec.main_params), name
        declaring += bool(spec.main_params)
    assert declaring >= 8


def test_show_prints_what_the_defaults_resolved_to(store) -> None:
    """A param left at none ("the default") is shown with what the run resolved it to."""
    info = catalog.describe(catalog.find(store, POLICY_KEY), store, GRAPH)
    info["resolved"] = {"omega": "kl", "omega_at": "batch"}
    lines = catalog.format_show(info)
    at = lines.index("resolved (the run's defaults, as it ran)")
    assert lines[at + 1 : at + 3] == ["  omega     kl", "  omega_at  batch"]
    assert lines[at + 3] == "inputs"
