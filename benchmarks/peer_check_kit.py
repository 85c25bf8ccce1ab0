"""Peer check (``peer_check.py``): OfflineRL-Kit's side. The checkout (``--kit`` or the mirror
extracted at ``KIT_COMMIT``), the shims for Kit's absent imports, Kit's classes, the adapters
(``OldGymEnv``: our env in old gym's API; ``kit_dataset``: our file through Kit's
``qlearning_dataset``), one Kit seed as run_combo.py / run_mopo.py train it, and its curve."""

from __future__ import annotations

import contextlib
import copy
import csv
import importlib.machinery
import importlib.util
import io
import os
import random
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
import types
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from peer_check_settings import (
    KIT_CACHE,
    KIT_COMMIT,
    KIT_MIRROR,
    KIT_OUTPUTS,
    KIT_SCORE,
    KIT_URL,
    CheckError,
    Curve,
    KitSettings,
)


# ------------------------------------------------------------------------------ Kit checkout
def kit_checkout(given: Path | None) -> Path:
    """The Kit checkout to import: ``--kit``, else the mirror extracted at ``KIT_COMMIT``."""
    if given is not None:
        return _checked_kit(given.expanduser().resolve(), f"--kit {given}")
    if _is_kit(KIT_CACHE):
        return KIT_CACHE
    if not KIT_MIRROR.is_dir():
        raise CheckError(
            f"no OfflineRL-Kit checkout: `git clone {KIT_URL}` (commit {KIT_COMMIT}) and pass "
            "--kit PATH"
        )
    _extract_mirror(KIT_MIRROR, KIT_COMMIT, KIT_CACHE)
    return _checked_kit(KIT_CACHE, f"the extracted mirror {KIT_CACHE}")


def _is_kit(path: Path) -> bool:
    return (path / "offlinerlkit" / "policy" / "model_based" / "combo.py").is_file()


def _checked_kit(path: Path, what: str) -> Path:
    if not _is_kit(path):
        raise CheckError(
            f"{what} is not an OfflineRL-Kit checkout (no offlinerlkit/policy/model_based/"
            f"combo.py); `git clone {KIT_URL}` and pass --kit PATH"
        )
    return path


def _extract_mirror(git_dir: Path, commit: str, dest: Path) -> None:
    """``git archive COMMIT | tar -x`` into ``dest``, via a temp dir renamed into place."""
    done = subprocess.run(
        ["git", f"--git-dir={git_dir}", "archive", "--format=tar", commit],
        capture_output=True,
        check=False,
    )
    if done.returncode != 0:
        first = done.stderr.decode(errors="replace").strip().splitlines()[:1]
        raise CheckError(f"cannot extract {commit} from the Kit mirror {git_dir}: {first}")
    tmp = Path(tempfile.mkdtemp(prefix=dest.name + ".", dir=dest.parent))
    with tarfile.open(fileobj=io.BytesIO(done.stdout), mode="r:") as tar:
        tar.extractall(tmp, filter="data")
    try:
        tmp.rename(dest)
    except OSError:  # another process won the race: keep theirs
        shutil.rmtree(tmp, ignore_errors=True)


def kit_commit(path: Path) -> str:
    """The checkout's commit (short), ``KIT_COMMIT`` for the extracted mirror."""
    if path == KIT_CACHE:
        return KIT_COMMIT
    done = subprocess.run(
        ["git", "-C", str(path), "rev-parse", "--short=7", "HEAD"],
        capture_output=True,
        text=True,
        check=False,
    )
    return done.stdout.strip() if done.returncode == 0 else "unknown commit"


# ------------------------------------------------------------------------------------- shims
def install_shims() -> list[str]:
    """Put stand-ins for Kit's absent imports into ``sys.modules``; returns what was shimmed."""
    used = []
    if importlib.util.find_spec("gym") is None:
        sys.modules.update(_gym_shim())
        used.append("gym (type hints only: Env/spaces -> gymnasium, MujocoEnv placeholder)")
    if importlib.util.find_spec("tensorboard") is None:
        sys.modules["torch.utils.tensorboard"] = _module(
            "torch.utils.tensorboard", SummaryWriter=_NoSummaryWriter
        )
        used.append("torch.utils.tensorboard (no-op SummaryWriter, never written to)")
    if importlib.util.find_spec("tqdm") is None:
        sys.modules["tqdm"] = _module("tqdm", tqdm=_EpochProgress)
        used.append("tqdm (iterates; one stderr line per epoch)")
    return used


def _module(name: str, **attrs: Any) -> types.ModuleType:
    module = types.ModuleType(name, "peer_check.py shim: only what OfflineRL-Kit uses")
    # a spec without an origin: importlib.util.find_spec (torch._dynamo calls it) then works
    module.__spec__ = importlib.machinery.ModuleSpec(name, None)
    for key, value in attrs.items():
        setattr(module, key, value)
    return module


