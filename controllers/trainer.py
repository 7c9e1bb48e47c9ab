"""The RK4 one-/k-step loss (paper Eq. 12), the trainer and its config (``[training]``).

The trainer sees transitions ``(x_t, u_t, x_{t+1})`` only; which plant produced them does not
matter. Collecting them (D_rand, the D_task rounds) drives a plant and lives in
:mod:`experiments.learning.collect`; saving and loading a trained residual in :mod:`controllers.checkpoint`.
"""

from __future__ import annotations

import copy
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from controllers.models import PredictiveModel, learned_model
from controllers.observers import ObserverConfig, replay_drift
from controllers.residuals import Residual
from controllers.transitions import RANDOM, TASK, Transitions
from controllers.validation import (
    _tensor,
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
PROTOCOLS = ("transfer", "paper")
NORMALISATIONS = ("source", "pooled")
EXCITATIONS = ("uniform", "plan")

__all__ = [
    "RANDOM", "TASK", "Excitation", "Trainer", "TrainingConfig", "Transitions", "error_report", "fit_gate",
    "horizon_errors", "horizon_report", "one_step_errors", "position_mse_h", "source_weights", "window_starts",
]  # fmt: skip


@dataclass(frozen=True)
class Excitation:
    """Section ``[training.excitation]``: how D_rand's episodes start and what controls they get.

    Each episode starts at a random point of the path with a random heading offset, speed and
    steering. With ``mode = "uniform"`` controls are piecewise-constant, uniform over the full
    bounds (a in ±a_max, ω in ±ω_max — beyond Σ's std of 0.71 rad/s), held for a random number of
    control periods, and biased back when the speed or the steering leaves its band. With ``mode =
    "plan"`` nominal MPPI tracks the path from the start point and its control is perturbed by
    Gaussian noise of MPPI's own Σ (``[mppi] noise_cov``), each draw held for a random number of
    periods: the controls MPPI's samples visit around the task, with a perturbation that does not
    depend on δ(t).

    Attributes:
        mode: ``uniform`` or ``plan`` (above).
        heading: start heading offset, uniform in ±heading (rad).
        speed: start speed, uniform in [speed[0], speed[1]] × the path's top speed.
        steer: start steering, uniform in ±steer (rad).
        hold: a control is held for a whole number of periods drawn from [hold[0], hold[1]].
        speed_max: the acceleration turns negative above speed_max × the top speed (and positive below 0).
        steer_max: the steering rate turns back toward 0 beyond ±steer_max (rad).
        max_distance: an episode ends when the car is farther than this from the path (m).
    """

    mode: str = "uniform"
    heading: float = 0.6
    speed: tuple[float, float] = (0.3, 1.3)
    steer: float = 0.3
    hold: tuple[int, int] = (2, 12)
    speed_max: float = 1.5
    steer_max: float = 0.8
    max_distance: float = 8.0

    def __post_init__(self):
        if not (0 <= self.speed[0] <= self.speed[1] and 1 <= self.hold[0] <= self.hold[1]):
            raise UsageError(
                "training.excitation.speed and .hold must be ordered ranges (speed ≥ 0, hold ≥ 1), "
                f"got {list(self.speed)}, {list(self.hold)}"
            )
        if self.mode not in EXCITATIONS:
            raise UsageError(f"training.excitation.mode must be one of {', '.join(EXCITATIONS)}, got {self.mode!r}")
        for key in ("heading", "steer", "speed_max", "steer_max", "max_distance"):
            if getattr(self, key) < 0:
                raise UsageError(f"training.excitation.{key} must be ≥ 0, got {getattr(self, key)}")


@dataclass(frozen=True)
class TrainingConfig:
    """Section ``[training]`` (read by ``train``).

    Attributes:
        protocol: ``transfer`` — D_rand and the D_task laps run under random realisations of δ(t)
            (phases drawn from training seeds, never an evaluation's), and the held-out laps under
            phases no training lap saw: a model for unseen realisations, other paths and a user's
            own paths; ``paper`` — everything under the one realisation the config names (the
            paper's protocol: trained and tested under the same δ(t)), held-out laps at other seeds.
        lr: Adam learning rate (Table I). batch_size, epochs: mini-batch size and the most epochs.
        rounds: data-aggregation rounds after the first fit on D_rand (paper Fig. 3).
        val_laps: held-out task laps collected in every round (round 0 with nominal MPPI, later
            rounds with the current model), never trained on: early stopping, model selection and
            the gate use their H-step prediction error. 0: validation on held-out D_rand episodes.
        horizon: H of that H-step error (0: the ``[mppi]`` horizon).
        lap_noise: the D_task and held-out laps' controls are perturbed by Gaussian noise of
            ``lap_noise`` × MPPI's Σ, each draw held for ``excitation.hold`` periods — a part of the
            control that does not depend on δ(t), so that the controller's reaction to δ(t) is not
            learned as an effect of the control and the held-out laps expose a model that did
            (0: unperturbed closed-loop laps, the paper's D_task).
        gate: fit β ∈ [0, 1] per state component on the held-out laps after training.
        accept_laps: then the closed-loop acceptance test on that many more laps (the learned
            controller against nominal MPPI; β halved while it tracks worse, at last 0; 0: no test).
        val_fraction: held-out share of D_rand (and of D_task when ``val_laps = 0``); split: how it
            is held out — ``episode`` (whole episodes of each source) or ``transition`` (random
            transitions, an early default).
        normalise: ``source`` — each source's errors are divided by that source's own spread of the
            nominal one-step error, and each source's mean counts with its weight (D_rand 1,
            D_task ``task_weight``), whatever its size; ``pooled`` — one spread over all
            transitions and ``task_weight`` per D_task transition (the earlier loss, in which
            D_rand's larger errors drown the task).
        patience: epochs without a better validation loss before stopping; rollout_steps: k of
            the k-step loss (1 = the paper's Eq. 12); weight_decay: Adam's L2 penalty.
        rand_episodes, rand_duration: size of D_rand (random-excitation episodes of that many seconds).
        excitation: how D_rand excites the plant (:class:`Excitation`).
        under_observer: train the residual for ``KIND-dob-mppi``: the observer (``[observer]``)
            replayed along every logged episode (:func:`~controllers.observers.replay_drift`, on the
            residuals of the previous round's model: the observer's view inside the controller) and
            its estimate held over each window, as MPPI holds it, is part of the prediction the loss
            compares, so the residual learns what the observer leaves (the replayed estimate is
            removed from its targets); the laps are driven by ``dob-mppi`` and ``KIND-dob-mppi``,
            and validation, the gate and the acceptance test judge the model with its observer
            (against ``dob-mppi``'s). False: the residual alone, for ``KIND-mppi``.
    """

    protocol: str = "transfer"

    lr: float = 5e-4
    batch_size: int = 256
    epochs: int = 50
    rounds: int = 3
    val_laps: int = 1
    horizon: int = 0
    lap_noise: float = 1.0
    gate: bool = True
    accept_laps: int = 2
    val_fraction: float = 0.2
    split: str = "episode"
    normalise: str = "source"
    task_weight: float = 1.0
    patience: int = 10
    rollout_steps: int = 1
    weight_decay: float = 0.0
    rand_episodes: int = 20
    rand_duration: float = 10.0
    excitation: Excitation = field(default_factory=Excitation)
    under_observer: bool = False

    def __post_init__(self):
        if not self.lr > 0:
            raise UsageError(f"training.lr must be > 0, got {self.lr}")
        for key in ("batch_size", "epochs"):
            if getattr(self, key) < 1:
                raise UsageError(f"training.{key} must be ≥ 1, got {getattr(self, key)}")
        if self.rounds < 0:
            raise UsageError(f"training.rounds must be ≥ 0, got {self.rounds}")
        if not 0 <= self.val_fraction < 1:
            raise UsageError(f"training.val_fraction must be in [0, 1), got {self.val_fraction}")
        for key, allowed in (("protocol", PROTOCOLS), ("normalise", NORMALISATIONS)):
            if getattr(self, key) not in allowed:
                raise UsageError(f"training.{key} must be one of {', '.join(allowed)}, got {getattr(self, key)!r}")
        if not (self.lap_noise >= 0 and math.isfinite(self.lap_noise)):
            raise UsageError(f"training.lap_noise must be ≥ 0, got {self.lap_noise}")
        if self.val_laps < 0 or self.horizon < 0 or self.accept_laps < 0:
            raise UsageError("training.val_laps, .horizon and .accept_laps must be ≥ 0")
        if self.split not in SPLITS:
            raise UsageError(f"training.split must be one of {', '.join(SPLITS)}, got {self.split!r}")
        if not self.task_weight > 0:
            raise UsageError(f"training.task_weight must be > 0, got {self.task_weight}")
        for key in ("patience", "rollout_steps", "rand_episodes"):
            if getattr(self, key) < 1:
                raise UsageError(f"training.{key} must be ≥ 1, got {getattr(self, key)}")
        if self.weight_decay < 0 or not self.rand_duration > 0:
            raise UsageError("training.weight_decay must be ≥ 0 and training.rand_duration > 0")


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

    def fit(self, residual: Residual, data: Transitions, holdout: Transitions | None = None) -> dict:
        """Train ``residual`` in place from fresh normalisation and zero output. ``holdout``: the
        held-out task laps (never trained on). Returns the loss history."""
        torch.manual_seed(self.seed)
        cfg, dt, horizon = self.config, self.vehicle.dt, self.horizon
        val_windows = window_starts(holdout, np.arange(len(holdout)), horizon) if holdout is not None else []
        train_idx, val_idx = self.split(data, holdout=len(val_windows) > 0)
        self.last_val_idx = val_idx
        nominal = PredictiveModel(self.vehicle)
        x, u, xn, tt = _tensor(data.x), _tensor(data.u), _tensor(data.x_next), _tensor(data.t)
        drift = held_drift = None
        if self.observer is not None:  # under the observer: its replayed estimate is not the residual's to learn
            # on what the observer inside KIND-dob-mppi sees: the residual of the previous round's fit
            # (the bicycle's before the first), seeking their fixed point; as tensors once, not per batch
            def replayed(part):
                return tuple(map(_tensor, replay_drift(part, self.observer, self.vehicle, self.previous_fit)))

            drift, held_drift = replayed(data), (replayed(holdout) if holdout is not None else None)
        with torch.no_grad():
            nominal_next = observed_step(nominal, drift, x, u, tt, torch.arange(len(data)), 0)
        errors = xn - nominal_next
        target = errors[train_idx] if residual.discrete else errors[train_idx] / dt
        residual.fit_normalisation(x[train_idx], u[train_idx], target)
        residual.fit_times(tt[train_idx])
        residual.reset_parameters()  # zero output: the fit starts from the bicycle
        scale = error_scales(errors, data, train_idx, cfg)
        weight = torch.as_tensor(
            source_weights(data, train_idx, cfg) + source_weights(data, val_idx, cfg), dtype=torch.float32
        )
        model = learned_model(self.vehicle, residual)
        # an ensemble's members learn each on its own loss (their mean is the model validated)
        members = [learned_model(self.vehicle, m) for m in getattr(residual, "members", [])] or [model]
        k = max(1, cfg.rollout_steps)
        train_starts, val_starts = window_starts(data, train_idx, k), window_starts(data, val_idx, k)
        opt = torch.optim.Adam(residual.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        gen = torch.Generator().manual_seed(self.seed)

        # consecutive transitions in `data` are consecutive steps of an episode (window_starts checks it)
        def loss_on(starts: np.ndarray, models: list = members) -> torch.Tensor:
            s = torch.as_tensor(starts)
            w, sc = weight[s], scale[s]
            total = 0.0
            for m in models:
                state = x[s]
                for j in range(k):
                    state = observed_step(m, drift, state, u, tt, s, j)
                    total = total + ((((xn[s + j] - state) / sc) ** 2).sum(-1) * w).sum() / w.sum()
            return total / (k * len(models))

        if len(val_windows):
            every_other = val_windows[::2]  # neighbouring windows overlap in H − 1 steps: half of them suffice
            nominal_mse = max(position_mse_h(nominal, holdout, every_other, horizon, held_drift), 1e-12)

            def validate() -> float:  # H-step position MSE on the held-out laps, ÷ the bicycle's
                return position_mse_h(model, holdout, every_other, horizon, held_drift) / nominal_mse

            criterion, nominal_val = f"H-step position MSE on held-out task laps ÷ the bicycle's (H = {horizon})", 1.0
        else:

            def validate() -> float:
                with torch.no_grad():
                    return float(loss_on(val_starts, [model])) if len(val_starts) else math.nan

            criterion = "normalised one-step loss on held-out D_rand episodes"
            with torch.no_grad():
                nominal_val = validate()  # the zero residual is the bicycle

        history = {"train_loss": [], "val_loss": [], "epochs": 0, "criterion": criterion}
        best, best_state, stale = nominal_val, copy.deepcopy(residual.state_dict()), 0
        if not math.isfinite(best):  # nothing held out: the last epoch's training loss decides
            best = math.inf
        start = time.perf_counter()
        bar = None
        if self.progress and sys.stderr.isatty():
            from tqdm import tqdm

            bar = tqdm(
                total=cfg.epochs, desc="  epochs", unit="epoch", leave=False, file=sys.stderr, dynamic_ncols=True
            )
        for epoch in range(cfg.epochs):
            perm = train_starts[torch.randperm(len(train_starts), generator=gen).numpy()]
            running, batches = 0.0, 0
            for b in range(0, len(perm), cfg.batch_size):
                loss = loss_on(perm[b : b + cfg.batch_size])
                opt.zero_grad()
                loss.backward()
                opt.step()
                running, batches = running + float(loss.detach()), batches + 1
            val = validate()
            if not math.isfinite(val):
                val = running / max(batches, 1)
            history["train_loss"].append(running / max(batches, 1))
            history["val_loss"].append(val)
            history["epochs"] = epoch + 1
            if bar is not None:
                bar.set_postfix_str(f"train {history['train_loss'][-1]:.4f} val {val:.4f}")
                bar.update(1)
            elif self.progress and (epoch + 1) % 25 == 0:
                print(
                    f"  epoch {epoch + 1:3d}/{cfg.epochs}  train {history['train_loss'][-1]:.4f}  val {val:.4f}  "
                    f"({time.perf_counter() - start:.0f} s)",
                    file=sys.stderr,
                    flush=True,
                )
            if val < best - 1e-6 * abs(best) or (math.isinf(best) and math.isfinite(val)):
                best, best_state, stale = val, copy.deepcopy(residual.state_dict()), 0
            else:
                stale += 1
                if stale >= cfg.patience:
                    break
        if bar is not None:
            bar.close()
        residual.load_state_dict(best_state)
        history["best_val_loss"] = best
        history["nominal_val_loss"] = nominal_val
        history["kept_bicycle"] = all(
            int(torch.count_nonzero(p)) == 0 for ly in residual.output_layers() for p in ly.parameters()
        )
        if cfg.gate and len(val_windows):
            history["gate"] = fit_gate(model, holdout, val_windows, horizon, drift=held_drift)
        history["wall_s"] = time.perf_counter() - start
        history["val_errors"] = error_report(model, nominal, data.select(val_idx), dt) if len(val_idx) else {}
        self.previous_fit = copy.deepcopy(model)  # a later round under the observer replays it on this fit
        return history
