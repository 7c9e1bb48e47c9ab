"""How much of the nominal model's H-step error a state-only model could ever remove.

The nominal bicycle's H-step position error on a plant is split into what knowing δ(t) removes
(``clock_share``), what a strong regressor of the one-step residual on (state, control) removes
(``state_share``: the ceiling of a learned state-only residual such as ICODE's), and the rest.

The regressor is fitted on some laps and judged on others, and never with controls, nor start
states, that depend on the realisation it is judged under. A closed-loop control reacts to δ(t), so a
regressor fitted on it "explains" part of a mismatch that is the clock alone, and rolled out with the
same laps' controls it is rewarded for it (``git show 318c700:docs/scenario.md`` measured that leak).
The same holds of a
closed-loop lap's *states*: the controller reacted to the lap's δ(t), so a state (its steering, its
speed) carries the δ(t) that acts on it next. The clock-only kinematic plant got state shares 0.13 /
0.17 / −0.13 on sine / ellipse / figure8 at 3 fit laps and 1 test lap when branches were driven in
the test lap's own realisation and the regressor fitted on the fit laps' own transitions (the truth:
0; over seeds 0–2 they ranged −0.25 … 0.30); as below, −0.04 / −0.04 / −0.05 (seeds 0–2: −0.01 …
−0.05, their std over the seeds 0.01–0.02). So every transition the regressor sees or is judged on
is driven by a world other than the one its start state was reached in — its plant placed at that
state and time (:meth:`Plant.place`):

- **fit laps**: ``fit_laps`` laps of nominal MPPI whose controls are perturbed by Σ-noise
  (``collection.lap_noise`` × MPPI's Σ, each draw held for ``collection.excitation.hold`` periods),
  each at its own random phase of δ(t) drawn from a training seed (≥ 10⁶, never an evaluation's).
  From every ``stride``-th state a branch is driven for H steps by the lap's own next controls, the
  n-th in fit world n mod :data:`POOL` (20 seeds no lap has): the regressor is fitted on those
  branches' transitions and on D_rand (open-loop excitation, which reacts to nothing). Cheap (H
  plant steps a branch, no MPPI), and 20 phases instead of the laps' 3: a regressor fitted on a
  few phases learns their mean δ(t) along the path (the laps follow the same path on the same clock,
  so the state says where in time the lap is) and is wrong by it under any other — a state share
  near −1/(phases) where the truth is 0 (3 fit worlds gave −0.27 / −0.11 / −0.27 here).
- **test laps**: ``test_laps`` laps of nominal MPPI at other phases. Every ``stride``-th state
  of them is a branch's start, driven open loop for H steps by a fit lap's controls at the same time
  step (chosen under another realisation) plus fresh Σ-noise drawn per step (as MPPI's samples are),
  ``replicas`` times, the r-th time in test world (n·replicas + r) mod :data:`POOL` (20 more seeds).
  The bicycle, the bicycle plus the test world's δ(t), and the bicycle plus the regressor are rolled
  out from the state the placed plant reached under the same controls; the error is the position
  error at step H. The shares pool every replica's branches; each replica's own and their spread
  are reported beside them (``*_per_replica``, ``*_std``: how much the answer owes to the phases it
  was judged under).

All of it can be drawn again at other decomposition seeds (``seeds``: ``cfg.seed + k``, each its
own D_rand, fit laps, regressor, test laps and worlds): the shares then pool every seed's branches,
and each seed's own and their spread are reported (``*_per_seed``, ``*_seed_std``: how much the
answer owes to the draw of fit laps and regressor, beside the replicas' spread over test worlds).

A plant that cannot be placed (or ``replicas = 0``) is fitted on the fit laps' own transitions
and branched in the test lap's own realisation (a copy of it now: :meth:`Plant.simulator`, else a
deep copy), leak and all (``replicas`` 0 in the answer).

On the MuJoCo car a world's realisation is its δ(t) *and* its terrain (the hills drawn from the
seed, ``car`` and ``both``): the car is placed on the world's ground at the start's pose,
speed and steering, rolling without slip at the start's time (:meth:`MujocoCarPlant.place`); what
the car held beyond the five states (its slip, yaw rate, suspension travel, tyre deflection) is not
carried over — it is where the test lap's terrain and δ(t) had put it, so it would carry them too,
and a full physics state cannot be moved onto another terrain. The truth is therefore the car from
a fresh start at that state, whose first steps settle its tyres and suspension; the regressor is
fitted on branches that start so too.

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
from experiments.learning.collect import Perturbed, collect_random, lap_config, training_laps, training_seed, world_for
from experiments.runner import build_controller
from mjx_vehicle.episode import run_episode
from mjx_vehicle.errors import UsageError
from mjx_vehicle.plants import PLANTS

FIT, FIT_WORLD, TEST, BRANCH = 900, 930, 950, 980  # training-seed offsets: fit laps, fit worlds, test laps, test worlds
POOL = 20  # fit worlds, and test worlds: the realisations (phases, terrains) that branches are driven in
REPLICAS = 3  # times every test branch is driven, each time in another test world: a spread, for H steps each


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


def _pool(cfg: Config, offset: int, count: int) -> list:
    """``count`` worlds (at most :data:`POOL`) at training seeds ``training_seed(cfg.seed, offset + b)``."""
    return [world_for(cfg, training_seed(cfg.seed, offset + b)) for b in range(min(count, POOL))]


def _placed(worlds: list, x0: np.ndarray, t0: np.ndarray, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Branch i driven in ``worlds[i]``'s realisation: its plant placed at ``x0[i] [5]`` at ``t0[i]``
    (:meth:`Plant.place`) and stepped by ``controls[i] [H, 2]``; the states it reached at the start
    ``[W, 5]`` and after each step ``[W, H, 5]``."""
    starts, truths = [], []
    for world, x, t, us in zip(worlds, x0, t0, controls, strict=True):
        starts.append(world.plant.place(x, t))
        truths.append([world.plant.step(u) for u in us])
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


