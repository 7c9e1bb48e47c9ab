"""The RK4 one-/k-step loss (paper Eq. 12), the trainer and its config (``[training]``).

The trainer sees transitions ``(x_t, u_t, x_{t+1})`` only; which plant produced them does not
matter. Collecting them (D_rand, the D_task rounds) drives a plant and lives in
:mod:`experiments.collect`; saving and loading a trained residual in :mod:`controllers.checkpoint`.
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
from controllers.residuals import Residual
from controllers.transitions import RANDOM, TASK, Transitions
from mjx_vehicle.conventions import STATE_NAMES, VehicleParams
from mjx_vehicle.errors import UsageError

SPLITS = ("episode", "transition")

__all__ = ["RANDOM", "TASK", "Excitation", "Trainer", "TrainingConfig", "Transitions"]


@dataclass(frozen=True)
class Excitation:
    """Section ``[training.excitation]``: how D_rand's episodes start and what controls they get.

    Each episode starts at a random point of the path with a random heading offset, speed and
    steering; controls are piecewise-constant, uniform over the full bounds (a in ±a_max, ω in
    ±ω_max — beyond Σ's std of 0.71 rad/s), held for a random number of control periods, and biased
    back when the speed or the steering leaves its band.

    Attributes:
        heading: start heading offset, uniform in ±heading (rad).
        speed: start speed, uniform in [speed[0], speed[1]] × the path's top speed.
        steer: start steering, uniform in ±steer (rad).
        hold: a control is held for a whole number of periods drawn from [hold[0], hold[1]].
        speed_max: the acceleration turns negative above speed_max × the top speed (and positive below 0).
        steer_max: the steering rate turns back toward 0 beyond ±steer_max (rad).
        max_distance: an episode ends when the car is farther than this from the path (m).
    """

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
        for key in ("heading", "steer", "speed_max", "steer_max", "max_distance"):
            if getattr(self, key) < 0:
                raise UsageError(f"training.excitation.{key} must be ≥ 0, got {getattr(self, key)}")


@dataclass(frozen=True)
class TrainingConfig:
    """Section ``[training]`` (read by ``train``).

    Attributes:
        lr: Adam learning rate (Table I). batch_size, epochs: mini-batch size and the most epochs.
        rounds: data-aggregation rounds after the first fit on D_rand (paper Fig. 3).
        val_fraction: held-out share of the data; split: how it is held out — ``episode`` (whole
            episodes of each source: a held-out lap, so validation never sees a neighbour of a
            training step) or ``transition`` (random transitions, the previous default);
            task_weight: weight of a D_task transition in the loss against 1 for D_rand;
            patience: epochs without a better validation loss before stopping; rollout_steps: k of
            the k-step loss (1 = the paper's Eq. 12); weight_decay: Adam's L2 penalty.
        rand_episodes, rand_duration: size of D_rand (random-excitation episodes of that many seconds).
        excitation: how D_rand excites the plant (:class:`Excitation`).
    """

    lr: float = 5e-4
    batch_size: int = 256
    epochs: int = 50
    rounds: int = 3
    val_fraction: float = 0.2
    split: str = "episode"
    task_weight: float = 1.0
    patience: int = 10
    rollout_steps: int = 1
    weight_decay: float = 0.0
    rand_episodes: int = 20
    rand_duration: float = 10.0
    excitation: Excitation = field(default_factory=Excitation)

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
        if self.split not in SPLITS:
            raise UsageError(f"training.split must be one of {', '.join(SPLITS)}, got {self.split!r}")
        if not self.task_weight > 0:
            raise UsageError(f"training.task_weight must be > 0, got {self.task_weight}")
        for key in ("patience", "rollout_steps", "rand_episodes"):
            if getattr(self, key) < 1:
                raise UsageError(f"training.{key} must be ≥ 1, got {getattr(self, key)}")
        if self.weight_decay < 0 or not self.rand_duration > 0:
            raise UsageError("training.weight_decay must be ≥ 0 and training.rand_duration > 0")


def _tensor(a, dtype=torch.float32) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a), dtype=dtype)


def one_step_errors(model: PredictiveModel, data: Transitions, dt: float) -> np.ndarray:
    """``[N, 5]`` errors x_{t+1} − model(x_t, u_t) (yaw continuous, as in the logs)."""
    with torch.no_grad():
        pred = model.step(_tensor(data.x), _tensor(data.u), _tensor(data.t)).double().cpu().numpy()
    return data.x_next - pred


def error_report(model: PredictiveModel, nominal: PredictiveModel, data: Transitions, dt: float) -> dict:
    """One-step RMSE per state component, learned vs nominal, and the relative reduction."""
    if len(data) == 0:
        return {}
    e_l, e_n = one_step_errors(model, data, dt), one_step_errors(nominal, data, dt)
    rl, rn = np.sqrt((e_l**2).mean(0)), np.sqrt((e_n**2).mean(0))
    out = {name: {"learned": float(a), "nominal": float(b)} for name, a, b in zip(STATE_NAMES, rl, rn, strict=True)}
    # components the nominal model already predicts to float precision (v, δ on the kinematic plant)
    # carry no information; the reduction is taken over the others, each in units of its nominal RMSE
    active = rn > 1e-5 * max(float(rn.max()), 1e-12)
    scale = rn[active]
    learned = np.sqrt(((e_l[:, active] / scale) ** 2).mean())
    out["normalised_reduction"] = float(1.0 - learned / np.sqrt(((e_n[:, active] / scale) ** 2).mean()))
    out["components"] = [name for name, a in zip(STATE_NAMES, active, strict=True) if a]
    return out


class Trainer:
    """Fits a residual through its predictive model with the RK4 one-step (or k-step) loss.

    ``L(θ) = mean_i Σ_c ((x_{t+1} − Φ_RK4(x_t, u_t; f_nom, f_res))_c / s_c)²`` with ``s_c`` the
    spread of the nominal model's one-step error in component c (so metres, radians and m/s count
    alike). Mini-batches with Adam; a held-out validation split; early stopping on it; the best
    weights are kept. Deterministic given ``seed`` on CPU.
    """

    def __init__(self, vehicle: VehicleParams, config: TrainingConfig, seed: int = 0, progress: bool = True):
        self.vehicle, self.config, self.seed, self.progress = vehicle, config, seed, progress

    def split(self, data: Transitions) -> tuple[np.ndarray, np.ndarray]:
        """(train, validation) row indices of ``data``. By episode: of each source's episodes,
        ``val_fraction`` of them (at least one when the source has two or more) are held out whole."""
        rng = np.random.default_rng([self.seed, 1])
        n = len(data)
        if self.config.split == "transition":
            order = rng.permutation(n)
            n_val = max(1, round(self.config.val_fraction * n)) if n > 4 else 0
            return order[n_val:], order[:n_val]
        held = np.zeros(n, dtype=bool)
        if self.config.val_fraction > 0:
            for source in np.unique(data.source):
                episodes = np.unique(data.episode[data.source == source])
                n_val = max(1, round(self.config.val_fraction * len(episodes))) if len(episodes) > 1 else 0
                chosen = rng.permutation(episodes)[:n_val]
                held |= (data.source == source) & np.isin(data.episode, chosen)
        return np.flatnonzero(~held), np.flatnonzero(held)

    def windows(self, data: Transitions, idx: np.ndarray, k: int) -> np.ndarray:
        """Those of ``idx`` that start k consecutive steps of one episode in consecutive rows."""
        if k == 1:
            return idx
        n = len(data)
        ok = [
            i
            for i in idx
            if i + k <= n
            and (data.episode[i : i + k] == data.episode[i]).all()
            and (np.diff(data.step[i : i + k]) == 1).all()
        ]
        return np.array(ok, dtype=int)

    def fit(self, residual: Residual, data: Transitions) -> dict:
        """Train ``residual`` in place from fresh normalisation. Returns the loss history."""
        torch.manual_seed(self.seed)
        cfg, dt = self.config, self.vehicle.dt
        train_idx, val_idx = self.split(data)
        self.last_val_idx = val_idx
        nominal = PredictiveModel(self.vehicle)
        x, u, xn, tt = _tensor(data.x), _tensor(data.u), _tensor(data.x_next), _tensor(data.t)
        with torch.no_grad():
            nominal_next = nominal.step(x, u, 0.0)
        nominal_err = (xn - nominal_next)[train_idx]
        target = nominal_err if residual.discrete else nominal_err / dt
        residual.fit_normalisation(x[train_idx], u[train_idx], target)
        residual.fit_times(tt[train_idx])
        for p in residual.parameters():  # fresh weights each (re)training, seeded
            if p.dim() > 1:
                torch.nn.init.xavier_uniform_(p)
            else:
                torch.nn.init.zeros_(p)
        scale = nominal_err.std(0).clamp_min(1e-6)
        model = learned_model(self.vehicle, residual)
        k = max(1, cfg.rollout_steps)
        train_starts, val_starts = self.windows(data, train_idx, k), self.windows(data, val_idx, k)
        opt = torch.optim.Adam(residual.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        gen = torch.Generator().manual_seed(self.seed)

        weight = torch.where(
            torch.as_tensor(data.source == TASK), torch.tensor(float(cfg.task_weight)), torch.tensor(1.0)
        )

        # consecutive transitions in `data` are consecutive steps of an episode (windows() checks it)
        def loss_on(starts: np.ndarray) -> torch.Tensor:
            s = torch.as_tensor(starts)
            state, w = x[s], weight[s]
            total = 0.0
            for j in range(k):
                state = model.step(state, u[s + j], tt[s + j])
                total = total + ((((xn[s + j] - state) / scale) ** 2).sum(-1) * w).sum() / w.sum()
            return total / k

        history = {"train_loss": [], "val_loss": [], "epochs": 0}
        best, best_state, stale = math.inf, copy.deepcopy(residual.state_dict()), 0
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
            with torch.no_grad():
                val = float(loss_on(val_starts)) if len(val_starts) else running / max(batches, 1)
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
            if val < best - 1e-6:
                best, best_state, stale = val, copy.deepcopy(residual.state_dict()), 0
            else:
                stale += 1
                if stale >= cfg.patience:
                    break
        if bar is not None:
            bar.close()
        residual.load_state_dict(best_state)
        history["best_val_loss"] = best
        history["nominal_val_loss"] = (
            float(((((xn - nominal_next) / scale) ** 2).sum(-1))[val_idx].mean()) if len(val_idx) else math.nan
        )
        history["wall_s"] = time.perf_counter() - start
        history["val_errors"] = error_report(model, nominal, data.select(val_idx), dt) if len(val_idx) else {}
        return history
