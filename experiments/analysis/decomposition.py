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
- **test laps**: ``test_laps`` laps of nominal MPPI at other phases. Every ``stride``-th state
  of them is a branch's start, driven open loop for H steps by a fit lap's controls at the same time
  step (chosen under another realisation) plus fresh Σ-noise drawn per step (as MPPI's samples are).
- **branch worlds**: each branch is driven in ``branch_worlds`` other worlds (training seeds no lap
  saw), the plant of each placed at the start's state and time (:meth:`Plant.place`). Not in the
  test lap's own: its closed-loop controller reacted to its δ(t), so a start state (its steering, its
  speed) carries the δ(t) that then acts on the branch, and a regressor fitted on laps that carry
  their own δ(t) the same way "explains" a mismatch that is the clock alone (the clock-only plant got
  state shares 0.13 / 0.11 / −0.12 on sine / ellipse / figure8 so, at 3 fit laps and 1 test lap). A
  branch world's δ(t) is independent of the start, and so are its controls. Re-simulating a branch
  is cheap (H steps), hence several worlds: their shares' spread is reported beside the pooled ones
  (``*_per_world``, ``*_std``). The bicycle, the bicycle plus the branch world's δ(t), and the
  bicycle plus the regressor are rolled out from the state the placed plant reached under the same
  controls; the error is the position error at step H. A plant that cannot be placed (or
  ``branch_worlds = 0``) is branched in the test lap's own realisation instead (a copy of it now:
  :meth:`Plant.simulator`, else a deep copy), leak and all (``branch_worlds`` 0 in the answer).

On the MuJoCo car a world's realisation is its δ(t) *and* its terrain (the hills drawn from the
seed, ``car`` and ``both``): the car is placed on the branch world's ground at the start's pose,
speed and steering, rolling without slip at the start's time (:meth:`MujocoCarPlant.place`); what
the car held beyond the five states (its slip, yaw rate, suspension travel, tyre deflection) is not
carried over — it is where the test lap's terrain and δ(t) had put it, so it would carry them too,
and a full physics state cannot be moved onto another terrain. The truth is therefore the car from
a fresh start at that state, whose first steps settle its tyres and suspension; that transient is
a function of the start state that the regressor (fitted on laps in motion) does not see.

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
from mjx_vehicle.errors import UsageError
from mjx_vehicle.plants import PLANTS

FIT, TEST, BRANCH = 900, 950, 980  # training-seed offsets of the fit laps, the test laps and the branch worlds
WORLDS = 3  # realisations every test-lap branch is driven in: cheap (H steps each), and a spread


class _Brancher:
    """Wraps a controller: at every ``stride``-th step where ``controls(step)`` gives a branch's
    controls ``[H, 2]`` it records the branch's start (state, time) and those controls; with
    ``own`` it also drives the branch in the plant's own realisation (a copy of the plant now:
    :meth:`Plant.simulator`, else a deep copy) — only for a plant that cannot be placed."""

    def __init__(self, controller, plant, horizon: int, stride: int, controls, own: bool = False):
        self.controller, self.plant, self.horizon, self.stride, self.controls = (
            controller, plant, horizon, stride, controls
        )  # fmt: skip
        self.sim = plant.simulator(1, 1) if own and plant.offers("simulator") else None
        self.own = own
        self.step_index = 0
        self.branches: list[tuple] = []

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
            truth = self._drive(u_branch) if self.own else None
            self.branches.append((np.array(state), float(t), u_branch, truth))
        return self.controller.act(state, t, reference)

    def _drive(self, controls: np.ndarray) -> np.ndarray:
        if self.sim is not None:
            return self.sim.rollout(controls[:, None, :])[:, 0]
        branch = copy.deepcopy(self.plant)
        return np.array([branch.step(u) for u in controls])


