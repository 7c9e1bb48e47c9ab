"""The RK4 one-/k-step loss (paper Eq. 12), the trainer and its config (``[training]``).

The trainer sees transitions ``(x_t, u_t, x_{t+1})`` only; which plant produced them does not
matter. Collecting them (D_rand, the D_task rounds) drives a plant and lives in
:mod:`experiments.learning.collect`; saving and loading a trained residual in :mod:`controllers.checkpoint`.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from controllers.ground import read_logged
from controllers.models import PredictiveModel, learned_model
from controllers.observers import ObserverConfig, replay_drift
from controllers.progress import Progress
from controllers.residuals import Residual
from controllers.transitions import RANDOM, TASK, Branches, Transitions
from controllers.validation import (
    _tensor,
    branch_mse,
    error_report,
    fit_gate,
    horizon_errors,
    horizon_report,
    observed_step,
    one_step_errors,
    position_mse_h,
    window_starts,
)
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.errors import UsageError

SPLITS = ("episode", "transition")
NORMALISATIONS = ("source", "pooled")
TRAINING_HOLDS = ("step", "stage")
VALIDATIONS = ("closed-loop", "branched", "branched-other")
VALIDATION_STRIDE = 4  # early stopping and the gate judge every 4th H-step window of the held-out laps

__all__ = ["RANDOM", "TASK", "Trainer", "TrainingConfig", "Transitions", "error_report", "fit_gate", "horizon_errors",
           "horizon_report", "one_step_errors", "position_mse_h", "source_weights", "window_starts"]  # fmt: skip


@dataclass(frozen=True)
class TrainingConfig:
    """Section ``[training]``: what the fitter (:class:`Trainer`) reads. What ``train`` collects
    for it — the protocol, D_rand, the rounds, the laps — is ``[collection]``
    (:class:`experiments.learning.collection.CollectionConfig`).

    Attributes:
        lr: Adam learning rate (Table I). batch_size, epochs: mini-batch size and the most epochs.
        horizon: H of the H-step error on the held-out task laps (0: the ``[mppi]`` horizon).
        gate: fit β ∈ [0, 1] per state component on the held-out laps after training.
        val_fraction: held-out share of D_rand (and of D_task when ``collection.val_laps = 0``);
            split: how it is held out — ``episode`` (whole episodes of each source) or
            ``transition`` (random transitions, an early default).
        normalise: ``source`` — each source's errors are divided by that source's own spread of the
            nominal one-step error, and each source's mean counts with its weight (D_rand 1,
            D_task ``task_weight``), whatever its size; ``pooled`` — one spread over all
            transitions and ``task_weight`` per D_task transition (the earlier loss, in which
            D_rand's larger errors drown the task).
        patience: epochs without a better validation loss before stopping; rollout_steps: k of
            the k-step loss (1 = the paper's Eq. 12); weight_decay: Adam's L2 penalty.
        hold: the residual in the loss, validation and gate — ``step``: at (x_t, u_t), held over
            the RK4 stages as the controller's rollouts hold it (a quarter of the evaluations);
            ``stage``: at every stage (Eq. 12 read literally; for ``controller.hold = "stage"``).
        validate: what early stopping, the choice of weights and the gate judge on the held-out
            laps — ``closed-loop``: H-step windows rolled out with the laps' own logged controls;
            ``branched``: the plant's open-loop branches off them, under controls that do not
            depend on the lap's δ(t) (:func:`~controllers.validation.branch_errors`; the
            closed-loop one where a fit is given no branches); ``branched-other``: from the same
            states under another realisation where there is one (``judged_branches``)."""

    lr: float = 5e-4
    batch_size: int = 256
    epochs: int = 50
    horizon: int = 0
    gate: bool = True
    val_fraction: float = 0.2
    split: str = "episode"
    normalise: str = "source"
    task_weight: float = 1.0
    patience: int = 10
    rollout_steps: int = 1
    weight_decay: float = 0.0
    hold: str = "step"
    validate: str = "branched-other"

    def __post_init__(self):
        if not self.lr > 0:
            raise UsageError(f"training.lr must be > 0, got {self.lr}")
        for key in ("batch_size", "epochs"):
            if getattr(self, key) < 1:
                raise UsageError(f"training.{key} must be ≥ 1, got {getattr(self, key)}")
        if not 0 <= self.val_fraction < 1:
            raise UsageError(f"training.val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.normalise not in NORMALISATIONS:
            raise UsageError(f"training.normalise must be one of {', '.join(NORMALISATIONS)}, got {self.normalise!r}")
        if self.horizon < 0:
            raise UsageError(f"training.horizon must be ≥ 0, got {self.horizon}")
        if self.split not in SPLITS:
            raise UsageError(f"training.split must be one of {', '.join(SPLITS)}, got {self.split!r}")
        if not self.task_weight > 0:
            raise UsageError(f"training.task_weight must be > 0, got {self.task_weight}")
        for key in ("patience", "rollout_steps"):
            if getattr(self, key) < 1:
                raise UsageError(f"training.{key} must be ≥ 1, got {getattr(self, key)}")
        if self.weight_decay < 0:
            raise UsageError(f"training.weight_decay must be ≥ 0, got {self.weight_decay}")
        if self.validate not in VALIDATIONS:
            raise UsageError(f"training.validate must be one of {', '.join(VALIDATIONS)}, got {self.validate!r}")
        if self.hold not in TRAINING_HOLDS:
            raise UsageError(f"training.hold must be one of {', '.join(TRAINING_HOLDS)}, got {self.hold!r}")


def source_weights(data: Transitions, idx: np.ndarray, config: TrainingConfig) -> np.ndarray:
    """The loss weight of each transition of ``data`` (zero outside ``idx``). ``source``: each
    source's rows of ``idx`` together weigh 1 (D_rand) or ``task_weight`` (D_task), spread evenly
    over them; ``pooled``: 1 per D_rand row and ``task_weight`` per D_task row."""
    w = np.zeros(len(data))
    for source, total in ((RANDOM, 1.0), (TASK, config.task_weight)):
        rows = idx[data.source[idx] == source]
        if len(rows):
            w[rows] = total / len(rows) if config.normalise == "source" else total
    return w


def error_scales(errors: torch.Tensor, data: Transitions, idx: np.ndarray, config: TrainingConfig) -> torch.Tensor:
    """``[N, 5]`` per-row units of the loss: the spread of the nominal one-step error over the rows
    of ``idx`` of the row's own source (``source``) or of all of them (``pooled``)."""
    if config.normalise == "pooled":
        return errors[idx].std(0).clamp_min(1e-6).expand(len(data), -1).clone()
    scale = torch.ones(len(data), errors.shape[1])
    for source in np.unique(data.source):
        rows = idx[data.source[idx] == source]
        if len(rows) > 1:
            scale[torch.as_tensor(data.source == source)] = errors[rows].std(0).clamp_min(1e-6)
    return scale


class Trainer:
    """Fits a residual through its predictive model with the RK4 one-step (or k-step) loss.

    ``L(θ) = Σ_i w_i Σ_c ((x_{t+1} − Φ_RK4(x_t, u_t; f_nom, f_res))_c / s_c)² / Σ_i w_i``: ``s_c``
    the spread of the nominal model's one-step error in component c (so metres, radians and m/s
    count alike) and ``w_i`` the transition's weight (:func:`source_weights`, :func:`error_scales`).
    The residual starts at exactly zero (the bicycle). Mini-batches with Adam; early stopping and
    the choice of the best weights on the H-step position error over held-out task laps (or, with
    none, on the loss over held-out D_rand episodes), where the zero residual is the first
    candidate — so the kept model is never worse than the bicycle there; then the gate β.
    Deterministic given ``seed`` on CPU.

    Args:
        horizon: H of the H-step validation error (the MPPI horizon).
    """

    def __init__(
        self,
        vehicle: VehicleParams,
        config: TrainingConfig,
        seed: int = 0,
        progress: bool = True,
        horizon: int = 20,
        observer: ObserverConfig | None = None,
    ):
        self.vehicle, self.config, self.seed, self.progress = vehicle, config, seed, progress
        self.horizon = config.horizon or horizon
        self.observer = observer
        self.previous_fit: PredictiveModel | None = None  # the last fit's model (this trainer's rounds)

    def split(self, data: Transitions, holdout: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(train, validation) row indices of ``data``. By episode: of each source's episodes,
        ``val_fraction`` of them (at least one when the source has two or more) are held out whole;
        with ``holdout`` (separate held-out task laps exist) D_task is not split."""
        rng = np.random.default_rng([self.seed, 1])
        n = len(data)
        if self.config.split == "transition":
            order = rng.permutation(n)
            n_val = max(1, round(self.config.val_fraction * n)) if n > 4 else 0
            return order[n_val:], order[:n_val]
        held = np.zeros(n, dtype=bool)
        if self.config.val_fraction > 0:
            for source in np.unique(data.source):
                if holdout and source == TASK:
                    continue
                episodes = np.unique(data.episode[data.source == source])
                n_val = max(1, round(self.config.val_fraction * len(episodes))) if len(episodes) > 1 else 0
                chosen = rng.permutation(episodes)[:n_val]
                held |= (data.source == source) & np.isin(data.episode, chosen)
        return np.flatnonzero(~held), np.flatnonzero(held)

    def shortfall(self, data: Transitions) -> str:
        """What ``data`` lacks for a fit, in words ("" when it has enough): the rows :meth:`split`
        leaves for training need a spread (two transitions at least: the normalisation and the
        error scales divide by it) and one window of ``rollout_steps`` consecutive steps (the loss's)."""
        train_idx, _ = self.split(data)
        k = max(1, self.config.rollout_steps)
        windows = len(window_starts(data, train_idx, k))
        if len(train_idx) >= 2 and windows >= 1:
            return ""
        return (
            f"{len(train_idx)} transition(s) and {windows} window(s) of {k} step(s) are left for training "
            "after the validation split, and the fit needs 2 and 1"
        )

    def fit(
        self,
        residual: Residual,
        data: Transitions,
        holdout: Transitions | None = None,
        branches: Branches | None = None,
    ) -> dict:
        """Train ``residual`` in place from fresh normalisation and zero output. ``holdout``: the
        held-out task laps (never trained on); ``branches``: the plant's open-loop branches off them
        (judged on unless ``validate = "closed-loop"``). Returns the loss history."""
        torch.manual_seed(self.seed)
        cfg, horizon = self.config, self.horizon
        val_windows = window_starts(holdout, np.arange(len(holdout)), horizon) if holdout is not None else []
        train_idx, val_idx = self.split(data, holdout=len(val_windows) > 0)
        self.last_val_idx = val_idx
        nominal = PredictiveModel(self.vehicle)
        drift, held_drift = self._replayed(data, holdout)
        loss = self._loss(residual, data, train_idx, val_idx, nominal, drift)
        model = learned_model(self.vehicle, residual, cfg.hold)
        # an ensemble's members learn each on its own loss (their mean is the model validated)
        loss.members = [learned_model(self.vehicle, m, cfg.hold) for m in getattr(residual, "members", [])] or [model]
        read_logged([model, *loss.members], loss.ground)  # car inputs read the training rows' ground
        train_starts, val_starts = window_starts(data, train_idx, loss.k), window_starts(data, val_idx, loss.k)
        opt = torch.optim.Adam(residual.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        gen = torch.Generator().manual_seed(self.seed)
        use = cfg.validate != "closed-loop" and branches is not None and len(branches) > 0 and len(val_windows) > 0
        held = (holdout, val_windows, held_drift, branches if use else None)
        validate, criterion, nominal_val = self._validation(model, nominal, held, loss, val_starts)
        history = {"train_loss": [], "val_loss": [], "epochs": 0, "criterion": criterion}
        start = time.perf_counter()
        best, best_state = self._epochs(residual, loss, train_starts, opt, gen, validate, nominal_val, history)
        residual.load_state_dict(best_state)
        history["best_val_loss"] = best
        history["nominal_val_loss"] = nominal_val
        history["kept_bicycle"] = all(
            int(torch.count_nonzero(p)) == 0 for ly in residual.output_layers() for p in ly.parameters()
        )
        if cfg.gate and len(val_windows):
            spaced = val_windows[::VALIDATION_STRIDE]  # neighbours share H − 1 steps (every 2nd until 2026-12-22)
            history["gate"] = fit_gate(model, holdout, spaced, horizon, drift=held_drift, branches=held[3])
        history["wall_s"] = time.perf_counter() - start
        history["val_errors"] = (
            error_report(model, nominal, data.select(val_idx), self.vehicle.dt) if len(val_idx) else {}
        )
        self.previous_fit = copy.deepcopy(model)  # a later round under the observer replays it on this fit
        return history

    def _replayed(self, data: Transitions, holdout: Transitions | None) -> tuple:
        """The observer replayed along ``data`` and ``holdout`` (None without an observer or a holdout):
        under the observer its replayed estimate is not the residual's to learn. It replays on what
        the observer inside KIND-dob-mppi sees: the residual of the previous round's fit (the
        bicycle's before the first), seeking their fixed point; as tensors once, not per batch."""
        if self.observer is None:
            return None, None

        def replayed(part):
            return tuple(map(_tensor, replay_drift(part, self.observer, self.vehicle, self.previous_fit)))

        return replayed(data), (replayed(holdout) if holdout is not None else None)

    def _loss(self, residual: Residual, data: Transitions, train_idx, val_idx, nominal, drift) -> StepLoss:
        """The loss over ``data`` (its members set by the caller), after fitting ``residual``'s
        normalisation and times on the training rows and zeroing its output: the fit starts from
        the bicycle."""
        x, u, xn, tt = _tensor(data.x), _tensor(data.u), _tensor(data.x_next), _tensor(data.t)
        with torch.no_grad():
            nominal_next = observed_step(nominal, drift, x, u, tt, torch.arange(len(data)), 0)
        errors = xn - nominal_next
        target = errors[train_idx] if residual.discrete else errors[train_idx] / self.vehicle.dt
        residual.fit_normalisation(x[train_idx], u[train_idx], target)
        residual.fit_times(tt[train_idx])
        residual.fit_ground(_tensor(data.ground)[train_idx])
        residual.reset_parameters()  # zero output: the fit starts from the bicycle
        scale = error_scales(errors, data, train_idx, self.config)
        weight = _tensor(source_weights(data, train_idx, self.config) + source_weights(data, val_idx, self.config))
        k = max(1, self.config.rollout_steps)
        return StepLoss(x, u, xn, tt, drift, weight, scale, k, ground=_tensor(data.ground))

    def _validation(self, model, nominal, held: tuple, loss: StepLoss, val_starts) -> tuple:
        """(validate, criterion, the bicycle's value): with windows on the held-out task laps
        (``held``: the laps, their window starts, their replayed observer, the branches to judge on
        or None), the H-step position MSE ÷ the bicycle's (on the branches, given them); else the
        loss over held-out D_rand episodes (nan when none are held out)."""
        holdout, val_windows, held_drift, branches = held
        if not len(val_windows):

            def validate() -> float:
                with torch.no_grad():
                    return float(loss(val_starts, [model])) if len(val_starts) else math.nan

            with torch.no_grad():
                nominal_val = validate()  # the zero residual is the bicycle
            return validate, "normalised one-step loss on held-out D_rand episodes", nominal_val
        horizon = self.horizon
        if branches is not None:  # the plant's branches off the laps, under controls free of their δ(t)
            nominal_mse = max(branch_mse(nominal, holdout, branches, held_drift), 1e-12)

            def validate() -> float:
                return branch_mse(model, holdout, branches, held_drift) / nominal_mse

            criterion = f"H-step position MSE on branches off held-out task laps ÷ the bicycle's (H = {horizon})"
            return validate, criterion, 1.0
        spaced = val_windows[::VALIDATION_STRIDE]
        nominal_mse = max(position_mse_h(nominal, holdout, spaced, horizon, held_drift), 1e-12)

        def validate() -> float:  # H-step position MSE on the held-out laps, ÷ the bicycle's
            return position_mse_h(model, holdout, spaced, horizon, held_drift) / nominal_mse

        return validate, f"H-step position MSE on held-out task laps ÷ the bicycle's (H = {horizon})", 1.0

    def _epochs(self, residual, loss, starts, opt, gen, validate, nominal_val, history: dict) -> tuple:
        """Mini-batch epochs over the windows at ``starts`` until ``epochs`` or ``patience``, each
        appended to ``history``; returns the best validation value and the weights that had it
        (the zero residual's ``nominal_val`` first)."""
        cfg = self.config
        best, best_state, stale = nominal_val, copy.deepcopy(residual.state_dict()), 0
        if not math.isfinite(best):  # nothing held out: the last epoch's training loss decides
            best = math.inf
        progress = Progress(self.progress, cfg.epochs)
        for epoch in range(cfg.epochs):
            perm = starts[torch.randperm(len(starts), generator=gen).numpy()]
            running, batches = 0.0, 0
            for b in range(0, len(perm), cfg.batch_size):
                batch_loss = loss(perm[b : b + cfg.batch_size])
                opt.zero_grad()
                batch_loss.backward()
                opt.step()
                running, batches = running + float(batch_loss.detach()), batches + 1
            val = validate()
            if not math.isfinite(val):
                val = running / max(batches, 1)
            history["train_loss"].append(running / max(batches, 1))
            history["val_loss"].append(val)
            history["epochs"] = epoch + 1
            progress.epoch(epoch, history["train_loss"][-1], val)
            if val < best - 1e-6 * abs(best) or (math.isinf(best) and math.isfinite(val)):
                best, best_state, stale = val, copy.deepcopy(residual.state_dict()), 0
            else:
                stale += 1
                if stale >= cfg.patience:
                    break
        progress.close()
        return best, best_state


@dataclass
class StepLoss:
    """The weighted, normalised k-step loss of :class:`Trainer` on windows of its data:
    ``loss(starts[N]) → scalar``, averaged over ``members`` (the ensemble's, or the one model).
    Consecutive rows of the data are consecutive steps of an episode (``window_starts`` checks it).

    Attributes:
        x, u, x_next, t: the data's tensors ``[N, 5]``, ``[N, 2]``, ``[N, 5]``, ``[N]``; drift: the
            replayed observer (None without one); weight ``[N]``, scale ``[N, 5]``: each row's
            loss weight and units; k: steps per window; ground: the rows' logged ground ``[N, 4]``
            (what a member with ``car`` inputs reads, :class:`~controllers.ground.LoggedGround`).
    """

    x: torch.Tensor
    u: torch.Tensor
    x_next: torch.Tensor
    t: torch.Tensor
    drift: tuple | None
    weight: torch.Tensor
    scale: torch.Tensor
    k: int
    members: list = field(default_factory=list)
    ground: torch.Tensor | None = None

    def __call__(self, starts: np.ndarray, models: list | None = None) -> torch.Tensor:
        models = self.members if models is None else models
        s = torch.as_tensor(starts)
        w, sc = self.weight[s], self.scale[s]
        total = 0.0
        for m in models:
            state = self.x[s]
            for j in range(self.k):
                state = observed_step(m, self.drift, state, self.u, self.t, s, j)
                total = total + ((((self.x_next[s + j] - state) / sc) ** 2).sum(-1) * w).sum() / w.sum()
        return total / (self.k * len(models))
