"""Peer check: OfflineRL-Kit's own COMBO beside ours, on our hopper-medium-replay data.

What it checks: whether our ``--algo combo`` (COMBO as published, on DOMAIN's engine) learns
like the reference implementation our published settings cite, OfflineRL-Kit (yihaosun1124,
commit e3ce697), when both train on the same dataset for the same gradient steps and are
evaluated at the same steps with the same number of episodes. It prints both learning curves
(D4RL normalised score) side by side with their difference, the settings each side used and
Kit's known quirks, and writes the curves as JSON and a PNG.

How the two sides run:

- Ours: the in-process CLI, ``domain-pipe train-policy --dataset hopper-medium-replay --algo
  combo --profile P --steps N --seed S --json`` (after ``dataset info`` / ``make-dataset
  hopper medium-replay``, cached in the store). Its curve is the artifact's ``eval.jsonl``
  (``step``, ``normalized_score``); its schedule (``eval_every``, ``eval_episodes``, the steps)
  is read from the artifact's manifest, and the dataset Kit gets is the very file the run read
  (the manifest's ``inputs.dataset``).
- Kit: its own classes, imported from a checkout (``--kit PATH``; by default the git mirror
  at /work/.mirror/yihaosun1124+OfflineRL-Kit/repo extracted at e3ce697 into
  $TMPDIR/offlinerl-kit-e3ce697), wired as ``run_example/run_combo.py`` wires them with its
  defaults and its suggested hypers for hopper-medium-replay-v2 (rollout length 5, CQL
  weight 0.5, rho_s mix, 256x256x256 nets, a 7-member / 5-elite 200x4 ensemble trained by
  Kit itself, real ratio 0.5, rollout batch 50000 every 1000 steps). None of Kit's code is
  copied here. Kit's ``MBPolicyTrainer`` runs ``epoch`` x ``step_per_epoch`` steps and
  evaluates after every epoch, so ``step_per_epoch`` = our ``eval_every`` and ``epoch`` = our
  steps / ``eval_every``, with our ``eval_episodes``. Kit's data is its own
  ``qlearning_dataset(env, dataset=...)`` applied to our file (read by ``read_d4rl``).
  Seeding is Kit's way, for the Kit side only: ``random``, ``numpy`` and ``torch`` are seeded
  globally (run_combo.py:106-111) just before Kit's networks are built, after our runs ended.

The adapter (ours, thin):

- ``OldGymEnv``: our gymnasium env (``make_env("hopper")``) in the old gym API Kit's trainer
  speaks: ``reset() -> obs``, ``step(a) -> (obs, reward, done, info)`` (done = terminated or
  truncated, as old gym's TimeLimit), ``seed(s)``, the spaces, and ``get_normalized_score(R)``
  = D4RL's score / 100, as d4rl returns it.
- Shims, put into ``sys.modules`` before Kit is imported and only for packages that are not
  installed (the run prints which were used):
    * ``gym``: Kit imports the old ``gym`` (absent; we use gymnasium) only for type hints
      evaluated at import (``gym.Env``, ``gym.spaces.Space``) and for
      ``gym.envs.mujoco.mujoco_env.MujocoEnv``, a hint of ``MujocoOracleDynamics``, which its
      ``dynamics/__init__.py`` imports but COMBO never uses. The shim maps ``Env`` and
      ``spaces`` to gymnasium's and gives ``MujocoEnv`` as an empty placeholder class.
    * ``torch.utils.tensorboard``: Kit's logger imports ``SummaryWriter`` at import time, and
      torch's module raises without the tensorboard package. The shim is a no-op writer; no
      "tensorboard" output is configured, so it is never called.
    * ``tqdm``: Kit's trainer wraps each epoch in ``tqdm(range(...), desc=...)`` and calls
      ``set_postfix``. The shim iterates and prints one line per epoch on stderr.
- Kit's logger writes into a fresh directory per seed (``--work-dir``): record/
  policy_training_progress.csv (Kit's curve is read from it), dynamics_training_progress.csv,
  consoleout_backup.txt (Kit's console, which is kept off our stdout) and hyper_param.json.

Kit's quirks this prints (verified at e3ce697; the line numbers are found in the checkout):

- Its conservative LSE: ``CQLPolicy.learn`` and ``COMBOPolicy.learn`` call
  ``value.reshape(batch_size, num_repeat, 1)`` in a loop and discard the result, so the
  values stay ``(batch_size * 10, 1)`` and ``torch.cat(..., 1)`` makes ``(batch_size * 10, 3)``:
  ``logsumexp(dim=1)`` runs over 3 values (one pi(s) action, one pi(s') action, one uniform
  action) per repeated sample, then the mean over the 10 repeats, instead of over 30 actions
  per state. The run measures this on Kit's own ``learn`` (the shape ``torch.logsumexp`` gets).
- Its actor LR: ``CosineAnnealingLR(actor_optim, epoch)`` stepped once per epoch, so the
  actor's LR anneals from 1e-4 to 0 over the run (over few epochs it is near 0 for much of
  it). ``--kit-lr-schedule constant`` drops the scheduler (our actor LR is constant).

Run (hours on a CPU at the cpu profile; the smoke profile is a minutes-long plumbing check):

    python benchmarks/peer_check_combo.py --profile cpu --steps 100000 --seeds 0 \\
        --store artifacts
    OMP_NUM_THREADS=1 python benchmarks/peer_check_combo.py --profile smoke --steps 200 \\
        --seeds 0 --store /tmp/peer_store --dynamics-max-epochs 2 --out /tmp/peer.png

Exit codes: 0 done, 2 a usage or input error (no Kit checkout, dataset not built with
--no-build, a schedule that gives no evaluation), 1 a stage of our pipeline failed.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import csv
import importlib.machinery
import importlib.util
import io
import json
import math
import os
import random
import shutil
import statistics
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

KIT_URL = "https://github.com/yihaosun1124/OfflineRL-Kit"
KIT_COMMIT = "e3ce697"  # the commit our published COMBO settings cite
KIT_MIRROR = Path("/work/.mirror/yihaosun1124+OfflineRL-Kit/repo")
KIT_CACHE = Path(tempfile.gettempdir()) / f"offlinerl-kit-{KIT_COMMIT}"
ENV_NAME = "hopper"
DATASET = "hopper-medium-replay"
KIT_TASK = "hopper-medium-replay-v2"  # Kit picks its termination function by the task name
KIT_OUTPUTS = {  # run_combo.py's output_config without "tb" (nothing to write it with)
    "consoleout_backup": "stdout",
    "policy_training_progress": "csv",
    "dynamics_training_progress": "csv",
}
KIT_SCORE = "eval/normalized_episode_reward"  # Kit's CSV column: D4RL score (x100)

Curve = list[tuple[int, float]]  # (gradient step, normalised score)


class CheckError(Exception):
    """A one-line error; ``code`` 2 for usage or input errors, 1 for a failed stage."""

    def __init__(self, message: str, code: int = 2) -> None:
        super().__init__(message)
        self.code = code


# ------------------------------------------------------------------------------ Kit's settings
@dataclass(frozen=True)
class KitSettings:
    """Kit's COMBO as run_example/run_combo.py builds it: its argparse defaults (lines 42-82)
    with the suggested hypers for hopper-medium-replay-v2 (line 32: rollout-length 5,
    cql-weight 0.5); the schedule (epoch, step_per_epoch, eval_episodes) is mapped from ours."""

    epoch: int
    step_per_epoch: int
    eval_episodes: int
    lr_schedule: str = "cosine"  # cosine: CosineAnnealingLR(actor_optim, epoch), as Kit runs it
    dynamics_max_epochs: int | None = None  # None: Kit's early stopping only
    rollout_batch_size: int = 50_000
    rollout_freq: int = 1000
    rollout_length: int = 5  # suggested for hopper-medium-replay-v2
    cql_weight: float = 0.5  # suggested for hopper-medium-replay-v2
    actor_lr: float = 1e-4
    critic_lr: float = 3e-4
    hidden_dims: tuple[int, ...] = (256, 256, 256)
    gamma: float = 0.99
    tau: float = 0.005
    auto_alpha: bool = True  # target entropy −act_dim, log α from 0 (α = 1)
    alpha_lr: float = 1e-4
    temperature: float = 1.0
    max_q_backup: bool = False
    deterministic_backup: bool = True
    with_lagrange: bool = False
    lagrange_threshold: float = 10.0
    cql_alpha_lr: float = 3e-4
    num_repeat_actions: int = 10
    uniform_rollout: bool = False
    rho_s: str = "mix"
    dynamics_lr: float = 1e-3
    dynamics_hidden_dims: tuple[int, ...] = (200, 200, 200, 200)
    dynamics_weight_decay: tuple[float, ...] = (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4)
    n_ensemble: int = 7
    n_elites: int = 5
    model_retain_epochs: int = 5
    real_ratio: float = 0.5
    batch_size: int = 256
    max_epochs_since_update: int = 5  # dynamics.train(..., max_epochs_since_update=5)

    @property
    def steps(self) -> int:
        return self.epoch * self.step_per_epoch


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
    module = types.ModuleType(name, "peer_check_combo.py shim: only what OfflineRL-Kit uses")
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
    from offlinerlkit.policy import COMBOPolicy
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


# ------------------------------------------------------------------------------ Kit's COMBO
def seed_like_kit(seed: int) -> None:
    """run_combo.py's global seeding (Kit side only)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.cuda.manual_seed_all(seed)
    torch.backends.cudnn.deterministic = True