def _placed(plant, x0: np.ndarray, t0: np.ndarray, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each branch driven in ``plant``'s realisation: the plant placed at ``x0 [W, 5]`` at ``t0 [W]``
    (:meth:`Plant.place`) and stepped by ``controls [W, H, 2]``; the states it reached at the start
    ``[W, 5]`` and after each step ``[W, H, 5]``."""
    starts, truths = [], []
    for x, t, us in zip(x0, t0, controls, strict=True):
        starts.append(plant.place(x, t))
        truths.append([plant.step(u) for u in us])
    return np.array(starts), np.array(truths)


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


def _test_branches(cfg, fits, noise, horizon, test_laps, stride, own) -> tuple[list, int]:
    """The branches of each test lap ``(x0 [W, 5], t0 [W], controls [W, H, 2], truth [W, H, 5] or
    None, δ(t))`` (``own``: driven in the test lap's own realisation, truth and δ(t) its own; else no
    truth yet, for a branch world to give) and how many test laps failed."""
    std = np.sqrt(max(noise, 0.0) * np.asarray(cfg.mppi.noise_cov, dtype=float))
    branches, failed = [], 0
    for j in range(test_laps):
        source = fits[j % len(fits)].control  # another lap's controls: chosen under another realisation
        rng = np.random.default_rng([cfg.seed, 17, j])

        def controls(i: int, source=source, rng=rng):
            if i + horizon > len(source):
                return None
            noise_steps = rng.normal(0.0, std, size=(horizon, 2))  # per step, as MPPI's samples
            return np.clip(source[i : i + horizon] + noise_steps, cfg.vehicle.u_min, cfg.vehicle.u_max)

        def wrap(c, plant, controls=controls):
            return _Brancher(c, plant, horizon, stride, controls, own)

        log, world, brancher = _lap(cfg, training_seed(cfg.seed, TEST + j), 0.0, wrap)
        failed += bool(log.failed)
        if brancher.branches:
            x0, t0, us, truth = (np.array(a) for a in zip(*brancher.branches, strict=True))
            branches.append((x0, t0, us, truth if own else None, world.disturbance))
    return branches, failed


def _errors(cfg, regressor, x0, t0, us, truth, disturbance) -> dict[str, list]:
    """The squared position errors at the branches' last step of the bicycle (``nominal``), the
    bicycle plus the branches' δ(t) ``disturbance`` (``clock``) and plus the regressor (``state``)."""
    errors = {}
    for name, known, learned in (("nominal", None, None), ("clock", disturbance, None), ("state", None, regressor)):
        end = rollout(x0, us, t0, cfg.vehicle, known, learned)
        errors[name] = np.sum((truth[:, -1, :2] - end[:, :2]) ** 2, -1).tolist()
    return errors


def _test_errors(cfg, fits, regressor, noise, horizon, test_laps, stride, worlds) -> tuple[list[dict], int, int]:
    """The squared position errors (:func:`_errors`) of every test-lap branch, one dict per branch
    world (a plant that cannot be placed: one, its test laps' own realisations), how many test laps
    failed and how many branches start them."""
    laps, failed = _test_branches(cfg, fits, noise, horizon, test_laps, stride, own=worlds == 0)
    if not laps:
        return [], failed, 0
    if worlds == 0:
        per_lap = [_errors(cfg, regressor, *lap) for lap in laps]
        merged = {k: [v for e in per_lap for v in e[k]] for k in per_lap[0]}
        return [merged], failed, sum(len(lap[0]) for lap in laps)
    x0, t0, us = (np.concatenate([lap[k] for lap in laps]) for k in range(3))
    by_world = []
    for b in range(worlds):  # worlds no fit lap saw: the regressor cannot know their terrain by heart
        world = world_for(cfg, training_seed(cfg.seed, BRANCH + b))
        start, truth = _placed(world.plant, x0, t0, us)
        by_world.append(_errors(cfg, regressor, start, t0, us, truth, world.disturbance))
    return by_world, failed, len(x0)


def _shares(errors: dict[str, list]) -> tuple[dict, float | None, float | None]:
    """The mean squared errors and the clock's and the state's shares of the nominal one."""
    if not errors["nominal"]:  # every lap too short for one window: nothing to judge (shares None)
        return dict.fromkeys(errors), None, None
    mse = {name: float(np.mean(v)) for name, v in errors.items()}
    nominal = max(mse["nominal"], 1e-300)
    return mse, 1.0 - mse["clock"] / nominal, 1.0 - mse["state"] / nominal


def _spread(by_world: list[dict]) -> dict:
    """Each branch world's shares and their standard deviation over the worlds (None with one)."""
    per = [_shares(e) for e in by_world]
    out = {}
    for k, key in ((1, "clock_share"), (2, "state_share")):
        values = [p[k] for p in per if p[k] is not None]
        out[f"{key}_per_world"] = values
        out[f"{key}_std"] = float(np.std(values, ddof=1)) if len(values) > 1 else None
    return out


def decompose(
    cfg: Config, horizon: int, fit_laps: int = 6, test_laps: int = 2, stride: int = 5, branch_worlds: int = WORLDS
) -> dict:
    """The decomposition of the bicycle's ``horizon``-step position MSE on ``cfg``'s plant and path
    (module docstring). Laps at training seeds ``training_seed(cfg.seed, 900 + j)`` (fit) and
    ``950 + j`` (test), each at its own phase of δ(t); their branches driven in ``branch_worlds``
    worlds at ``training_seed(cfg.seed, 980 + b)`` (0, or a plant that cannot be placed: in the test
    laps' own, where the start states carry its δ(t))."""
    if not 0 <= branch_worlds <= 1000 - BRANCH:
        raise UsageError(f"branch_worlds must be in [0, {1000 - BRANCH}], got {branch_worlds}")
    cfg = dataclasses.replace(cfg, collection=dataclasses.replace(cfg.collection, protocol="transfer"))
    noise = cfg.collection.lap_noise
    laps = [_lap(cfg, training_seed(cfg.seed, FIT + j), noise) for j in range(fit_laps)]
    fits, pose = [lap[0] for lap in laps], not laps[0][1].plant.pose_invariant
    regressor = _fit_regressor(cfg, fits, pose)
    worlds = branch_worlds if PLANTS.get(cfg.plant.name).offers("place") else 0
    by_world, failed, windows = _test_errors(cfg, fits, regressor, noise, horizon, test_laps, stride, worlds)
    pooled = {name: [e for w in by_world for e in w[name]] for name in ("nominal", "clock", "state")}
    mse, clock, state = _shares(pooled)
    return {
        "nominal_mse": mse["nominal"],
        "clock_share": clock,
        "state_share": state,
        "unexplained_share": None if clock is None else 1.0 - clock - state,
        "mse": mse,
        "windows": windows,  # branch starts; each driven in every branch world
        "horizon": horizon,
        "fit_laps": fit_laps,
        "test_laps": test_laps,
        "test_laps_failed": failed,  # a failed lap is branched until it ends (off the path, at the limit)
        "fit_laps_failed": sum(bool(lg.failed) for lg in fits),
        "branch_worlds": worlds,  # 0: branched in the test laps' own realisations (start states carry their δ(t))
        "branches": len(pooled["nominal"]),
        **_spread(by_world),
        "regressor": REGRESSOR,
        "features": "x, y, sin θ, cos θ, v, δ, a, ω" if pose else "v, δ, a, ω (a pose-invariant plant)",
    }
