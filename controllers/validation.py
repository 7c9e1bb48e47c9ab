"""What a trained model is judged by: one-step errors per component, H-step open-loop position
errors over windows of logged episodes (what MPPI's rollouts see), and the gate β fitted on them."""

from __future__ import annotations

import math

import numpy as np
import torch

from controllers.ground import logged
from controllers.models import PredictiveModel
from controllers.transitions import Branches, Transitions
from mjx_vehicle.bicycle import clamp_steer
from mjx_vehicle.conventions import STATE_NAMES

GATE_GRID = (0.0, 0.25, 0.5, 0.75, 1.0)


def _tensor(a, dtype=torch.float32) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a), dtype=dtype)


def one_step_errors(model: PredictiveModel, data: Transitions, dt: float) -> np.ndarray:
    """``[N, 5]`` errors x_{t+1} − model(x_t, u_t) (yaw continuous, as in the logs)."""
    with torch.no_grad(), logged(model, data.ground):
        model.locate(torch.arange(len(data)))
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


def window_starts(data: Transitions, idx: np.ndarray, k: int) -> np.ndarray:
    """Those of ``idx`` that start k consecutive steps of one episode in consecutive rows."""
    idx = np.asarray(idx, dtype=int)
    if k == 1 or len(idx) == 0:
        return idx
    end = idx + k - 1
    ok = end < len(data)
    end = np.where(ok, end, idx)
    ok &= (data.episode[end] == data.episode[idx]) & (data.source[end] == data.source[idx])
    ok &= data.step[end] - data.step[idx] == k - 1
    return idx[ok]


Drift = tuple[torch.Tensor | np.ndarray, torch.Tensor | np.ndarray, torch.Tensor | np.ndarray]
"""An observer replayed on the data (:func:`controllers.observers.replay_drift`): drift, rate,
anchor (tensors of the model's dtype are used as they are: convert once outside a loop)."""


def observed_step(model: PredictiveModel, drift: Drift | None, state, u, t, s, j) -> torch.Tensor:
    """``model``'s step from ``state`` at window step j of the windows starting at rows ``s``, plus
    the replayed observer's drift over that step, held (or extrapolated) from the window's start
    as MPPI does over its horizon — the prediction ``KIND-dob-mppi`` rolls out. A model whose
    residual has ``car`` inputs reads the ground logged at those rows (:func:`controllers.ground.logged`)."""
    model.locate(s, j)
    nxt = model.step(state, u[s + j], t[s + j])
    if drift is None:
        return nxt
    d, r, a = (torch.as_tensor(v, dtype=nxt.dtype) for v in drift)
    dt = model.vehicle.dt
    over = d[s] + r[s] * (t[s + j] + 0.5 * dt - a[s])[:, None]
    return clamp_steer(nxt + dt * over, model.vehicle.delta_max)


def horizon_errors(
    model: PredictiveModel, data: Transitions, starts: np.ndarray, horizon: int, drift: Drift | None = None
) -> torch.Tensor:
    """``[W, H, 5]`` errors of H-step open-loop predictions: from each start's state, ``model``
    (plus the replayed observer's ``drift``, when given) rolls the logged controls forward H
    periods; compared with the logged states."""
    s = torch.as_tensor(starts)
    x, u, xn, tt = _tensor(data.x), _tensor(data.u), _tensor(data.x_next), _tensor(data.t)
    state, errors = x[s], []
    with torch.no_grad(), logged(model, data.ground):
        for j in range(horizon):
            state = observed_step(model, drift, state, u, tt, s, j)
            errors.append(xn[s + j] - state)
    return torch.stack(errors, 1)


def position_mse_h(
    model: PredictiveModel, data: Transitions, starts: np.ndarray, horizon: int, drift: Drift | None = None
) -> float:
    """Mean squared position error (m²) over every step 1…H of the H-step predictions."""
    e = horizon_errors(model, data, starts, horizon, drift)
    return float((e[..., 0] ** 2 + e[..., 1] ** 2).mean())


def horizon_report(model: PredictiveModel, nominal: PredictiveModel, data: Transitions, horizon: int) -> dict:
    """``{learned, nominal, steps, windows}``: the H-step position RMSE (m, over steps 1…H of every
    window of ``data``) of ``model`` and of the bicycle; ``{}`` when ``data`` has no such window."""
    starts = window_starts(data, np.arange(len(data)), horizon)
    if len(starts) == 0:
        return {}
    return {
        "learned": math.sqrt(position_mse_h(model, data, starts, horizon)),
        "nominal": math.sqrt(position_mse_h(nominal, data, starts, horizon)),
        "steps": horizon,
        "windows": len(starts),
    }


