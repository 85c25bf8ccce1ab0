"""What a StageSpec declares beyond its run: the optional fields of how a listing shows it."""

from __future__ import annotations

from dataclasses import dataclass

from domain_pipe.store.stage import StageSpec


@dataclass(frozen=True)
class Params:
    seed: int = 0


def _run(ctx):
    raise AssertionError("not run")


def _spec(**display) -> StageSpec:
    return StageSpec("s", Params, (), _run, __name__, **display)


def test_display_fields_are_optional_and_empty_by_default() -> None:
    spec = _spec()
    assert spec.main_params == () and dict(spec.param_labels) == {}
    assert spec.resolved_params is None and spec.summarise is None
    assert hash(spec) == hash(_spec())  # the labels mapping does not make it unhashable


def test_display_fields_hold_what_the_stage_declares() -> None:
    spec = _spec(
        main_params=("seed",),
        param_labels={"seed": "s"},
        resolved_params=lambda m: {"seed": m["seed"]},
        summarise=lambda m: f"seed {m['seed']}",
    )
    assert spec.main_params == ("seed",) and spec.param_labels["seed"] == "s"
    assert spec.resolved_params({"seed": 3}) == {"seed": 3}
    assert spec.summarise({"seed": 3}) == "seed 3"
