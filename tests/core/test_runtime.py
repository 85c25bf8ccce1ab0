"""Thread settings: the default never oversubscribes, explicit settings win, torch obeys; freed
tensor memory stays in the heap."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from domain_pipe.core import runtime


@pytest.fixture
def clean_env(monkeypatch: pytest.MonkeyPatch) -> pytest.MonkeyPatch:
    monkeypatch.delenv(runtime.THREADS_ENV, raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(runtime, "available_cores", lambda: 8)
    return monkeypatch


def test_default_divides_the_cores_among_workers(clean_env: pytest.MonkeyPatch) -> None:
    assert [runtime.default_threads(w) for w in (1, 2, 3, 8, 16)] == [8, 4, 2, 1, 1]


def test_environment_settings_win_over_the_core_count(clean_env: pytest.MonkeyPatch) -> None:
    clean_env.setenv("OMP_NUM_THREADS", "3")
    assert runtime.default_threads(2) == 3
    clean_env.setenv(runtime.THREADS_ENV, "5")  # ours first
    assert runtime.default_threads(2) == 5
    clean_env.setenv(runtime.THREADS_ENV, "zero")  # not a count: ignored
    assert runtime.default_threads() == 3


def test_set_threads_sets_torch_and_refuses_zero(clean_env: pytest.MonkeyPatch) -> None:
    before = torch.get_num_threads()
    try:
        assert runtime.set_threads(1) == 1 and torch.get_num_threads() == 1
        # recorded for late imports and child processes, so it becomes the process's default
        assert runtime.os.environ["OMP_NUM_THREADS"] == "1" and runtime.default_threads(4) == 1
        clean_env.delenv("OMP_NUM_THREADS")
        assert runtime.set_threads(None, workers=4) == 2 and torch.get_num_threads() == 2
        clean_env.setenv("MKL_CBWR", "AVX2")
        assert runtime.runtime_info() == {
            "torch_threads": 2,
            "cpu_kernels": torch.backends.cpu.get_cpu_capability(),
            "mkl_cbwr": "AVX2",
        }
        clean_env.delenv("MKL_CBWR")
        assert runtime.runtime_info()["mkl_cbwr"] is None
        with pytest.raises(ValueError):
            runtime.set_threads(0)
    finally:
        torch.set_num_threads(before)


_FAULTS = """
import ctypes, resource, sys, torch
from domain_pipe.agents.model_based import ModelBasedAgent
from domain_pipe.agents.model_based_config import ModelBasedConfig
from domain_pipe.agents.replay import ReplayBuffer
from domain_pipe.agents.sac_config import SACConfig
from domain_pipe.core import runtime
from domain_pipe.dynamics.ensemble import GaussianEnsemble
from domain_pipe.dynamics.ensemble_config import EnsembleConfig
from domain_pipe.dynamics.model_env import ModelEnv
if sys.argv[1] == "retain":
    assert runtime.retain_freed_memory()
else:  # glibc's default 128 KiB mmap threshold, held fixed: left alone, glibc raises it after
    # the first frees (its sliding threshold), so how much a plain process faults varies by run
    assert ctypes.CDLL("libc.so.6").mallopt(-3, 128 * 1024)
torch.set_num_threads(1)
g = torch.Generator().manual_seed(0)
def buffer(rows):
    b = ReplayBuffer(rows, 11, 3, "cpu")
    never = torch.zeros(rows, dtype=torch.bool)
    b.add_batch(observations=torch.randn(rows, 11, generator=g),
                actions=torch.rand(rows, 3, generator=g), rewards=torch.randn(rows, generator=g),
                next_observations=torch.randn(rows, 11, generator=g), terminals=never,
                timeouts=never)
    return b
sac = SACConfig(actor_hidden=(64, 64), critic_hidden=(64, 64))
agent = ModelBasedAgent(11, 3, ModelBasedConfig(sac=sac, disc_hidden=64), g)
ensemble = GaussianEnsemble(11, 3, EnsembleConfig(hidden=(64,) * 4), g)
env, offline, model = ModelEnv(ensemble, range(5), "hopper"), buffer(2000), buffer(2000)
for _ in range(10):
    agent.train_step(offline, model, env, g)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(5):
    agent.train_step(offline, model, env, g)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_freed_tensor_memory_is_reused_instead_of_faulted_in_again() -> None:
    """With ``retain_freed_memory`` the temporaries of a DOMAIN update (smoke sizes) come back
    from the heap: far fewer pages are faulted in (and zeroed by the kernel) per step than in a
    process without it (two fresh processes: the setting is process-wide)."""

    def faults(mode: str) -> int:
        run = subprocess.run([sys.executable, "-c", _FAULTS, mode], capture_output=True, text=True)
        assert run.returncode == 0, run.stderr
        return int(run.stdout.split()[-1])

    default, retained = faults("default"), faults("retain")
    assert default > 1000  # five steps at glibc's 128 KiB threshold map fresh pages every step
    assert retained < default / 4
