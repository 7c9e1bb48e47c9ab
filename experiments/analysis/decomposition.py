"""How much of the nominal model's H-step error a state-only model could ever remove.

The nominal bicycle's H-step position error on a plant is split into what knowing δ(t) removes
(``clock_share``), what a strong regressor of the one-step residual on (state, control) removes
(``state_share``: the ceiling of a learned state-only residual such as ICODE's), and the rest.

The regressor is fitted on some laps and judged on others, and never with controls that depend on
the realisation it is judged under: a closed-loop control reacts to δ(t), so a regressor fitted on
it "explains" part of a mismatch that is the clock alone, and rolled out with the same laps'
controls it is rewarded for it (docs/scenario.md measures that leak). So:

- **fit laps**: ``fit_laps`` laps of nominal MPPI whose controls are perturbed by Σ-noise
  (``collection.lap_noise`` × MPPI's Σ, each draw held for ``collection.excitation.hold`` periods),
  each at its own random phase of δ(t) drawn from a training seed (≥ 10⁶, never an evaluation's);
- **test laps**: ``test_laps`` laps of nominal MPPI at other phases. From every ``stride``-th state
  the plant itself is branched (:meth:`Plant.simulator`, else a deep copy) and driven open loop
  for H steps by a fit lap's controls at the same time step (chosen under another realisation)
  plus fresh Σ-noise drawn per step (as MPPI's samples are). The bicycle, the bicycle plus the
  realised δ(t), and the bicycle plus the regressor are rolled out from the same start under the
  same controls; the error is the position error at step H.

The shares are ``1 − MSE(model) / MSE(bicycle)``; ``unexplained_share = 1 − clock − state`` (it
is negative when the two overlap — both explain the same part — and a share is negative when that
knowledge makes the prediction worse).
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import torch

from controllers.residuals.base import body_to_world, world_to_body
from experiments.configuration.config import Config
from experiments.learning.collect import Perturbed, collect_random, training_seed, world_for
from experiments.runner import controller_context
from mjx_vehicle.bicycle import clamp_steer
from mjx_vehicle.conventions import SPEED, STEER, YAW, X, Y, wrap_angle
from mjx_vehicle.episode import run_episode
from mjx_vehicle.mismatch import predict

FIT, TEST = 900, 950  # training-seed offsets of the fit and the test laps
REGRESSOR = "scikit-learn HistGradientBoostingRegressor per state component (max_iter 300), targets in the car's frame"


def features(x: np.ndarray, u: np.ndarray, pose: bool) -> np.ndarray:
    """``[N, F]``: (v, δ, a, ω), with ``pose`` also (x, y, sin θ, cos θ) before them."""
    own = (x[:, SPEED], x[:, STEER], u[:, 0], u[:, 1])
    if pose:
        return np.column_stack((x[:, X], x[:, Y], np.sin(x[:, YAW]), np.cos(x[:, YAW]), *own))
    return np.column_stack(own)


def _rotate(x: np.ndarray, vec: np.ndarray, into_body: bool) -> np.ndarray:
    """``vec``'s x, y turned into the car's frame (``into_body``) or back into the world's: the
    residuals' own rotations (:func:`~controllers.residuals.base.world_to_body`), on numpy arrays."""
    turn = world_to_body if into_body else body_to_world
    return turn(torch.as_tensor(x), torch.as_tensor(vec)).numpy()


