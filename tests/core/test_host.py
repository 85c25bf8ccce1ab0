"""``precision: auto`` (issue 42): the host chooses bf16 where the hardware multiplies it
natively (a CPU with amx_bf16 / avx512_bf16, a CUDA device with bf16), fp32 elsewhere, when the
run is planned; keys and manifests hold the concrete value, so an auto-chosen bf16 run and a
forced ``--precision bf16`` run are one key, and the toy's pinned fp32 never moves."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from domain_pipe.core.graph_file import find_graph
from domain_pipe.core.host import Host, cpu_bf16_units, gpu_in_sight
from domain_pipe.core.project import PROJECT
from domain_pipe.store.gc import reachable_keys
from domain_pipe.store.pipeline import HostChoice, Planner, load_pipeline
from domain_pipe.store.run import Runner
from domain_pipe.store.store import Store

ZEN5 = "processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f avx512_bf16 avx512_vnni\n"
ZEN3 = "processor\t: 0\nflags\t\t: fpu sse2 avx avx2 fma\n"
SAPPHIRE = "processor\t: 0\nflags\t\t: fpu avx2 avx512f avx512_bf16 amx_bf16 amx_tile\n"


def _cpuinfo(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "cpuinfo"
    path.write_text(text)
    return path


def _no_cuda():
    raise AssertionError("planning for the CPU must not ask torch about CUDA")


def _cpu_host(tmp_path: Path, text: str, device: str = "cpu") -> Host:
    return Host(
        device,
        cpuinfo=_cpuinfo(tmp_path, text),
        driver=tmp_path / "no-driver",
        which=lambda name: None,
        cuda=_no_cuda,
    )


def test_auto_is_bf16_on_a_cpu_with_bf16_units(tmp_path) -> None:
    choice = _cpu_host(tmp_path, ZEN5)("precision")
    assert (choice.value, choice.reason) == ("bf16", "this CPU has avx512_bf16")
    assert str(choice) == "bf16 (auto: this CPU has avx512_bf16)"
    assert set(choice.options) == {"fp32", "bf16"}
    both = _cpu_host(tmp_path, SAPPHIRE, device="auto")("precision")  # no GPU in sight
    assert str(both) == "bf16 (auto: this CPU has amx_bf16/avx512_bf16)"


def test_auto_is_fp32_on_a_cpu_without_bf16_units(tmp_path) -> None:
    choice = _cpu_host(tmp_path, ZEN3)("precision")
    assert choice.value == "fp32"
    assert choice.reason == (
        "this CPU has no bf16 units — amx_bf16/avx512_bf16 — bf16 would be emulated, 16–24× slower"
    )
    # a flag that merely starts with a unit's name is not the unit
    assert _cpu_host(tmp_path, ZEN3.replace("fma", "avx512_bf16x"))("precision").value == "fp32"


def test_an_unreadable_cpuinfo_is_fp32_and_says_so(tmp_path) -> None:
    host = Host("cpu", cpuinfo=tmp_path / "absent", cuda=_no_cuda)
    choice = host("precision")
    assert choice.value == "fp32" and "cannot be read" in choice.reason
    assert cpu_bf16_units(tmp_path / "absent") is None


def test_the_host_answers_only_for_precision_and_probes_once(tmp_path) -> None:
    calls = []

    def cuda():
        calls.append(1)
        return True, True, "NVIDIA H100"

    host = Host("cuda", cpuinfo=_cpuinfo(tmp_path, ZEN3), cuda=cuda)
    assert host("seed") is None and host("method") is None
    assert [str(host("precision")) for _ in range(3)] == [
        "bf16 (auto: the CUDA device (NVIDIA H100) has bf16 matmuls)"
    ] * 3
    assert calls == [1]


def test_cuda_decides_by_the_gpu(tmp_path) -> None:
    zen5 = _cpuinfo(tmp_path, ZEN5)
    old = Host("cuda", cpuinfo=zen5, cuda=lambda: (True, False, "Tesla V100"))("precision")
    assert str(old) == "fp32 (auto: the CUDA device (Tesla V100) has no native bf16 matmuls)"
    none = Host("cuda", cpuinfo=zen5, cuda=lambda: (False, False, ""))("precision")
    assert none.value == "fp32" and "no CUDA device" in none.reason


def test_auto_device_asks_cuda_only_with_a_sign_of_a_gpu(tmp_path) -> None:
    zen3, driver = _cpuinfo(tmp_path, ZEN3), tmp_path / "nvidia"
    assert not gpu_in_sight(driver, lambda name: None)
    cpu = Host("auto", cpuinfo=zen3, driver=driver, which=lambda n: None, cuda=_no_cuda)
    assert cpu("precision").value == "fp32"
    driver.mkdir()
    assert gpu_in_sight(driver, lambda name: None)
    gpu = Host("auto", cpuinfo=zen3, driver=driver, cuda=lambda: (True, True, "H100"))
    assert gpu("precision").value == "bf16"
    # a driver but no usable device: the CPU's flags decide, as setup_compute falls back to cpu
    gone = Host("auto", cpuinfo=zen3, driver=driver, cuda=lambda: (False, False, ""))
    assert gone("precision").value == "fp32" and "CPU" in gone("precision").reason
    smi = Host(
        "auto", cpuinfo=zen3, which=lambda n: f"/usr/bin/{n}", cuda=lambda: (True, True, "A")
    )
    assert smi("precision").value == "bf16"


# -- planning with a host ---------------------------------------------------------------------


def _fixed(value: str):
    """A chooser that says ``value`` for precision (a faked host)."""

    def choose(field: str) -> HostChoice | None:
        if field == "precision":
            return HostChoice(value, f"faked {value}", ("fp32", "bf16"))
        return None

    return choose


@pytest.fixture(scope="module")
def spec():
    return load_pipeline(find_graph(None))


def _planner(spec, value: str | None) -> Planner:
    return Planner(spec, PROJECT, host=None if value is None else _fixed(value))


def _keys(plan) -> list[tuple[str, str]]:
    return [(p.node, p.key) for p in plan]


def test_the_toy_pins_fp32_so_no_host_moves_its_keys(spec) -> None:
    plans = [_planner(spec, v).plan("toy", "cpu") for v in ("bf16", "fp32", None)]
    assert _keys(plans[0]) == _keys(plans[1]) == _keys(plans[2])
    assert all(not p.chosen for p in plans[0])


def test_an_evidence_run_follows_the_host_and_records_why(spec) -> None:
    node = "t2-mopo-hopper-medium-replay-s0"
    by = {v: _planner(spec, v).plan(node, "cpu")[-1] for v in ("bf16", "fp32")}
    for value, planned in by.items():
        assert planned.params.precision == value
        assert planned.material["params"]["precision"] == value  # the key holds the value
        assert str(planned.chosen["precision"]) == f"{value} (auto: faked {value})"
    assert by["bf16"].key != by["fp32"].key
    # auto-chosen bf16 and a forced bf16 are one computation, one key (the force wins the host)
    forced = _planner(spec, "fp32").plan(node, "cpu", {node: {"precision": "bf16"}})[-1]
    assert forced.key == by["bf16"].key and not forced.chosen
    # --set NODE.precision=auto asks the host again, over a node's own value
    toy = _planner(spec, "bf16").plan(
        "toy-domain-s0", "cpu", {"toy-domain-s0": {"precision": "auto"}}
    )
    assert toy[-1].params.precision == "bf16" and "precision" in toy[-1].chosen
    # upstream stages have no precision at auto: the same keys under either host
    assert _keys(_planner(spec, "bf16").plan(node, "cpu")[:-1]) == _keys(
        _planner(spec, "fp32").plan(node, "cpu")[:-1]
    )


def test_a_stage_run_at_auto_takes_the_host_choice(spec) -> None:
    planner = _planner(spec, "bf16")
    data = {"dataset": planner.plan("toy-dataset", "cpu")[-1]}
    auto = planner.plan_stage("fit-model", "cpu", {"precision": "auto"}, data)
    assert auto.params.precision == "bf16" and auto.chosen["precision"].value == "bf16"
    assert auto.key == planner.plan_stage("fit-model", "cpu", {"precision": "bf16"}, data).key


def test_the_manifest_records_the_host_choice_and_a_rebuild_keeps_it(spec, tmp_path) -> None:
    plan = _planner(spec, "bf16").plan("t2-mopo-hopper-medium-replay-s0", "cpu")
    planned, by_node = plan[-1], {p.node: p for p in plan}
    inputs = {n: SimpleNamespace(stage=by_node[up].stage.name, key=by_node[up].key)
              for n, up in planned.inputs.items()}  # fmt: skip
    runner = Runner(Store(tmp_path / "S"), PROJECT, spec.path)
    manifest = runner.manifest(planned, inputs, "cpu", "cpu")
    assert manifest["chosen"] == {"precision": "bf16 (auto: faked bf16)"}
    assert manifest["params"]["precision"] == "bf16"
    fp32 = _planner(spec, None).plan("toy-domain-s0", "cpu")[-1]
    assert "chosen" not in runner.manifest(fp32, {}, "cpu", "cpu")  # nothing at auto
    again = _planner(spec, None).replan({**manifest, "stage": "train-policy", "key": planned.key})
    assert again.key == planned.key and str(again.chosen["precision"]) == "bf16 (auto: faked bf16)"


def test_gc_keeps_the_keys_of_every_value_auto_may_take(spec) -> None:
    kept = reachable_keys(_planner(spec, "fp32"))
    for value in ("bf16", "fp32"):
        assert {k for _, k in _keys(_planner(spec, value).plan("evidence", "cpu"))} <= kept
