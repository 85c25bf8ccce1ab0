"""Stage parameters (store/stage.py): YAML / command-line values coerced to declared types."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import pytest

from domain_pipe.store.stage import ParamError, _coerce, make_params, nest_params, params_dict


@dataclass(frozen=True)
class Inner:
    lr: float = 0.001
    layers: int = 2


@dataclass(frozen=True)
class Params:
    steps: int = 10
    flag: bool = False
    name: str = "x"
    sizes: tuple[int, ...] = (1, 2)
    tags: tuple[str, ...] = ()
    omega: Literal["kl", "ratio"] = "kl"
    cap: Optional[int] = None  # noqa: UP045 - the typing spelling is coerced too
    limit: float | None = 1.5
    inner: Inner = field(default_factory=Inner)


@pytest.mark.parametrize(
    "text, expected",
    [
        ("true", True),
        ("True", True),
        ("1", True),
        ("yes", True),
        ("YES", True),
        ("false", False),
        ("FALSE", False),
        ("0", False),
        ("no", False),
        (True, True),
        (False, False),
    ],
)
def test_bool_accepts_words_and_bools(text, expected) -> None:
    assert _coerce(text, bool, "p.flag") is expected


@pytest.mark.parametrize("bad", ["maybe", "", "2", 1, 0, None])
def test_bool_rejects_anything_else(bad) -> None:
    with pytest.raises(ParamError, match="p.flag: expected true/false"):
        _coerce(bad, bool, "p.flag")


def test_int_and_float() -> None:
    assert _coerce("12", int, "w") == 12 and type(_coerce("12", int, "w")) is int
    assert _coerce(3.0, int, "w") == 3 and type(_coerce(3.0, int, "w")) is int
    with pytest.raises(ValueError, match="w: expected an integer, got 3.5"):
        _coerce(3.5, int, "w")
    with pytest.raises(ValueError, match="w: expected int, got 'abc'"):
        _coerce("abc", int, "w")
    assert _coerce("1e-4", float, "w") == 1e-4 and type(_coerce(2, float, "w")) is float
    with pytest.raises(ValueError, match="w: expected float, got None"):
        _coerce(None, float, "w")


def test_str_and_tuples() -> None:
    assert _coerce(5, str, "w") == "5"
    assert _coerce("a,b", tuple[str, ...], "w") == ("a", "b")
    assert _coerce("3,4", tuple[int, ...], "w") == (3, 4)
    assert _coerce([5, "6"], tuple[int, ...], "w") == (5, 6)
    assert _coerce(["x"], list[str], "w") == ("x",)  # lists become tuples (hashable params)
    with pytest.raises(ValueError, match="w: expected int, got 'x'"):
        _coerce("1,x", tuple[int, ...], "w")


def test_tuples_take_the_yaml_and_hydra_list_form() -> None:
    """``--set ensemble.hidden=[64,64]`` (and ``[64, 64]``, ``(64, 64)``) is ``64,64``."""
    for text in ("[64,64]", "[64, 64]", " (64, 64) ", "64, 64"):
        assert _coerce(text, tuple[int, ...], "hidden") == (64, 64), text
    assert _coerce("[]", tuple[int, ...], "hidden") == ()
    with pytest.raises(ValueError, match="hidden: expected int, got '64]'"):
        _coerce("[64,64]]", tuple[int, ...], "hidden")


def test_literal() -> None:
    assert _coerce("ratio", Literal["kl", "ratio"], "w") == "ratio"
    with pytest.raises(ValueError, match=r"w: expected one of \('kl', 'ratio'\), got 'KL'"):
        _coerce("KL", Literal["kl", "ratio"], "w")


@pytest.mark.parametrize("annotation", [Optional[int], int | None])  # noqa: UP045
def test_optional(annotation) -> None:
    for none in (None, "none", "None", "null"):
        assert _coerce(none, annotation, "w") is None
    assert _coerce("7", annotation, "w") == 7
    with pytest.raises(ValueError, match="w: expected int"):
        _coerce("seven", annotation, "w")


def test_none_for_a_non_optional_field_is_refused() -> None:
    with pytest.raises(ValueError, match="expected int"):
        make_params(Params, {"steps": "none"}, "s")


def test_nest_params() -> None:
    assert nest_params({"inner.lr": 1, "inner.layers": 3, "steps": 4}) == {
        "inner": {"lr": 1, "layers": 3},
        "steps": 4,
    }
    assert nest_params({"a.b.c": 1}) == {"a": {"b": {"c": 1}}}
    assert nest_params({"inner": {"lr": 1}, "inner.layers": 2}) == {"inner": {"lr": 1, "layers": 2}}
    with pytest.raises(ValueError, match="'inner' is given both as a value and with sub-fields"):
        nest_params({"inner": 5, "inner.lr": 1})


def test_make_params_coerces_every_field() -> None:
    p = make_params(
        Params,
        {
            "steps": "20",
            "flag": "yes",
            "sizes": "8,16",
            "tags": "a,b",
            "omega": "ratio",
            "cap": "3",
            "limit": "null",
        },
        "s",
    )
    assert p == Params(
        steps=20, flag=True, sizes=(8, 16), tags=("a", "b"), omega="ratio", cap=3, limit=None
    )
    assert make_params(Params, {}, "s") == Params()


def test_nested_dataclass_by_dotted_name_and_mapping() -> None:
    p = make_params(Params, {"inner.lr": "0.5"}, "s")
    assert p.inner == Inner(lr=0.5, layers=2) and isinstance(p.inner, Inner)
    q = make_params(Params, {"inner": {"layers": "4"}}, "s")
    assert q.inner == Inner(lr=0.001, layers=4)
    with pytest.raises(ValueError, match="s.inner.layers: expected int"):
        make_params(Params, {"inner.layers": "many"}, "s")


def test_make_params_over_a_base_keeps_the_base_values() -> None:
    base = Params(steps=99, inner=Inner(lr=0.2, layers=7))
    p = make_params(Params, {"inner.lr": 0.3, "flag": "true"}, "s", base=base)
    assert p == dataclasses.replace(base, flag=True, inner=Inner(lr=0.3, layers=7))


def test_unknown_names_are_refused() -> None:
    with pytest.raises(ValueError, match=r"s: unknown parameter 'stepz' \(known: cap, flag"):
        make_params(Params, {"stepz": 1}, "s")
    with pytest.raises(ValueError, match="s.inner: unknown parameter 'momentum'"):
        make_params(Params, {"inner.momentum": 0.9}, "s")


def test_params_dict_is_plain_json() -> None:
    assert params_dict(Params(sizes=(3,))) == {
        "steps": 10,
        "flag": False,
        "name": "x",
        "sizes": [3],
        "tags": [],
        "omega": "kl",
        "cap": None,
        "limit": 1.5,
        "inner": {"lr": 0.001, "layers": 2},
    }


def _tuned_inner() -> Inner:
    return Inner(lr=0.5, layers=7)


@dataclass(frozen=True)
class Tuned:
    inner: Inner = field(default_factory=_tuned_inner)  # a default other than Inner()'s


def test_a_layer_naming_some_nested_fields_keeps_the_fields_own_default_for_the_rest() -> None:
    """Values for a nested params dataclass lie over the field's default (its
    default_factory), not over the nested class's defaults: naming ``inner.lr`` keeps the
    tuned ``layers`` (the online SAC's snapshot_at_evals was lost this way under cpu and smoke)."""
    assert make_params(Tuned, {}, "t").inner == Inner(0.5, 7)
    assert make_params(Tuned, {"inner": {"lr": 0.1}}, "t").inner == Inner(0.1, 7)
    assert make_params(Tuned, {"inner.layers": 3}, "t").inner == Inner(0.5, 3)


@pytest.mark.parametrize("profile", ["cpu", "smoke"])
def test_a_profiles_online_values_keep_the_d4rl_recipe_for_the_rest(profile) -> None:
    """The SAC data run saves the actor at every evaluation under every profile (medium is
    chosen among those snapshots), and keeps the online SAC's lr 3e-4 where a profile names
    other SAC fields."""
    from domain_pipe.core.graph_file import find_graph
    from domain_pipe.store.pipeline import Pipeline, load_pipeline
    from domain_pipe.store.store import Store

    pipeline = Pipeline(load_pipeline(find_graph()), Store(Path("/nonexistent-store")))
    (sac,) = [p for p in pipeline.plan("sac-hopper", profile) if p.node == "sac-hopper"]
    assert sac.params.online.snapshot_at_evals is True
    assert (sac.params.online.sac.lr_actor, sac.params.online.sac.lr_alpha) == (3e-4, 3e-4)