def _gym_shim() -> dict[str, types.ModuleType]:
    import gymnasium

    class MujocoEnv:
        """Placeholder: a type hint of Kit's MujocoOracleDynamics (unused by COMBO)."""

    mujoco_env = _module("gym.envs.mujoco.mujoco_env", MujocoEnv=MujocoEnv)
    mujoco = _module("gym.envs.mujoco", mujoco_env=mujoco_env)
    envs = _module("gym.envs", mujoco=mujoco)
    gym = _module("gym", Env=gymnasium.Env, spaces=gymnasium.spaces, envs=envs)
    return {m.__name__: m for m in (gym, envs, mujoco, mujoco_env)}


class _NoSummaryWriter:
    """``torch.utils.tensorboard.SummaryWriter`` that writes nothing."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __getattr__(self, name: str) -> Any:
        return lambda *args, **kwargs: None


class _EpochProgress:
    """``tqdm(iterable, desc=...)``: iterates, and says on stderr when the epoch is done."""

    def __init__(self, iterable: Iterable, desc: str = "", **kwargs: Any) -> None:
        self._iterable, self._desc = iterable, desc

    def __iter__(self) -> Iterator:
        start = time.perf_counter()
        yield from self._iterable
        took = time.perf_counter() - start
        print(f"kit: {self._desc} trained in {took:.1f} s", file=sys.stderr, flush=True)

    def set_postfix(self, **kwargs: Any) -> None:
        pass


# ------------------------------------------------------------------------------ Kit's classes
def import_kit(path: Path) -> types.SimpleNamespace:
    """Kit's classes, imported from ``path`` (after the shims)."""
    sys.path.insert(0, str(path))
    import offlinerlkit
    from offlinerlkit.buffer import ReplayBuffer
    from offlinerlkit.dynamics import EnsembleDynamics
    from offlinerlkit.modules import ActorProb, Critic, EnsembleDynamicsModel, TanhDiagGaussian
    from offlinerlkit.nets import MLP
    from offlinerlkit.policy import COMBOPolicy, MOPOPolicy
    from offlinerlkit.policy_trainer import MBPolicyTrainer
    from offlinerlkit.utils.load_dataset import qlearning_dataset
    from offlinerlkit.utils.logger import Logger
    from offlinerlkit.utils.scaler import StandardScaler
    from offlinerlkit.utils.termination_fns import get_termination_fn

    where = Path(offlinerlkit.__file__).resolve()
    if path not in where.parents:
        raise CheckError(f"offlinerlkit was imported from {where}, not from the checkout {path}")
    return types.SimpleNamespace(
        MLP=MLP,
        ActorProb=ActorProb,
        Critic=Critic,
        TanhDiagGaussian=TanhDiagGaussian,
        EnsembleDynamicsModel=EnsembleDynamicsModel,
        EnsembleDynamics=EnsembleDynamics,
        StandardScaler=StandardScaler,
        get_termination_fn=get_termination_fn,
        qlearning_dataset=qlearning_dataset,
        ReplayBuffer=ReplayBuffer,
        Logger=Logger,
        MBPolicyTrainer=MBPolicyTrainer,
        COMBOPolicy=COMBOPolicy,
        MOPOPolicy=MOPOPolicy,
    )


# ------------------------------------------------------------------------------ env adapter
class OldGymEnv:
    """Our gymnasium env in the old gym API that Kit's ``MBPolicyTrainer`` calls."""

    def __init__(self, env_name: str) -> None:
        from domain_pipe.envs.make import make_env

        self._name = env_name
        self._env = make_env(env_name)
        self._next_seed: int | None = None
        self.observation_space = self._env.observation_space
        self.action_space = self._env.action_space

    def seed(self, seed: int) -> list[int]:
        """Old gym's ``env.seed``: the next reset starts the env's RNG from ``seed``."""
        self._next_seed = seed
        self.action_space.seed(seed)
        return [seed]

    def reset(self) -> np.ndarray:
        obs, _ = self._env.reset(seed=self._next_seed)
        self._next_seed = None
        return obs

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict]:
        obs, reward, terminated, truncated, info = self._env.step(action)
        if truncated and not terminated:
            info = {**info, "TimeLimit.truncated": True}  # as old gym's TimeLimit said it
        return obs, float(reward), bool(terminated or truncated), info

    def get_normalized_score(self, ret: float) -> float:
        """D4RL's normalised score / 100, as ``d4rl``'s env method returns it."""
        from domain_pipe.data.scores import normalized_score

        return normalized_score(self._name, ret) / 100.0