def _fit_branches(cfg: Config, fits: list, horizon: int, stride: int) -> tuple[np.ndarray, ...]:
    """Transitions ``x [N, 5], u [N, 2], t [N], x_next [N, 5]`` whose states carry no δ(t) of the
    world that moves them: from every ``stride``-th state of the fit laps, the n-th driven in fit world
    n mod :data:`POOL` (seeds ``training_seed(cfg.seed, 930 + b)``), placed at its state and time, by
    the lap's own next ``horizon`` controls (chosen under the lap's realisation)."""
    starts = [(lap, i) for lap in fits for i in range(0, len(lap.control) - horizon + 1, stride)]
    if not starts:
        return np.zeros((0, 5)), np.zeros((0, 2)), np.zeros(0), np.zeros((0, 5))
    x0, t0 = np.array([lap.state[i] for lap, i in starts]), np.array([lap.t[i] for lap, i in starts])
    us = np.array([lap.control[i : i + horizon] for lap, i in starts])
    pool = _pool(cfg, FIT_WORLD, len(starts))
    start, truth = _placed([pool[n % len(pool)] for n in range(len(starts))], x0, t0, us)
    x = np.concatenate([start[:, None], truth[:, :-1]], 1)
    t = t0[:, None] + cfg.vehicle.dt * np.arange(horizon)
    return x.reshape(-1, 5), us.reshape(-1, 2), t.reshape(-1), truth.reshape(-1, 5)


def _fit_regressor(cfg: Config, fits: list, pose: bool, horizon: int, stride: int, placed: bool) -> ResidualRegressor:
    """The regressor fitted on D_rand (the one ``train`` collects at ``cfg.seed``) and the fit laps'
    branches in the fit worlds (``placed``: :func:`_fit_branches`; else the fit laps' own transitions)."""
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
    if placed:
        x, u, t, xn = _fit_branches(cfg, fits, horizon, stride)
    else:
        x, u, t, xn = (
            np.concatenate([get(lg) for lg in fits])
            for get in (lambda lg: lg.state[:-1], lambda lg: lg.control, lambda lg: lg.t[:-1], lambda lg: lg.state[1:])
        )
    x, u, t, xn = (np.concatenate(a) for a in ((rand.x, x), (rand.u, u), (rand.t, t), (rand.x_next, xn)))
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


def _errors(cfg, regressor, x0, t0, us, truth, disturbances: list) -> dict[str, list]:
    """The squared position errors at the branches' last step of the bicycle (``nominal``), the
    bicycle plus each branch's δ(t) ``disturbances[i]`` (``clock``) and plus the regressor (``state``)."""
    ends = {"nominal": rollout(x0, us, t0, cfg.vehicle), "state": rollout(x0, us, t0, cfg.vehicle, None, regressor)}
    ends["clock"] = np.empty_like(x0)
    for d in {id(d): d for d in disturbances}.values():  # the branches of one world at once
        mine = np.array([e is d for e in disturbances])
        ends["clock"][mine] = rollout(x0[mine], us[mine], t0[mine], cfg.vehicle, d)
    return {
        name: np.sum((truth[:, -1, :2] - ends[name][:, :2]) ** 2, -1).tolist() for name in ("nominal", "clock", "state")
    }