def build_kit_policy(
    kit: types.SimpleNamespace, s: KitSettings, env: OldGymEnv, device: str
) -> tuple[Any, Any]:
    """Kit's ``COMBOPolicy`` (actor, critics, α, its own dynamics) and the actor LR scheduler."""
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
    policy = kit.COMBOPolicy(
        build_kit_dynamics(kit, s, obs_dim, act_dim, device),
        actor,
        critics[0],
        critics[1],
        actor_optim,
        critic_optims[0],
        critic_optims[1],
        action_space=env.action_space,
        tau=s.tau,
        gamma=s.gamma,
        alpha=alpha,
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
    """Kit's ``EnsembleDynamics`` (untrained) with the hopper termination function."""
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
    return kit.EnsembleDynamics(
        model, optim, kit.StandardScaler(), kit.get_termination_fn(task=KIT_TASK)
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
    """One Kit COMBO run as run_combo.py's ``train()``: seed, build, fit dynamics, train."""
    start = time.perf_counter()
    seed_like_kit(seed)
    env = OldGymEnv(ENV_NAME)
    env.seed(seed)
    policy, scheduler = build_kit_policy(kit, s, env, device)
    real, fake = build_kit_buffers(kit, s, data, env, device)
    lse = probe_lse_shape(policy, real) if probe else None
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


# ------------------------------------------------------------------------------ our side
@dataclass
class OurRun:
    seed: int
    key: str
    cached: bool
    curve: Curve
    params: dict  # the train-policy params as run (method, seed, precision, compile)
    model_params: dict  # the fit-model params of its dynamics model
    dataset_path: Path
    dataset_key: str
    dataset_meta: dict
    wall_s: float | None


def run_cli(argv: list[str]) -> dict:
    """``domain-pipe ARGV`` in this process; its one JSON result (--json), or CheckError with
    the CLI's message and exit code."""
    from domain_pipe.cli import main

    out, code = io.StringIO(), 0
    with contextlib.redirect_stdout(out):
        try:
            main(argv)
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    lines = [line for line in out.getvalue().splitlines() if line.strip()]
    try:
        result = json.loads(lines[-1]) if lines else {}
    except ValueError:
        result = {"error": lines[-1]}
    if code != 0:
        name = " ".join(argv[:2]) if argv[0] == "dataset" else argv[0]
        raise CheckError(f"domain-pipe {name}: {result.get('error', 'failed')}", code)
    return result


def store_args(args: argparse.Namespace) -> list[str]:
    return ["--profile", args.profile] + (["--store", str(args.store)] if args.store else [])


def ensure_dataset(args: argparse.Namespace) -> None:
    """``dataset info``; ``make-dataset hopper medium-replay`` (cached) when it is not built,
    or CheckError with --no-build."""
    info = run_cli(["dataset", "info", DATASET, *store_args(args), "--json"])
    if info.get("built"):
        return
    if args.no_build:
        raise CheckError(f"--no-build: {info.get('message', f'{DATASET} is not built')}")
    print(f"ours: building {DATASET} ({', '.join(info.get('would_build', []))})", file=sys.stderr)
    compute = ["--threads", str(args.threads), "--device", args.device]
    run_cli(["make-dataset", ENV_NAME, "medium-replay", *store_args(args), *compute, "--json"])


def run_ours(args: argparse.Namespace, seed: int) -> OurRun:
    """Our COMBO, one seed, through the CLI; its curve, params, model and dataset."""
    from domain_pipe.store.store import Store

    argv = ["train-policy", "--dataset", DATASET, "--algo", "combo", "--seed", str(seed)]
    argv += store_args(args) + ["--threads", str(args.threads), "--device", args.device]
    argv += (["--steps", str(args.steps)] if args.steps else []) + ["--json"]
    for assignment in args.set or []:
        argv += ["--set", assignment]
    result = run_cli(argv)
    store = Store(Path(result["path"]).parent.parent)
    ref = store.get("train-policy", result["key"])
    inputs = ref.manifest["inputs"]
    dataset, model = store.get(**inputs["dataset"]), store.get(**inputs["model"])
    if dataset is None or not dataset.file("dataset").is_file():
        raise CheckError(f"the dataset of train-policy {ref.key} is missing from {store.root}")
    return OurRun(
        seed=seed,
        key=ref.key,
        cached=bool(result.get("cached")),
        curve=read_our_curve(ref.file("eval_log")),
        params=ref.manifest["params"],
        model_params=model.manifest["params"] if model else {},
        dataset_path=dataset.file("dataset"),
        dataset_key=dataset.key,
        dataset_meta=dataset.manifest.get("dataset") or {},
        wall_s=(ref.manifest.get("timing") or {}).get("wall_s"),
    )


def read_our_curve(path: Path) -> Curve:
    """(step, normalised score) from our eval.jsonl."""
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [
        (int(r["step"]), float(r["normalized_score"]))
        for r in records
        if r.get("normalized_score") is not None
    ]


def kit_settings(args: argparse.Namespace, runs: list[OurRun]) -> KitSettings:
    """Kit's schedule from ours (step_per_epoch = eval_every, epoch = steps // eval_every)."""
    methods = [r.params["method"] for r in runs]
    schedule = {(m["total_steps"], m["eval_every"], m["eval_episodes"]) for m in methods}
    if len(schedule) != 1 or len({r.dataset_key for r in runs}) != 1:
        raise CheckError(f"our seeds ran different schedules or datasets: {sorted(schedule)}")
    total, every, episodes = schedule.pop()
    if total < every:
        raise CheckError(f"{total} steps < eval_every {every}: no evaluation on either side")
    if total % every:
        print(
            f"note: {total} steps is not a multiple of eval_every {every}; Kit runs "
            f"{total // every * every}",
            file=sys.stderr,
        )
    return KitSettings(
        epoch=total // every,
        step_per_epoch=every,
        eval_episodes=episodes,
        lr_schedule=args.kit_lr_schedule,
        dynamics_max_epochs=args.dynamics_max_epochs,
        rollout_batch_size=args.kit_rollout_batch,
        rollout_freq=args.kit_rollout_freq,
    )


# ------------------------------------------------------------------------------ reporting
def by_step(curves: list[Curve]) -> dict[int, list[float]]:
    table: dict[int, list[float]] = {}
    for curve in curves:
        for step, score in curve:
            table.setdefault(step, []).append(score)
    return table


def mean_std(values: list[float]) -> tuple[float, float | None]:
    """Mean and sample std (n − 1; None for one value)."""
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else None


def cell(values: list[float] | None) -> str:
    if not values:
        return "—"
    mean, std = mean_std(values)
    return f"{mean:7.2f}" + (f" ± {std:5.2f}" if std is not None else "")


def print_table(ours: dict[int, list[float]], kit: dict[int, list[float]]) -> dict:
    """step | ours | Kit | ours − Kit; returns the difference at the last common step and of
    the mean over the last 3 common steps (None without common steps)."""
    print(f"\n{'step':>8} | {'ours':>15} | {'Kit':>15} | {'ours - Kit':>10}")
    print("-" * 58)
    for step in sorted(set(ours) | set(kit)):
        o, k = ours.get(step), kit.get(step)
        diff = f"{mean_std(o)[0] - mean_std(k)[0]:10.2f}" if o and k else f"{'—':>10}"
        print(f"{step:8d} | {cell(o):>15} | {cell(k):>15} | {diff}")
    common = sorted(set(ours) & set(kit))
    if not common:
        print("no evaluation step in common")
        return {"last_step": None, "last": None, "last3": None}

    def gap(steps: list[int]) -> float:
        return statistics.fmean(mean_std(ours[s])[0] - mean_std(kit[s])[0] for s in steps)

    result = {"last_step": common[-1], "last": gap(common[-1:]), "last3": gap(common[-3:])}
    print(
        f"\ndifference (ours − Kit) at the last evaluation, step {common[-1]}: "
        f"{result['last']:+.2f}"
    )
    print(
        f"difference of the means over the last {len(common[-3:])} evaluations: "
        f"{result['last3']:+.2f}"
    )
    return result


def our_settings(run: OurRun) -> dict:
    """What our COMBO ran with, from its manifest (and its dynamics model's)."""
    m, sac = run.params["method"], run.params["method"]["sac"]
    ens = run.model_params.get("ensemble", {})
    return {
        "algo": m["algo"],
        "cql_lambda (β)": m["cql_lambda"],
        "rollout_length": m["rollout_length"],
        "penalty_states": m["penalty_states"],
        "lse actions per state": m["num_random_actions"]
        + m["num_policy_actions"]
        + m["num_next_actions"],
        "backup": "entropy" if sac["backup_entropy"] else "deterministic",
        "actor/critic hidden": f"{sac['actor_hidden']} / {sac['critic_hidden']}",
        "lr actor/critic/alpha": f"{sac['lr_actor']} / {sac['lr_critic']} / {sac['lr_alpha']}"
        " (constant)",
        "batch / real_ratio": f"{sac['batch_size']} / {m['real_ratio']}",
        "rollout_batch / every": f"{m['rollout_batch']} / {m['rollout_every']}",
        "model_retain_epochs": m["model_retain_epochs"],
        "steps / eval_every / eval_episodes": f"{m['total_steps']} / {m['eval_every']} / "
        f"{m['eval_episodes']} (deterministic, one reset seed per episode)",
        "dynamics": f"{ens.get('num_members')} members / {ens.get('num_elites')} elites, "
        f"{ens.get('hidden')}, lr {ens.get('lr')}, max_epochs {ens.get('max_epochs')}",
        "precision": run.params.get("precision"),
    }


def print_settings(title: str, settings: dict) -> None:
    print(f"\n{title}")
    for name, value in settings.items():
        print(f"  {name:<36} {value}")


def kit_settings_text(s: KitSettings, kept: int, total: int) -> dict:
    mean_lr = s.actor_lr * (
        statistics.fmean((1 + math.cos(math.pi * e / s.epoch)) / 2 for e in range(s.epoch))
        if s.lr_schedule == "cosine"
        else 1.0
    )
    return {
        "algo": "COMBOPolicy (OfflineRL-Kit)",
        "cql_weight (β)": s.cql_weight,
        "rollout_length": s.rollout_length,
        "rho_s": s.rho_s,
        "num_repeat_actions": f"{s.num_repeat_actions} (x3 sets; LSE over 3 per sample, below)",
        "backup": "deterministic" if s.deterministic_backup else "entropy",
        "hidden": list(s.hidden_dims),
        "lr actor/critic/alpha": f"{s.actor_lr} / {s.critic_lr} / {s.alpha_lr}",
        "actor lr schedule": f"{s.lr_schedule}"
        + (
            f" over {s.epoch} epochs (mean applied {mean_lr:.3g})"
            if s.lr_schedule == "cosine"
            else ""
        ),
        "batch / real_ratio": f"{s.batch_size} / {s.real_ratio}",
        "rollout_batch / freq": f"{s.rollout_batch_size} / {s.rollout_freq}",
        "model_retain_epochs": f"{s.model_retain_epochs} (buffer "
        f"{s.rollout_batch_size * s.rollout_length * s.model_retain_epochs})",
        "epoch x step_per_epoch / eval_episodes": f"{s.epoch} x {s.step_per_epoch} / "
        f"{s.eval_episodes} (deterministic, env seeded once)",
        "dynamics": f"{s.n_ensemble} members / {s.n_elites} elites, "
        f"{list(s.dynamics_hidden_dims)}, lr {s.dynamics_lr}, max_epochs "
        f"{s.dynamics_max_epochs}, patience {s.max_epochs_since_update}",
        "data": f"Kit's qlearning_dataset kept {kept} of our {total} rows",
    }


def find_line(path: Path, needle: str) -> str:
    """``file:line`` of the first line of ``path`` that holds ``needle`` (``file:?`` if none)."""
    try:
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if needle in line:
                return f"{path.name}:{number}"
    except OSError:
        pass
    return f"{path.name}:?"


def print_quirks(kit_dir: Path, probe: dict | None, s: KitSettings, final_lr: float) -> None:
    src = kit_dir / "offlinerlkit"
    combo, cql = (
        src / "policy" / "model_based" / "combo.py",
        src / "policy" / "model_free" / "cql.py",
    )
    trainer = src / "policy_trainer" / "mb_policy_trainer.py"
    reshape = "value.reshape(batch_size, self._num_repeat_actions, 1)"
    print("\nKit's known quirks")
    print(
        f"  LSE: {find_line(combo, reshape)} and {find_line(cql, reshape)} discard the "
        f"reshape; {find_line(combo, 'cat_q1 = torch.cat')} cats (B*10, 1) values along dim "
        f"1 and {find_line(combo, 'torch.logsumexp(cat_q1')} takes logsumexp(dim=1): over 3 "
        "values per repeated sample (pi(s), pi(s'), uniform), not over 30 actions per state"
    )
    if probe and probe["lse_input_shape"]:
        print(
            f"       measured on Kit's COMBOPolicy.learn: {probe['states']} states x "
            f"{probe['repeats']} repeats -> logsumexp input {tuple(probe['lse_input_shape'])}"
            f", {probe['values_per_lse']} values per LSE (with the reshape it would be "
            f"{tuple(probe['shape_if_reshaped'])})"
        )
    run_combo = kit_dir / "run_example" / "run_combo.py"
    print(
        f"  actor LR: {find_line(run_combo, 'CosineAnnealingLR')} CosineAnnealingLR(actor_optim,"
        f" epoch), stepped once per epoch at {find_line(trainer, 'lr_scheduler.step()')}: "
        f"1e-4 -> 0 over the run; this run: {s.lr_schedule}, final actor LR {final_lr:.3g}"
    )


def plot(
    path: Path,
    ours: dict[int, list[float]],
    kit: dict[int, list[float]],
    title: str,
    kit_label: str,
) -> None:
    """Both curves (mean, and a ±1 sample-std band over seeds when there are several)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.8))
    lowest = 0.0
    for table, label, color in (
        (ours, "ours (domain-pipe --algo combo)", "C0"),
        (kit, kit_label, "C3"),
    ):
        if not table:
            continue
        steps = sorted(table)
        stats = [mean_std(table[s]) for s in steps]
        means = np.array([m for m, _ in stats])
        ax.plot(steps, means, marker="o", color=color, label=label)
        if all(sd is not None for _, sd in stats):
            sds = np.array([sd for _, sd in stats])
            ax.fill_between(steps, means - sds, means + sds, color=color, alpha=0.2)
            lowest = min(lowest, float((means - sds).min()))
        lowest = min(lowest, float(means.min()))
    ax.set_ylim(bottom=lowest)
    ax.set_xlim(left=0)
    ax.set_xlabel("gradient steps")
    ax.set_ylabel("D4RL normalised score")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------------------ main
def parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"seeds must be integers like 0,1,2, got {text!r}"
        ) from None
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"seeds must be distinct integers >= 0, got {text!r}")
    return seeds


def positive(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return value


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description="Run OfflineRL-Kit's own COMBO (imported from a checkout) and our "
        "`train-policy --algo combo` on our generated hopper-medium-replay dataset at the same "
        "gradient steps, evaluations and episodes; print both learning curves side by side "
        "and write them as JSON and a PNG. See the module docstring for the adapter and shims.",
        epilog="example: OMP_NUM_THREADS=1 python benchmarks/peer_check_combo.py --profile cpu "
        "--steps 100000 --seeds 0 --store artifacts",
    )
    p.add_argument(
        "--profile", default="cpu", help="our budget profile: smoke | cpu | paper [default: cpu]"
    )
    p.add_argument("--steps", type=positive, help="gradient steps [default: the profile's]")
    p.add_argument(
        "--seeds", type=parse_seeds, default=[0], help="seeds, e.g. 0 or 0,1,2 [default: 0]"
    )
    p.add_argument("--store", type=Path, help="our artifact store [default: the CLI's]")
    p.add_argument(
        "--set",
        action="append",
        metavar="FIELD=VALUE",
        help="passed to our train-policy as --set (repeatable)",
    )
    p.add_argument(
        "--no-build",
        action="store_true",
        help="do not build the dataset: exit 2 when it is not in the store",
    )
    p.add_argument(
        "--kit",
        type=Path,
        help=f"an OfflineRL-Kit checkout [default: the mirror at {KIT_MIRROR} "
        f"extracted at {KIT_COMMIT} into {KIT_CACHE}]",
    )
    p.add_argument(
        "--kit-lr-schedule",
        choices=("cosine", "constant"),
        default="cosine",
        help="Kit's actor LR: cosine over the epochs, as Kit runs it [default], or constant",
    )
    p.add_argument(
        "--dynamics-max-epochs",
        type=positive,
        help="cap Kit's dynamics training (EnsembleDynamics.train max_epochs) "
        "[default: none, Kit's early stopping]",
    )
    p.add_argument(
        "--kit-rollout-batch",
        type=positive,
        default=50_000,
        help="Kit's rollout batch [default: 50000, run_combo.py's]",
    )
    p.add_argument(
        "--kit-rollout-freq",
        type=positive,
        default=1000,
        help="Kit's steps between rollouts [default: 1000, run_combo.py's]",
    )
    p.add_argument(
        "--device",
        choices=("auto", "cpu", "cuda"),
        default="cpu",
        help="both sides' device; auto: cuda when available [default: cpu]",
    )
    p.add_argument(
        "--threads", type=positive, default=1, help="torch.set_num_threads, both sides [default: 1]"
    )
    p.add_argument(
        "--work-dir",
        type=Path,
        default=Path(tempfile.gettempdir()) / "peer-check-combo",
        help="where Kit's logs go, one fresh directory per seed [default: %(default)s]",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("docs/peer-check-combo.png"),
        help="the PNG of both curves [default: %(default)s]",
    )
    p.add_argument(
        "--json-out", type=Path, help="the JSON of both curves [default: --out with .json]"
    )
    return p.parse_args(argv)


def resolve_device(device: str) -> str:
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise CheckError("--device cuda: no CUDA device")
    return device


def title_of(args: argparse.Namespace, runs: list[OurRun], s: KitSettings) -> str:
    source = str(runs[0].dataset_meta.get("source") or "")
    data = f"{DATASET} ({'generated by domain-pipe' if source.startswith('generated') else source})"
    n = len(args.seeds)
    band = ", band ±1 sample std" if n > 1 else ""
    return (
        f"COMBO, ours vs OfflineRL-Kit, on {data}\nprofile {args.profile}, {s.steps} steps, "
        f"seed{'s' if n > 1 else ''} {','.join(map(str, args.seeds))}, {s.eval_episodes} eval "
        f"episode{'s' if s.eval_episodes > 1 else ''} per point, n = {n} "
        f"seed{'s' if n > 1 else ''}{band}"
    )


@dataclass
class Comparison:
    """Everything one check ran: both sides' runs and the settings they ran with."""

    args: argparse.Namespace
    kit_dir: Path
    commit: str
    shims: list[str]
    settings: KitSettings
    ours: list[OurRun]
    kits: list[KitRun]
    rows: int  # our dataset's rows
    kit_rows: int  # the rows Kit's qlearning_dataset kept
    wall_s: dict[str, float]


def run_both(args: argparse.Namespace) -> Comparison:
    """Our COMBO for every seed (through the CLI), then Kit's for every seed."""
    started = time.perf_counter()
    kit_dir = kit_checkout(args.kit)  # checked first: a missing checkout fails in seconds
    commit = kit_commit(kit_dir)
    print(f"kit: OfflineRL-Kit {commit} at {kit_dir}", file=sys.stderr)
    if commit != KIT_COMMIT:
        print(
            f"note: our COMBO settings cite Kit {KIT_COMMIT}; this checkout is {commit}",
            file=sys.stderr,
        )
    ensure_dataset(args)
    ours = [run_ours(args, seed) for seed in args.seeds]
    ours_s = time.perf_counter() - started
    settings = kit_settings(args, ours)
    shims = install_shims()  # only now: our runs never see a shim
    kit = import_kit(kit_dir)
    data, rows = kit_dataset(kit, ours[0].dataset_path)
    args.work_dir.mkdir(parents=True, exist_ok=True)
    kits = [
        run_kit_seed(kit, settings, data, seed, args.device, args.work_dir, probe=i == 0)
        for i, seed in enumerate(args.seeds)
    ]
    total_s = time.perf_counter() - started
    wall = {"ours": ours_s, "kit": total_s - ours_s, "total": total_s}
    kit_rows = len(data["observations"])
    return Comparison(args, kit_dir, commit, shims, settings, ours, kits, rows, kit_rows, wall)


def report(c: Comparison) -> dict:
    """Print the table, both sides' settings and Kit's quirks; returns the differences."""
    first = c.ours[0]
    print(
        f"\nCOMBO on {DATASET}: ours (domain-pipe) vs OfflineRL-Kit {c.commit}, D4RL "
        f"normalised score; profile {c.args.profile}, seeds {c.args.seeds}"
    )
    print(f"dataset: {first.dataset_path} ({first.dataset_meta.get('source')}, {c.rows} rows)")
    for r in c.ours:
        how = "reused cached artifact" if r.cached else "built"
        print(f"ours seed {r.seed}: train-policy {r.key} ({how})")
    difference = print_table(by_step([r.curve for r in c.ours]), by_step([k.curve for k in c.kits]))
    print_settings("ours (from the train-policy and fit-model manifests)", our_settings(first))
    kit_text = kit_settings_text(c.settings, c.kit_rows, c.rows)
    print_settings(f"OfflineRL-Kit {c.commit} (run_combo.py, hopper-medium-replay-v2)", kit_text)
    print(f"  {'shims':<36} {'; '.join(c.shims) or 'none (all installed)'}")
    print_quirks(c.kit_dir, c.kits[0].lse_probe, c.settings, c.kits[0].final_actor_lr)
    return difference


def payload(c: Comparison, difference: dict) -> dict:
    """The JSON of both curves, with what each side ran."""
    first = c.ours[0]
    dataset = {"name": DATASET, "path": first.dataset_path, "key": first.dataset_key}
    dataset |= {**first.dataset_meta, "rows": c.rows, "kit_rows": c.kit_rows}
    return {
        "dataset": dataset,
        "profile": c.args.profile,
        "seeds": c.args.seeds,
        "steps": c.settings.steps,
        "eval_every": c.settings.step_per_epoch,
        "eval_episodes": c.settings.eval_episodes,
        "ours": {"settings": our_settings(first), "runs": [asdict(r) for r in c.ours]},
        "kit": {
            "commit": c.commit,
            "checkout": c.kit_dir,
            "shims": c.shims,
            "settings": asdict(c.settings),
            "runs": [asdict(k) for k in c.kits],
        },
        "difference_ours_minus_kit": difference,
        "wall_s": c.wall_s,
    }


def check(args: argparse.Namespace) -> None:
    torch.set_num_threads(args.threads)
    args.device = resolve_device(args.device)
    c = run_both(args)
    difference = report(c)
    label = f"OfflineRL-Kit {c.commit} COMBO (actor LR {c.settings.lr_schedule})"
    ours, kit = by_step([r.curve for r in c.ours]), by_step([k.curve for k in c.kits])
    plot(args.out, ours, kit, title_of(args, c.ours, c.settings), label)
    json_path = args.json_out or args.out.with_suffix(".json")
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(payload(c, difference), indent=1, default=str) + "\n")
    print(f"\nwrote {args.out} and {json_path}")
    w = c.wall_s
    print(f"wall time: ours {w['ours']:.0f} s, Kit {w['kit']:.0f} s, total {w['total']:.0f} s")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        check(args)
    except CheckError as e:
        print(f"error: {e}", file=sys.stderr)
        return e.code
    return 0


if __name__ == "__main__":
    sys.exit(main())