# ------------------------------------------------------------------------------ data adapter
def kit_dataset(kit: types.SimpleNamespace, path: Path) -> tuple[dict[str, np.ndarray], int]:
    """Our D4RL-layout file as Kit's ``qlearning_dataset(env, dataset=...)`` returns it (Kit's
    own function on our arrays: it drops timeout rows and the last row); also our row count."""
    from domain_pipe.data.d4rl import read_d4rl

    batch = read_d4rl(path)
    raw = {
        "observations": batch.observations,
        "actions": batch.actions,
        "next_observations": batch.next_observations,
        "rewards": batch.rewards,
        "terminals": batch.terminals,
        "timeouts": batch.timeouts,
    }
    return kit.qlearning_dataset(None, dataset=raw), len(batch)


# ------------------------------------------------------------------------------ Kit's policy
def seed_like_kit(seed: int) -> None:
    """run_combo.py's and run_mopo.py's global seeding (Kit side only)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.cuda.manual_seed_all(seed)
    torch.backends.cudnn.deterministic = True


def build_kit_policy(
    kit: types.SimpleNamespace, s: KitSettings, env: OldGymEnv, device: str
) -> tuple[Any, Any]:
    """Kit's ``COMBOPolicy`` or ``MOPOPolicy`` (actor, critics, α, its own dynamics) and the
    actor LR scheduler, as run_combo.py / run_mopo.py wire them."""
    obs_dim = int(np.prod(env.observation_space.shape))
    act_dim = int(np.prod(env.action_space.shape))
    actor_backbone = kit.MLP(input_dim=obs_dim, hidden_dims=list(s.hidden_dims))
    critics = [
        kit.Critic(kit.MLP(input_dim=obs_dim + act_dim, hidden_dims=list(s.hidden_dims)), device)
        for _ in range(2)
    ]
    dist = kit.TanhDiagGaussian(
        latent_dim=actor_backbone.output_dim,
        output_dim=act_dim,
        unbounded=True,
        conditioned_sigma=True,
        max_mu=env.action_space.high[0],
    )
    actor = kit.ActorProb(actor_backbone, dist, device)
    actor_optim = torch.optim.Adam(actor.parameters(), lr=s.actor_lr)
    critic_optims = [torch.optim.Adam(c.parameters(), lr=s.critic_lr) for c in critics]
    scheduler = None
    if s.lr_schedule == "cosine":
        scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(actor_optim, s.epoch)
    log_alpha = torch.zeros(1, requires_grad=True, device=device)
    alpha = (-act_dim, log_alpha, torch.optim.Adam([log_alpha], lr=s.alpha_lr))
    parts = (  # what both policies take first, in Kit's constructor order
        build_kit_dynamics(kit, s, obs_dim, act_dim, device),
        actor,
        critics[0],
        critics[1],
        actor_optim,
        critic_optims[0],
        critic_optims[1],
    )
    sac = {"tau": s.tau, "gamma": s.gamma, "alpha": alpha}
    if s.algo == "mopo":
        return kit.MOPOPolicy(*parts, **sac), scheduler
    policy = kit.COMBOPolicy(
        *parts,
        action_space=env.action_space,
        **sac,
        cql_weight=s.cql_weight,
        temperature=s.temperature,
        max_q_backup=s.max_q_backup,
        deterministic_backup=s.deterministic_backup,
        with_lagrange=s.with_lagrange,
        lagrange_threshold=s.lagrange_threshold,
        cql_alpha_lr=s.cql_alpha_lr,
        num_repeart_actions=s.num_repeat_actions,  # sic: Kit's spelling
        uniform_rollout=s.uniform_rollout,
        rho_s=s.rho_s,
    )
    return policy, scheduler


def build_kit_dynamics(
    kit: types.SimpleNamespace, s: KitSettings, obs_dim: int, act_dim: int, device: str
) -> Any:
    """Kit's ``EnsembleDynamics`` (untrained) with the env's termination function; MOPO's with
    its reward penalty c (run_mopo.py:150: "aleatoric", max over members of ‖σ‖)."""
    model = kit.EnsembleDynamicsModel(
        obs_dim=obs_dim,
        action_dim=act_dim,
        hidden_dims=list(s.dynamics_hidden_dims),
        num_ensemble=s.n_ensemble,
        num_elites=s.n_elites,
        weight_decays=list(s.dynamics_weight_decay),
        device=device,
    )
    optim = torch.optim.Adam(model.parameters(), lr=s.dynamics_lr)
    penalty = {"penalty_coef": s.penalty_coef} if s.algo == "mopo" else {}
    return kit.EnsembleDynamics(
        model, optim, kit.StandardScaler(), kit.get_termination_fn(task=s.task), **penalty
    )


def build_kit_buffers(
    kit: types.SimpleNamespace, s: KitSettings, data: dict, env: OldGymEnv, device: str
) -> tuple[Any, Any]:
    """Kit's real buffer (the dataset) and its model buffer (batch · H · retain epochs)."""
    shape, act_dim = env.observation_space.shape, int(np.prod(env.action_space.shape))

    def buffer(size: int) -> Any:
        return kit.ReplayBuffer(size, shape, np.float32, act_dim, np.float32, device)

    real = buffer(len(data["observations"]))
    real.load_dataset(data)
    return real, buffer(s.rollout_batch_size * s.rollout_length * s.model_retain_epochs)