def _test_errors(cfg, fits, regressor, noise, horizon, test_laps, stride, replicas) -> tuple[list[dict], int, int]:
    """The squared position errors (:func:`_errors`) of every test-lap branch, one dict per replica:
    replica r drives the n-th branch in test world (n·``replicas`` + r) mod :data:`POOL` (seeds
    ``training_seed(cfg.seed, 980 + b)``, worlds no fit lap saw: the regressor cannot know their
    terrain by heart); 0 replicas: one, in the test laps' own realisations. Also how many test laps
    failed and how many branches start them."""
    laps, failed = _test_branches(cfg, fits, noise, horizon, test_laps, stride, own=replicas == 0)
    if not laps:
        return [], failed, 0
    if replicas == 0:
        per_lap = [_errors(cfg, regressor, *lap[:4], [lap[4]] * len(lap[0])) for lap in laps]
        merged = {k: [v for e in per_lap for v in e[k]] for k in per_lap[0]}
        return [merged], failed, sum(len(lap[0]) for lap in laps)
    x0, t0, us = (np.concatenate([lap[k] for lap in laps]) for k in range(3))
    pool = _pool(cfg, BRANCH, len(x0) * replicas)
    by_replica = []
    for r in range(replicas):
        worlds = [pool[(n * replicas + r) % len(pool)] for n in range(len(x0))]
        start, truth = _placed(worlds, x0, t0, us)
        by_replica.append(_errors(cfg, regressor, start, t0, us, truth, [w.disturbance for w in worlds]))
    return by_replica, failed, len(x0)


def _shares(errors: dict[str, list]) -> tuple[dict, float | None, float | None]:
    """The mean squared errors and the clock's and the state's shares of the nominal one."""
    if not errors["nominal"]:  # every lap too short for one window: nothing to judge (shares None)
        return dict.fromkeys(errors), None, None
    mse = {name: float(np.mean(v)) for name, v in errors.items()}
    nominal = max(mse["nominal"], 1e-300)
    return mse, 1.0 - mse["clock"] / nominal, 1.0 - mse["state"] / nominal


def _joined(groups: list[dict]) -> dict[str, list]:
    """The branch errors of several groups (replicas, or seeds) as one group's."""
    return {name: [e for g in groups for e in g[name]] for name in ("nominal", "clock", "state")}


def _spread(groups: list[dict], over: str = "replica") -> dict:
    """Each group's shares (a replica's, or a seed's) and their standard deviation over the groups
    (None with one): ``*_per_replica`` and ``*_std``, or ``*_per_seed`` and ``*_seed_std``."""
    per = [_shares(e) for e in groups]
    std = "std" if over == "replica" else f"{over}_std"
    out = {}
    for k, key in ((1, "clock_share"), (2, "state_share")):
        values = [p[k] for p in per if p[k] is not None]
        out[f"{key}_per_{over}"] = values
        out[f"{key}_{std}"] = float(np.std(values, ddof=1)) if len(values) > 1 else None
    return out


def _transfer(cfg: Config) -> Config:
    """``cfg`` under the transfer protocol: every lap and world at its own drawn condition."""
    return dataclasses.replace(cfg, collection=dataclasses.replace(cfg.collection, protocol="transfer"))


def decomposition_laps(
    cfg: Config, fit_laps: int, test_laps: int, replicas: int = REPLICAS, seeds: int = 1
) -> dict[str, list[Config]]:
    """The config of every episode and world :func:`decompose` drives (each one's condition:
    :func:`~experiments.configuration.conditions.condition_of`), by part: what fits the regressor
    (``D_rand``, ``fit laps``, ``fit worlds``) and what judges it (``test laps``, ``test worlds``),
    at each of its ``seeds`` decomposition seeds (``cfg.seed + k``).
    The worlds are driven only where branches are placed (``replicas`` > 0 on a plant that offers
    ``place``); the test worlds a study can use are every one of the pool."""
    placed = replicas > 0 and PLANTS.get(cfg.plant.name).offers("place")
    worlds = POOL if placed else 0
    parts: dict[str, list[Config]] = {k: [] for k in ("D_rand", "fit laps", "fit worlds", "test laps", "test worlds")}
    for one in _seeded(_transfer(cfg), seeds):
        parts["D_rand"] += training_laps(one)["D_rand"]
        for part, offset, n in (("fit laps", FIT, fit_laps), ("fit worlds", FIT_WORLD, worlds),
                                ("test laps", TEST, test_laps), ("test worlds", BRANCH, worlds)):  # fmt: skip
            parts[part] += [lap_config(one, training_seed(one.seed, offset + j)) for j in range(n)]
    return parts