def branch_errors(
    model: PredictiveModel, data: Transitions, branches: Branches, drift: Drift | None = None
) -> torch.Tensor:
    """``[B, H, 5]`` errors of ``model``'s H-step predictions on the plant's open-loop branches off
    the laps ``data``: from each branch's start row, the branch's own controls (not the lap's), with
    the replayed observer's ``drift`` held from that row as in :func:`observed_step` (and the ground
    of that row held: the branches' own ground is not logged)."""
    s = torch.as_tensor(branches.row)
    u, truth = _tensor(branches.u), _tensor(branches.truth)
    state, t0, dt = _tensor(data.x)[s], _tensor(data.t)[s], model.vehicle.dt
    d = None if drift is None else tuple(torch.as_tensor(v, dtype=state.dtype)[s] for v in drift)
    errors = []
    with torch.no_grad(), logged(model, data.ground):
        for j in range(u.shape[1]):
            t = t0 + j * dt
            model.locate(s)
            state = model.step(state, u[:, j], t)
            if d is not None:
                over = d[0] + d[1] * (t + 0.5 * dt - d[2])[:, None]
                state = clamp_steer(state + dt * over, model.vehicle.delta_max)
            errors.append(truth[:, j] - state)
    return torch.stack(errors, 1)


def branch_mse(model: PredictiveModel, data: Transitions, branches: Branches, drift: Drift | None = None) -> float:
    """Mean squared position error (m²) over every step of the branches' H-step predictions."""
    e = branch_errors(model, data, branches, drift)
    return float((e[..., 0] ** 2 + e[..., 1] ** 2).mean())


def leak_report(
    model: PredictiveModel, nominal: PredictiveModel, data: Transitions, branches: Branches | None, horizon: int
) -> dict:
    """The H-step position RMSE (m) of ``model`` and the bicycle two ways on the laps ``data``:
    ``closed_loop`` with the laps' own logged controls (:func:`horizon_report`; they react to the
    lap's δ(t), so a model can explain the realisation through them) and ``branched`` on the
    plant's branches driven by controls that do not depend on it (:func:`branch_errors`); each
    with ``ratio`` = learned ÷ nominal. ``leak``: per model, closed-loop − branched (``difference``)
    and closed-loop ÷ branched (``ratio``), and ``ratio_of_ratios`` = the closed-loop learned ÷
    nominal over the branched one (< 1: the laps' own controls flatter the model). ``{}`` without
    branches or windows."""
    closed = horizon_report(model, nominal, data, horizon)
    if not closed or branches is None or not len(branches):
        return {}
    models = (("learned", model), ("nominal", nominal))
    branched = {name: math.sqrt(branch_mse(m, data, branches)) for name, m in models}
    branched |= {"steps": int(branches.u.shape[1]), "windows": len(branches), "starts": len(np.unique(branches.row))}
    out = {"closed_loop": closed, "branched": branched}
    for part in (closed, branched):
        part["ratio"] = part["learned"] / max(part["nominal"], 1e-300)
    out["leak"] = {
        name: {"difference": closed[name] - branched[name], "ratio": closed[name] / max(branched[name], 1e-300)}
        for name in ("learned", "nominal")
    }
    out["leak"]["ratio_of_ratios"] = closed["ratio"] / max(branched["ratio"], 1e-300)
    return out


def fit_gate(
    model: PredictiveModel,
    data: Transitions,
    starts: np.ndarray,
    horizon: int,
    sweeps: int = 2,
    drift: Drift | None = None,
    branches: Branches | None = None,
) -> list:
    """β ∈ GATE_GRID per state component, by coordinate descent from β = 1 on the H-step position
    MSE over the windows ``starts`` of ``data`` — or, given ``branches``, over the plant's branches
    off ``data`` (:func:`branch_mse`) — (β = 0 in every component is the bicycle, so the result is
    never worse than it there; with ``drift``, the bicycle plus the replayed observer).
    Sets ``model.residual.gate``; returns β as a list."""

    def score() -> float:
        if branches is not None:
            return branch_mse(model, data, branches, drift)
        return position_mse_h(model, data, starts, horizon, drift)

    gate = model.residual.gate
    gate.fill_(1.0)
    best = score()
    for _ in range(sweeps):
        for c in range(len(gate)):
            keep = float(gate[c])
            for beta in GATE_GRID:
                if beta == keep:
                    continue
                gate[c] = beta
                mse = score()
                if mse < best - 1e-9 * best:
                    best, keep = mse, beta
            gate[c] = keep
    return [float(b) for b in gate]