class ResidualRegressor:
    """x_{t+1} = F_bicycle(x_t, u_t) + r(x_t, u_t), r fitted by gradient boosting on the one-step
    residuals of some transitions (x, y in the car's frame, so that a road that is the same
    everywhere is one function of (v, δ, u)); deterministic (fixed ``random_state``)."""

    def __init__(self, vehicle, pose: bool, seed: int = 0):
        self.vehicle, self.pose, self.seed, self.models = vehicle, pose, seed, []

    def fit(self, x: np.ndarray, u: np.ndarray, t: np.ndarray, x_next: np.ndarray) -> ResidualRegressor:
        from sklearn.ensemble import HistGradientBoostingRegressor

        err = x_next - predict(x, u, t, self.vehicle)
        err[:, YAW] = wrap_angle(err[:, YAW])
        target = _rotate(x, err, into_body=True)
        self.scale = target.std(0) + 1e-12
        phi = features(x, u, self.pose)
        self.models = [
            HistGradientBoostingRegressor(max_iter=300, random_state=self.seed).fit(phi, target[:, c] / self.scale[c])
            for c in range(target.shape[1])
        ]
        return self

    def residual(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        phi = features(x, u, self.pose)
        body = np.column_stack([m.predict(phi) * s for m, s in zip(self.models, self.scale, strict=True)])
        return _rotate(x, body, into_body=False)

    def step(self, x: np.ndarray, u: np.ndarray, t: np.ndarray) -> np.ndarray:
        u = np.clip(u, self.vehicle.u_min, self.vehicle.u_max)
        return clamp_steer(predict(x, u, t, self.vehicle) + self.residual(x, u), self.vehicle.delta_max)


def rollout(x0, controls, t0, vehicle, disturbance=None, regressor: ResidualRegressor | None = None) -> np.ndarray:
    """Where the bicycle (plus the realised δ(t) when ``disturbance`` is given, plus the regressor's
    residual when ``regressor`` is) ends ``[W, 5]`` after the controls ``[W, H, 2]`` from ``x0
    [W, 5]`` at times ``t0 [W]``: W windows at once."""
    x = np.array(x0, dtype=float)
    for k in range(controls.shape[1]):
        t = t0 + k * vehicle.dt
        if regressor is not None:
            x = regressor.step(x, controls[:, k], t)
        else:
            x = predict(x, controls[:, k], t, vehicle, disturbance, 1)
    return x


class _Brancher:
    """Wraps a controller: at every ``stride``-th step it branches the plant from where it is and
    drives the branch open loop by ``controls(step) [H, 2]``, recording start, controls and the
    branch's states."""

    def __init__(self, controller, plant, horizon: int, stride: int, controls):
        self.controller, self.plant, self.horizon, self.stride, self.controls = (
            controller, plant, horizon, stride, controls
        )  # fmt: skip
        self.sim = plant.simulator(1, 1) if plant.offers("simulator") else None
        self.step_index = 0
        self.branches: list[tuple[np.ndarray, float, np.ndarray, np.ndarray]] = []

    @property
    def last_info(self):
        return self.controller.last_info

    def reset(self) -> None:
        self.controller.reset()
        self.step_index, self.branches = 0, []

    def act(self, state, t, reference):
        i, self.step_index = self.step_index, self.step_index + 1
        u_branch = self.controls(i)
        if i % self.stride == 0 and u_branch is not None:
            self.branches.append((np.array(state), float(t), u_branch, self._drive(u_branch)))
        return self.controller.act(state, t, reference)

    def _drive(self, controls: np.ndarray) -> np.ndarray:
        if self.sim is not None:
            return self.sim.rollout(controls[:, None, :])[:, 0]
        branch = copy.deepcopy(self.plant)
        return np.array([branch.step(u) for u in controls])


def _lap(cfg: Config, seed: int, noise: float, wrap=None):
    """A lap of nominal MPPI at ``seed``'s phase (controls Σ-perturbed by ``noise``); ``wrap``
    wraps the controller (given the plant)."""
    from controllers.registry import CONTROLLERS, NOMINAL

    world = world_for(cfg, seed)
    controller = CONTROLLERS.get(NOMINAL)(controller_context(cfg, world, seed=seed))
    if noise > 0:
        cov = noise * np.asarray(cfg.mppi.noise_cov, dtype=float)
        controller = Perturbed(controller, cfg.vehicle, cov, cfg.collection.excitation.hold, seed)
    if wrap is not None:
        controller = wrap(controller, world.plant)
    log = run_episode(world.plant, controller, world.path, cfg.duration, seed, cfg.episode)
    return log, world, controller


def decompose(cfg: Config, horizon: int, fit_laps: int = 6, test_laps: int = 2, stride: int = 5) -> dict:
    """The decomposition of the bicycle's ``horizon``-step position MSE on ``cfg``'s plant and path
    (module docstring). Laps at training seeds ``training_seed(cfg.seed, 900 + j)`` (fit) and
    ``950 + j`` (test), each at its own phase of δ(t)."""
    cfg = dataclasses.replace(cfg, collection=dataclasses.replace(cfg.collection, protocol="transfer"))
    noise = cfg.collection.lap_noise
    laps = [_lap(cfg, training_seed(cfg.seed, FIT + j), noise) for j in range(fit_laps)]
    fits, pose = [lap[0] for lap in laps], not laps[0][1].plant.pose_invariant
    tr = cfg.collection
    rand = collect_random(
        lambda seed: world_for(cfg, seed),
        cfg.vehicle,
        tr.excitation,
        tr.rand_episodes,
        tr.rand_duration,
        cfg.duration,
        cfg.seed,
        noise_cov=cfg.mppi.noise_cov,
    )  # fmt: skip  (the D_rand that `train` collects at this seed; uniform excitation needs no tracker)
    x = np.concatenate([rand.x, *(lg.state[:-1] for lg in fits)])
    u = np.concatenate([rand.u, *(lg.control for lg in fits)])
    t = np.concatenate([rand.t, *(lg.t[:-1] for lg in fits)])
    xn = np.concatenate([rand.x_next, *(lg.state[1:] for lg in fits)])
    regressor = ResidualRegressor(cfg.vehicle, pose, cfg.seed).fit(x, u, t, xn)

    std = np.sqrt(max(noise, 0.0) * np.asarray(cfg.mppi.noise_cov, dtype=float))
    errors, failed = {"nominal": [], "clock": [], "state": []}, 0
    for j in range(test_laps):
        seed = training_seed(cfg.seed, TEST + j)
        source = fits[j % len(fits)].control  # another lap's controls: chosen under another realisation
        rng = np.random.default_rng([cfg.seed, 17, j])

        def controls(i: int, source=source, rng=rng):
            if i + horizon > len(source):
                return None
            noise_steps = rng.normal(0.0, std, size=(horizon, 2))  # per step, as MPPI's samples
            return np.clip(source[i : i + horizon] + noise_steps, cfg.vehicle.u_min, cfg.vehicle.u_max)

        log, world, brancher = _lap(
            cfg, seed, 0.0, lambda c, plant, controls=controls: _Brancher(c, plant, horizon, stride, controls)
        )
        failed += bool(log.failed)
        if brancher.branches:
            x0, t0, us, truth = (np.array(a) for a in zip(*brancher.branches, strict=True))
            for name, known, learned in (("nominal", None, None), ("clock", world.disturbance, None),
                                         ("state", None, regressor)):  # fmt: skip
                end = rollout(x0, us, t0, cfg.vehicle, known, learned)
                errors[name] += np.sum((truth[:, -1, :2] - end[:, :2]) ** 2, -1).tolist()
    if not errors["nominal"]:  # every lap too short for one window: nothing to judge (shares None)
        mse, clock, state = dict.fromkeys(errors), None, None
    else:
        mse = {name: float(np.mean(v)) for name, v in errors.items()}
        nominal = max(mse["nominal"], 1e-300)
        clock, state = 1.0 - mse["clock"] / nominal, 1.0 - mse["state"] / nominal
    return {
        "nominal_mse": mse["nominal"],
        "clock_share": clock,
        "state_share": state,
        "unexplained_share": None if clock is None else 1.0 - clock - state,
        "mse": mse,
        "windows": len(errors["nominal"]),
        "horizon": horizon,
        "fit_laps": fit_laps,
        "test_laps": test_laps,
        "test_laps_failed": failed,  # a failed lap is branched until it ends (off the path, at the limit)
        "fit_laps_failed": sum(bool(lg.failed) for lg in fits),
        "regressor": REGRESSOR,
        "features": "x, y, sin θ, cos θ, v, δ, a, ω" if pose else "v, δ, a, ω (a pose-invariant plant)",
    }
