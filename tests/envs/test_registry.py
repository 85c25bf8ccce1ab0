"""The env-facts registry: one spec per env, consistent with the envs and the old modules."""

from __future__ import annotations

import pytest
import torch

from domain_pipe.core.errors import UserError
from domain_pipe.envs.make import make_env
from domain_pipe.envs.registry import (
    ENV_SPECS,
    MUJOCO_ENVS,
    EnvSpec,
    env_from_name,
    get_env_spec,
)


def test_table_contents() -> None:
    assert list(ENV_SPECS) == ["hopper", "halfcheetah", "walker2d", "toy"]
    assert MUJOCO_ENVS == ("hopper", "halfcheetah", "walker2d")
    assert {n: s.gym_id for n, s in ENV_SPECS.items()} == {
        "hopper": "Hopper-v5",
        "halfcheetah": "HalfCheetah-v5",
        "walker2d": "Walker2d-v5",
        "toy": None,
    }
    assert dict(get_env_spec("walker2d").kwargs) == {"xml_file": "walker2d.xml"}
    assert get_env_spec("toy").ref_returns is None and not get_env_spec("toy").is_mujoco
    assert all(spec.name == name for name, spec in ENV_SPECS.items())


@pytest.mark.parametrize("name", sorted(ENV_SPECS))
def test_dims_match_the_built_env(name: str) -> None:
    spec = get_env_spec(name)
    env = make_env(name)
    assert env.observation_space.shape == (spec.obs_dim,)
    assert env.action_space.shape == (spec.act_dim,)
    done = spec.termination(torch.zeros(3, spec.obs_dim))
    assert done.shape == (3,) and done.dtype == torch.bool


def test_specs_are_read_only() -> None:
    spec = get_env_spec("walker2d")
    with pytest.raises(AttributeError):
        spec.obs_dim = 3  # type: ignore[misc]
    with pytest.raises(TypeError):
        spec.kwargs["xml_file"] = "other.xml"  # type: ignore[index]
    with pytest.raises(TypeError):
        ENV_SPECS["ant"] = spec  # type: ignore[index]
    assert isinstance(spec, EnvSpec)


def test_unknown_env_is_one_line_listing_the_known_ones() -> None:
    with pytest.raises(UserError) as info:
        get_env_spec("ant")
    message = str(info.value)
    assert "\n" not in message and "'ant'" in message
    assert "halfcheetah, hopper, toy, walker2d" in message


def test_aliases_and_old_modules_read_the_registry() -> None:
    from domain_pipe.data.scores import REF_RETURNS
    from domain_pipe.data.scores import env_from_name as scores_env_from_name
    from domain_pipe.data.validate import ENV_DIMS

    assert env_from_name("half_cheetah_medium-v0") == "halfcheetah"
    assert env_from_name("cheetah-run") == "halfcheetah" and env_from_name("walker") == "walker2d"
    assert env_from_name("ant-medium-v2") == "ant"
    assert scores_env_from_name is env_from_name
    assert REF_RETURNS == {n: s.ref_returns for n, s in ENV_SPECS.items() if s.is_mujoco}
    assert ENV_DIMS == {n: (s.obs_dim, s.act_dim) for n, s in ENV_SPECS.items()}
