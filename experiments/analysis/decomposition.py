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

from controllers.regression import REGRESSOR, ResidualRegressor, rollout
from experiments.configuration.config import Config
from experiments.learning.collect import Perturbed, collect_random, training_seed, world_for
from experiments.runner import build_controller
from mjx_vehicle.episode import run_episode

FIT, TEST = 900, 950  # training-seed offsets of the fit and the test laps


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
    from controllers.registry import NOMINAL

    world = world_for(cfg, seed)
    controller = build_controller(NOMINAL, cfg, world, seed=seed)
    if noise > 0:
        cov = noise * np.asarray(cfg.mppi.noise_cov, dtype=float)
        controller = Perturbed(controller, cfg.vehicle, cov, cfg.collection.excitation.hold, seed)
    if wrap is not None:
        controller = wrap(controller, world.plant)
    log = run_episode(world.plant, controller, world.path, cfg.duration, seed, cfg.episode, start=world.start)
    return log, world, controller


def _fit_regressor(cfg: Config, fits: list, pose: bool) -> ResidualRegressor:
    """The regressor fitted on D_rand (the one ``train`` collects at ``cfg.seed``) and the fit laps."""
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
    return ResidualRegressor(cfg.vehicle, pose, cfg.seed).fit(x, u, t, xn)


def _test_errors(cfg, fits, regressor, noise, horizon, test_laps, stride) -> tuple[dict[str, list], int]:
    """The squared position errors at step ``horizon`` of the bicycle (``nominal``), the bicycle
    plus δ(t) (``clock``) and plus the regressor (``state``) over every branch of the test laps,
    and how many test laps failed."""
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
    return errors, failed


def _shares(errors: dict[str, list]) -> tuple[dict, float | None, float | None]:
    """The mean squared errors and the clock's and the state's shares of the nominal one."""
    if not errors["nominal"]:  # every lap too short for one window: nothing to judge (shares None)
        return dict.fromkeys(errors), None, None
    mse = {name: float(np.mean(v)) for name, v in errors.items()}
    nominal = max(mse["nominal"], 1e-300)
    return mse, 1.0 - mse["clock"] / nominal, 1.0 - mse["state"] / nominal


def decompose(cfg: Config, horizon: int, fit_laps: int = 6, test_laps: int = 2, stride: int = 5) -> dict:
    """The decomposition of the bicycle's ``horizon``-step position MSE on ``cfg``'s plant and path
    (module docstring). Laps at training seeds ``training_seed(cfg.seed, 900 + j)`` (fit) and
    ``950 + j`` (test), each at its own phase of δ(t)."""
    cfg = dataclasses.replace(cfg, collection=dataclasses.replace(cfg.collection, protocol="transfer"))
    noise = cfg.collection.lap_noise
    laps = [_lap(cfg, training_seed(cfg.seed, FIT + j), noise) for j in range(fit_laps)]
    fits, pose = [lap[0] for lap in laps], not laps[0][1].plant.pose_invariant
    regressor = _fit_regressor(cfg, fits, pose)
    errors, failed = _test_errors(cfg, fits, regressor, noise, horizon, test_laps, stride)
    mse, clock, state = _shares(errors)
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