@contextlib.contextmanager
def kit_logger(kit: types.SimpleNamespace, run_dir: Path) -> Iterator[Any]:
    """Kit's ``Logger`` on ``run_dir``; the console handler it always adds goes to /dev/null
    (record/consoleout_backup.txt has the same text)."""
    with open(os.devnull, "w") as devnull:
        with contextlib.redirect_stdout(devnull):
            logger = kit.Logger(str(run_dir), KIT_OUTPUTS)
        try:
            yield logger
        finally:
            logger.close()


def probe_lse_shape(policy: Any, real_buffer: Any, rows: int = 4) -> dict:
    """The shape Kit's ``COMBOPolicy.learn`` gives ``torch.logsumexp``: one update of a copy
    on ``rows`` real + ``rows`` "fake" (also real) rows, RNG states restored afterwards."""
    seen: list[tuple[int, ...]] = []
    original = torch.logsumexp

    def spy(x: torch.Tensor, *args: Any, **kwargs: Any) -> torch.Tensor:
        seen.append(tuple(x.shape))
        return original(x, *args, **kwargs)

    np_state, py_state = np.random.get_state(), random.getstate()
    with torch.random.fork_rng():
        probe = copy.deepcopy(policy)
        batch = {"real": real_buffer.sample(rows), "fake": real_buffer.sample(rows)}
        torch.logsumexp = spy
        try:
            probe.learn(batch)
        finally:
            torch.logsumexp = original
    np.random.set_state(np_state)
    random.setstate(py_state)
    states, repeats = 2 * rows, policy._num_repeat_actions  # rho_s mix: real + fake rows
    return {
        "states": states,
        "repeats": repeats,
        "lse_input_shape": list(seen[0]) if seen else None,
        "values_per_lse": seen[0][1] if seen else None,
        "shape_if_reshaped": [states, 3 * repeats, 1],
    }


@dataclass
class KitRun:
    seed: int
    curve: Curve
    run_dir: Path
    wall_s: float
    final_actor_lr: float
    lse_probe: dict | None


def run_kit_seed(
    kit: types.SimpleNamespace,
    s: KitSettings,
    data: dict,
    seed: int,
    device: str,
    work_dir: Path,
    probe: bool,
) -> KitRun:
    """One Kit run as run_combo.py's / run_mopo.py's ``train()``: seed, build, fit dynamics,
    train (the LSE probe: COMBO only)."""
    start = time.perf_counter()
    seed_like_kit(seed)
    env = OldGymEnv(s.env)
    env.seed(seed)
    policy, scheduler = build_kit_policy(kit, s, env, device)
    real, fake = build_kit_buffers(kit, s, data, env, device)
    lse = probe_lse_shape(policy, real) if probe and s.algo == "combo" else None
    run_dir = Path(tempfile.mkdtemp(prefix=f"kit-seed{seed}-", dir=work_dir))
    print(f"kit: seed {seed}: logs in {run_dir}", file=sys.stderr, flush=True)
    with kit_logger(kit, run_dir) as logger:
        logger.log_hyperparameters({**asdict(s), "seed": seed, "device": device})
        trainer = kit.MBPolicyTrainer(
            policy=policy,
            eval_env=env,
            real_buffer=real,
            fake_buffer=fake,
            logger=logger,
            rollout_setting=(s.rollout_freq, s.rollout_batch_size, s.rollout_length),
            epoch=s.epoch,
            step_per_epoch=s.step_per_epoch,
            batch_size=s.batch_size,
            real_ratio=s.real_ratio,
            eval_episodes=s.eval_episodes,
            lr_scheduler=scheduler,
        )
        print(f"kit: seed {seed}: fitting Kit's dynamics", file=sys.stderr, flush=True)
        policy.dynamics.train(
            real.sample_all(),
            logger,
            max_epochs=s.dynamics_max_epochs,
            max_epochs_since_update=s.max_epochs_since_update,
        )
        trainer.train()
    curve = read_kit_curve(run_dir / "record" / "policy_training_progress.csv")
    lr = float(policy.actor_optim.param_groups[0]["lr"])
    return KitRun(seed, curve, run_dir, time.perf_counter() - start, lr, lse)


def read_kit_curve(path: Path) -> Curve:
    """(timestep, normalised score) from Kit's policy_training_progress.csv."""
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    return [
        (int(float(row["timestep"])), float(row[KIT_SCORE])) for row in rows if row.get(KIT_SCORE)
    ]