def _seeded(cfg: Config, seeds: int) -> list[Config]:
    """``cfg`` at each decomposition seed ``cfg.seed + k``, k < ``seeds``: its own D_rand, fit laps,
    test laps and worlds (training seeds ``training_seed(cfg.seed + k, …)``)."""
    return [dataclasses.replace(cfg, seed=cfg.seed + k) for k in range(seeds)]


def decompose(
    cfg: Config,
    horizon: int,
    fit_laps: int = 6,
    test_laps: int = 2,
    stride: int = 5,
    replicas: int = REPLICAS,
    seeds: int = 1,
) -> dict:
    """The decomposition of the bicycle's ``horizon``-step position MSE on ``cfg``'s plant and path
    (module docstring). Laps at training seeds ``training_seed(cfg.seed, 900 + j)`` (fit) and
    ``950 + j`` (test), each at its own phase of δ(t); their branches driven in fit worlds (``930 +
    b``) and, ``replicas`` times each, in test worlds (``980 + b``); ``replicas`` 0, or a plant that
    cannot be placed: in the laps' own realisations, whose δ(t) the start states carry. With
    ``seeds`` > 1 all of it again at ``cfg.seed + 1`` … (its own D_rand, laps, regressor and
    worlds): the shares pool every seed's branches, and each seed's own and their spread are
    reported beside them (``*_per_seed``, ``*_seed_std``: how much the answer owes to the draw)."""
    if not (0 <= replicas <= POOL and fit_laps <= FIT_WORLD - FIT and test_laps <= BRANCH - TEST and seeds >= 1):
        raise UsageError(
            f"decompose takes at most {FIT_WORLD - FIT} fit laps, {BRANCH - TEST} test laps and {POOL} "
            f"replicas (its seeds' offsets), and ≥ 1 seed, got {fit_laps}, {test_laps}, {replicas}, {seeds}"
        )
    replicas = replicas if PLANTS.get(cfg.plant.name).offers("place") else 0
    runs = [
        _decompose_one(one, horizon, fit_laps, test_laps, stride, replicas) for one in _seeded(_transfer(cfg), seeds)
    ]
    by_replica = [w for run in runs for w in run["by_replica"]]
    pooled = _joined(by_replica)
    mse, clock, state = _shares(pooled)
    windows = sum(run["windows"] for run in runs)
    out = {
        "nominal_mse": mse["nominal"],
        "clock_share": clock,
        "state_share": state,
        "unexplained_share": None if clock is None else 1.0 - clock - state,
        "mse": mse,
        "windows": windows,  # branch starts; each driven ``replicas`` times
        "horizon": horizon,
        "fit_laps": fit_laps * seeds,
        "test_laps": test_laps * seeds,
        "test_laps_failed": sum(run["test_failed"] for run in runs),  # a failed lap is branched until it ends
        "fit_laps_failed": sum(run["fit_failed"] for run in runs),
        "replicas": replicas,  # 0: branched in the laps' own realisations (start states carry their δ(t))
        "test_worlds": min(POOL, windows * replicas),
        "branches": len(pooled["nominal"]),
        **_spread(by_replica),
        "regressor": REGRESSOR,
        "features": runs[0]["features"],
    }
    if seeds > 1:
        out |= {"seeds": seeds, **_spread([run["pooled"] for run in runs], "seed")}
    return out


def _decompose_one(cfg: Config, horizon: int, fit_laps: int, test_laps: int, stride: int, replicas: int) -> dict:
    """One decomposition seed's fit laps, regressor and test branches (errors per replica)."""
    noise = cfg.collection.lap_noise
    laps = [_lap(cfg, training_seed(cfg.seed, FIT + j), noise) for j in range(fit_laps)]
    fits, pose = [lap[0] for lap in laps], not laps[0][1].plant.pose_invariant
    regressor = _fit_regressor(cfg, fits, pose, horizon, stride, placed=replicas > 0)
    by_replica, failed, windows = _test_errors(cfg, fits, regressor, noise, horizon, test_laps, stride, replicas)
    return {
        "by_replica": by_replica,
        "pooled": _joined(by_replica),
        "windows": windows,
        "test_failed": failed,
        "fit_failed": sum(bool(lg.failed) for lg in fits),
        "features": "x, y, sin θ, cos θ, v, δ, a, ω" if pose else "v, δ, a, ω (a pose-invariant plant)",
    }
