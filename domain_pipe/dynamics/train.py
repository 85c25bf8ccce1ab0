"""Fitting the Gaussian ensemble (docs/design.md §4) with early stopping, elites and resumable
state.

Decisions (MBPO's ``BNN.train``, which docs/design.md §4 follows):
- holdout: ``min(int(holdout_fraction · N), max_holdout)`` transitions drawn at random (from
  the generator) before anything else; the input scaler is fitted on the training part only;
- minibatches: with ``config.bootstrap`` (default) each member gets one bootstrap resample of the
  training set (N_train indices drawn with replacement, once), re-shuffled independently per
  member every epoch, exactly like MBPO's ``randint`` + ``shuffle_rows``; ``bootstrap=False``
  gives each member an independent permutation of the full training set every epoch. The last,
  smaller batch of an epoch is used (MBPO's ``ceil``);
- early stopping: member i "improves" when its holdout MSE drops below
  ``best_i · (1 − improvement_threshold)``; training stops once ``patience`` epochs in a row had
  no improving member (mbrl-lib's ``>=``; MBPO's TF code stops one epoch later), or at
  ``max_epochs``;
- best weights: each member's layer weights are snapshotted at its own best epoch (MBPO); the
  shared log-variance bounds at the last epoch in which any member improved;
- elites: the ``num_elites`` members with the lowest holdout MSE of the restored best weights.

All randomness comes from one CPU ``torch.Generator``; ``EnsembleTrainer.state_dict()`` holds
the generator state, so a run resumed from any epoch's checkpoint is bit-identical on CPU.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from domain_pipe.core.errors import StageError, UserError
from domain_pipe.core.precision import autocast
from domain_pipe.data.batch import TransitionBatch
from domain_pipe.dynamics.ensemble import GaussianEnsemble, make_targets
from domain_pipe.dynamics.ensemble_config import EnsembleConfig
from domain_pipe.store.stage import make_params, params_dict

MODEL_FORMAT = "domain-pipe/gaussian-ensemble"
MODEL_VERSION = 1


@dataclass
class FitResult:
    """Outcome of ``fit_ensemble``.

    model: the ensemble with each member's best weights; elites: member indices, best first;
    curves: one dict per epoch (see ``EnsembleTrainer.step_epoch``); holdout_mse / holdout_nll:
    per member, of the returned weights; epochs: epochs run; stopped_early: patience ran out.
    """

    model: GaussianEnsemble
    elites: list[int]
    curves: list[dict]
    holdout_mse: list[float]
    holdout_nll: list[float]
    epochs: int
    stopped_early: bool


def _split_sizes(n: int, config: EnsembleConfig) -> tuple[int, int]:
    """(n_train, n_holdout) for n transitions; UserError when either would be empty."""
    n_holdout = min(int(n * config.holdout_fraction), config.max_holdout)
    if n_holdout < 1 or n - n_holdout < 1:
        raise UserError(
            f"{n} transitions are too few to hold out {config.holdout_fraction:.0%} "
            "for the model fit"
        )
    return n - n_holdout, n_holdout


def _batch_tensors(batch: TransitionBatch, device: torch.device) -> tuple[Tensor, Tensor, Tensor]:
    """obs (N, o), act (N, a), targets [s' − s, r] (N, o + 1) as float32 on ``device``."""
    as_t = lambda x: torch.as_tensor(x, dtype=torch.float32, device=device)  # noqa: E731
    obs, act = as_t(batch.observations), as_t(batch.actions)
    return obs, act, make_targets(obs, as_t(batch.rewards), as_t(batch.next_observations))


class EnsembleTrainer:
    """One ensemble fit, one epoch at a time, with a checkpointable state.

    Args:
        batch: the offline transitions.
        config: ensemble and training hyper-parameters.
        generator: CPU RNG for the initialisation, the holdout split, bootstrap and shuffles.
        device: where the model and the data live during training.
    """

    def __init__(
        self,
        batch: TransitionBatch,
        config: EnsembleConfig,
        generator: torch.Generator,
        device: torch.device | str = "cpu",
        precision: str = "fp32",
    ) -> None:
        if generator.device.type != "cpu":
            raise ValueError(
                "EnsembleTrainer needs a CPU torch.Generator (indices are drawn on CPU)"
            )
        self.config, self.generator, self.device = config, generator, torch.device(device)
        self.precision = precision
        autocast(precision, self.device)  # an unknown precision fails here, not mid-fit
        self.num_transitions = len(batch)
        n_train, n_holdout = _split_sizes(self.num_transitions, config)
        self.model = GaussianEnsemble(batch.obs_dim, batch.act_dim, config, generator, self.device)
        perm = torch.randperm(self.num_transitions, generator=generator)
        self.holdout_index, self.train_index = (
            perm[:n_holdout],
            perm[n_holdout:],
        )  # (H,), (N_train,)
        e = config.num_members
        self.member_rows = (
            torch.randint(n_train, (e, n_train), generator=generator)
            if config.bootstrap
            else torch.arange(n_train).expand(e, n_train).contiguous()
        )  # (E, N_train)
        self._batch = batch
        self._set_data(batch)
        self.model.fit_scaler(torch.cat([self.train_obs, self.train_act], dim=-1))
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.lr, fused=True)
        self.epoch, self.epochs_since_update = 0, 0
        self.best_mse = torch.full((e,), float("inf"), device=self.device)  # (E,)
        self.best_state = self._snapshot()
        self.curves: list[dict] = []

    def _set_data(self, batch: TransitionBatch) -> None:
        """Training and holdout tensors on the device, from the stored split."""
        obs, act, targets = _batch_tensors(batch, self.device)
        train, hold = self.train_index.to(self.device), self.holdout_index.to(self.device)
        self.train_obs, self.train_act, self.train_targets = obs[train], act[train], targets[train]
        self.holdout = (obs[hold], act[hold], targets[hold])

    def _snapshot(self) -> dict[str, Tensor]:
        """Detached copies of every parameter (the best-weights store)."""
        return {name: p.detach().clone() for name, p in self.model.named_parameters()}

    @property
    def done(self) -> bool:
        """True once patience ran out or ``max_epochs`` were run."""
        capped = self.config.max_epochs is not None and self.epoch >= self.config.max_epochs
        return capped or self.stopped_early

    @property
    def stopped_early(self) -> bool:
        return self.epochs_since_update >= self.config.patience

    def _epoch_rows(self) -> Tensor:
        """This epoch's training-row order per member: (E, N_train) on the device."""
        keys = torch.rand(self.member_rows.shape, generator=self.generator)  # (E, N_train)
        return self.member_rows.gather(1, keys.argsort(dim=1)).to(self.device)

    def _train_one_epoch(self) -> tuple[Tensor, Tensor]:
        """Gradient steps over one pass.
        Returns: mean total loss (), mean NLL term per member (E,)."""
        rows = self._epoch_rows()  # (E, N_train)
        total = torch.zeros((), device=self.device)
        nll_sum = torch.zeros(self.config.num_members, device=self.device)
        starts = range(0, rows.shape[1], self.config.batch_size)
        for start in starts:
            idx = rows[:, start : start + self.config.batch_size]  # (E, b)
            with autocast(self.precision, self.device):
                loss, nll = self.model.loss(
                    self.train_obs[idx], self.train_act[idx], self.train_targets[idx]
                )
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            total += loss.detach()
            nll_sum += nll
        return total / len(starts), nll_sum / len(starts)

    @torch.no_grad()
    def _update_best(self, mse: Tensor) -> Tensor:
        """Snapshot improving members (per-member rows; shared bounds if any improved).
        Returns (E,) bool."""
        improved = mse < self.best_mse * (1.0 - self.config.improvement_threshold)  # (E,)
        any_improved = improved.any()
        for name, param in self.model.named_parameters():
            if param.dim() == 3:  # (E, in, out) weights, (E, 1, out) biases
                mask = improved.view(-1, 1, 1)
            else:  # shared (1, out) log-variance bounds
                mask = any_improved
            self.best_state[name] = torch.where(mask, param.detach(), self.best_state[name])
        self.best_mse = torch.where(improved, mse, self.best_mse)
        return improved

    def step_epoch(self) -> dict:
        """Train one epoch, score the holdout, update the best weights and the patience counter.

        Returns: the epoch's record (also appended to ``curves``): epoch, train_loss (float),
        train_nll / holdout_mse / holdout_nll / improved (per-member lists), epochs_since_update,
        wall_s.
        """
        began = time.perf_counter()
        self.model.train()
        train_loss, train_nll = self._train_one_epoch()
        mse, nll = self.model.evaluate(*self.holdout)  # (E,), (E,)
        improved = self._update_best(mse)
        improved_list = improved.tolist()  # the one host sync of the epoch
        self.epochs_since_update = 0 if any(improved_list) else self.epochs_since_update + 1
        self.epoch += 1
        record = {
            "epoch": self.epoch,
            "train_loss": float(train_loss),
            "train_nll": train_nll.tolist(),
            "holdout_mse": mse.tolist(),
            "holdout_nll": nll.tolist(),
            "improved": improved_list,
            "epochs_since_update": self.epochs_since_update,
            "wall_s": time.perf_counter() - began,
        }
        self.curves.append(record)
        return record

    def finish(self) -> FitResult:
        """Load every member's best weights into ``model``, score them, pick the elites."""
        with torch.no_grad():
            for name, param in self.model.named_parameters():
                param.copy_(self.best_state[name])
        mse, nll = self.model.evaluate(*self.holdout)
        self.model.eval()
        return FitResult(
            model=self.model,
            elites=select_elites(mse, self.config.num_elites),
            curves=list(self.curves),
            holdout_mse=mse.tolist(),
            holdout_nll=nll.tolist(),
            epochs=self.epoch,
            stopped_early=self.stopped_early,
        )

    def state_dict(self) -> dict:
        """Everything needed to resume bit-for-bit; plain tensors / numbers / lists
        (weights_only-safe)."""
        cpu = lambda d: {k: v.detach().to("cpu", copy=True) for k, v in d.items()}  # noqa: E731
        return {
            "config": params_dict(self.config),
            "num_transitions": self.num_transitions,
            "epoch": self.epoch,
            "epochs_since_update": self.epochs_since_update,
            "model": cpu(self.model.state_dict()),
            "optimizer": _clone_nested(self.optimizer.state_dict()),
            "best_mse": self.best_mse.cpu(),
            "best_state": cpu(self.best_state),
            "holdout_index": self.holdout_index.clone(),
            "train_index": self.train_index.clone(),
            "member_rows": self.member_rows.clone(),
            "generator": self.generator.get_state(),
            "curves": [dict(record) for record in self.curves],
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a ``state_dict()`` taken on the same data and config (checked)."""
        if (
            state["config"] != params_dict(self.config)
            or state["num_transitions"] != self.num_transitions
        ):
            raise StageError("this ensemble checkpoint was made with another config or dataset")
        if not torch.equal(
            state["train_index"], self.train_index
        ):  # made with another generator state
            self.train_index, self.holdout_index = (
                state["train_index"].clone(),
                state["holdout_index"].clone(),
            )
            self._set_data(self._batch)
        self.member_rows = state["member_rows"].clone()
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.best_mse = state["best_mse"].to(self.device)
        self.best_state = {k: v.to(self.device) for k, v in state["best_state"].items()}
        self.epoch, self.epochs_since_update = (
            int(state["epoch"]),
            int(state["epochs_since_update"]),
        )
        self.generator.set_state(state["generator"])
        self.curves = [dict(record) for record in state["curves"]]


def _clone_nested(value: object) -> object:
    """Deep copy of an optimizer state dict (tensors cloned to CPU, containers rebuilt)."""
    if isinstance(value, Tensor):
        return value.detach().to("cpu", copy=True)
    if isinstance(value, dict):
        return {k: _clone_nested(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_clone_nested(v) for v in value)
    return value


def select_elites(holdout_mse: Tensor, num_elites: int) -> list[int]:
    """Indices of the ``num_elites`` lowest holdout MSEs, best first. Args: holdout_mse (E,)."""
    return torch.argsort(holdout_mse, stable=True)[:num_elites].tolist()


def fit_ensemble(
    batch: TransitionBatch,
    config: EnsembleConfig,
    generator: torch.Generator,
    device: torch.device | str = "cpu",
    progress: Callable[[dict], None] | None = None,
    checkpoint: Callable[[EnsembleTrainer], None] | None = None,
    resume: dict | None = None,
    precision: str = "fp32",
) -> FitResult:
    """Fit the ensemble until early stopping (or ``config.max_epochs``).

    Args:
        batch: offline transitions; config: hyper-parameters; generator: CPU RNG of the whole fit;
        device: training device; progress: called with each epoch's record;
        checkpoint: called with the trainer after each epoch
            (e.g. ``torch.save(t.state_dict(), p)``);
        resume: a trainer ``state_dict()`` to continue from.
        precision: "fp32" or "bf16", the training steps' forward passes (``core/precision.py``).

    Returns: FitResult (model with best weights, elites, curves, holdout scores).
    """
    trainer = EnsembleTrainer(batch, config, generator, device, precision)
    if resume is not None:
        trainer.load_state_dict(resume)
    while not trainer.done:
        record = trainer.step_epoch()
        if progress is not None:
            progress(record)
        if checkpoint is not None:
            checkpoint(trainer)
    return trainer.finish()


def save_model(
    path: str | Path, model: GaussianEnsemble, elites: list[int], metadata: dict | None = None
) -> None:
    """Write the fitted model (weights, input scaler, log-var bounds, config, elites) with
    torch.save.

    ``metadata``: optional plain dict (numbers, strings, lists) stored beside it, e.g. holdout
    scores.
    """
    torch.save(
        {
            "format": MODEL_FORMAT,
            "version": MODEL_VERSION,
            "obs_dim": model.obs_dim,
            "act_dim": model.act_dim,
            "config": params_dict(model.config),
            "elites": [int(i) for i in elites],
            "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
            "metadata": dict(metadata or {}),
        },
        Path(path),
    )


def load_model(
    path: str | Path, device: torch.device | str = "cpu"
) -> tuple[GaussianEnsemble, list[int]]:
    """Read a ``save_model`` file (``weights_only=True``). Returns: (model in eval mode, elites)."""
    payload = torch.load(Path(path), map_location="cpu", weights_only=True)
    if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
        raise UserError(f"{path} is not a domain-pipe dynamics model")
    if payload["version"] != MODEL_VERSION:
        raise UserError(f"{path}: model format version {payload['version']} is not supported")
    init = torch.Generator().manual_seed(0)  # placeholder init, overwritten by the stored weights
    config = make_params(EnsembleConfig, payload["config"], "model config")
    model = GaussianEnsemble(payload["obs_dim"], payload["act_dim"], config, init)
    model.load_state_dict(payload["state_dict"])
    return model.to(device).eval(), list(payload["elites"])
