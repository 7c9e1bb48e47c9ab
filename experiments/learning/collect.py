"""Data collection that drives a plant: D_rand (random excitation around the task path, covering
the envelope MPPI explores), the D_task rounds of data aggregation (the current learned model
controls the task) and the held-out task laps. The trainer (:mod:`controllers.trainer`) only sees
the transitions.

Seeds: everything ``train`` draws — D_rand's episodes, the D_task laps, the held-out laps and,
under the transfer protocol, the conditions they run under (δ(t)'s phases, the terrain, the start
offset) — comes from seeds at or above :data:`TRAINING_SEEDS` (``TRAINING_SEEDS + 1000 × seed +
…``), so an evaluation seed below it is a condition no training lap saw (:func:`training_laps`
lists them; the study checks it).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from controllers.families.learned import adapted_name, learned_name, observed_name
from controllers.registry import NOMINAL
from controllers.residuals import Residual
from controllers.transitions import HELD_OUT, RANDOM, TASK, TRAINING_SEEDS, Branches, Transitions
from experiments.configuration.config import Config
from experiments.learning.branching import Brancher
from experiments.learning.collection import Excitation, protocol_of
from experiments.runner import World, build_controller, build_path, build_world
from mjx_vehicle.conventions import POSITION, SPEED, STEER, YAW, VehicleParams, X, Y
from mjx_vehicle.episode import EpisodeLog, run_episode

OBSERVER = "dob-mppi"  # the baseline of the laps under collection.under_observer
RAND, LAP, HELD, ACCEPT = 0, 100, 500, 700  # offsets: D_rand episodes, D_task laps, held-out laps, acceptance laps
OTHER = 600  # offset of the other realisations the held-out laps' branches also run under
ROUNDING = 1e-6
"""The acceptance's "no worse", relative: the bare bicycle rolls its horizon out at once and a learned
model step by step, so a zero residual's lap is nominal MPPI's to float rounding (2e-7), not to the bit."""


@dataclasses.dataclass
class HeldOutLap:
    """A held-out lap: its log, its transitions and the plant's open-loop branches off it under
    its own realisation and under another (each None without)."""

    log: EpisodeLog
    transitions: Transitions
    branches: Branches | None
    other_branches: Branches | None = None


class Perturbed:
    """A controller whose every control is moved by Gaussian noise of variances ``noise_cov`` (MPPI's
    Σ, scaled), each draw held for a random number of periods in ``hold`` and clipped to the bounds:
    controls with a part that does not depend on the realisation of δ(t), so a residual cannot
    mistake the controller's reaction to δ(t) for an effect of the control.

    Args:
        controller: what is perturbed (``act(state, t, reference)``, ``reset()``, ``last_info``).
        vehicle: the control bounds.
        noise_cov: the noise's variances ``[2]``; hold: ``(low, high)`` periods a draw is held.
        seed: seeds the draws.
    """

    def __init__(self, controller, vehicle: VehicleParams, noise_cov, hold: tuple[int, int], seed: int):
        self.controller, self.vehicle, self.hold = controller, vehicle, hold
        self.std = np.sqrt(np.asarray(noise_cov, dtype=float))
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        self.controller.reset()
        self.rng, self.noise, self.left = np.random.default_rng([self.seed, 11]), np.zeros(2), 0

    @property
    def last_info(self):
        return self.controller.last_info

    def act(self, state: np.ndarray, t: float, reference) -> np.ndarray:
        if self.left <= 0:
            self.noise = self.rng.normal(0.0, self.std)
            self.left = int(self.rng.integers(self.hold[0], self.hold[1] + 1))
        self.left -= 1
        u = self.controller.act(state, t, reference) + self.noise
        return np.clip(u, self.vehicle.u_min, self.vehicle.u_max)


def training_seed(seed: int, offset: int) -> int:
    return TRAINING_SEEDS + 1000 * seed + offset


def lap_config(cfg: Config, seed: int) -> Config:
    """The config of a training episode of seed ``seed``: under a protocol that draws conditions
    (transfer) a new condition drawn from that seed (δ(t)'s phases, the terrain, the start offset),
    else (paper) the config's own realisation."""
    draws = protocol_of(cfg.collection.protocol).draws_conditions
    dist = dataclasses.replace(cfg.disturbance, random_phase=draws or cfg.disturbance.random_phase)
    condition = dataclasses.replace(cfg.condition, draw=draws or cfg.condition.draw)
    return dataclasses.replace(cfg, seed=seed, disturbance=dist, condition=condition)


def world_for(cfg: Config, seed: int) -> World:
    """The world a training episode of seed ``seed`` runs in (:func:`lap_config`)."""
    return build_world(lap_config(cfg, seed))


def training_laps(cfg: Config) -> dict[str, list[Config]]:
    """The config of every episode ``train`` drives for ``cfg`` (each one's condition:
    :func:`~experiments.configuration.conditions.condition_of`), by part: ``D_rand`` (under a
    protocol that draws conditions each episode's own, else the config's one world; no start
    offset: a D_rand episode's start is its excitation's own draw), ``D_task``
    (one lap per round), ``held-out`` (``val_laps`` per round, round 0 included) and ``acceptance``."""
    col = cfg.collection
    draws = protocol_of(col.protocol).draws_conditions
    own = dataclasses.replace(cfg, condition=dataclasses.replace(cfg.condition, lateral=0.0, longitudinal=0.0,
                                                                  heading=0.0, speed=0.0))  # fmt: skip
    rand = [lap_config(own, training_seed(cfg.seed, RAND + e)) if draws else own for e in range(col.rand_episodes)]
    held = [HELD + 10 * r + j for r in range(col.rounds + 1) for j in range(col.val_laps)]
    return {
        "D_rand": rand,
        "D_task": [lap_config(cfg, training_seed(cfg.seed, LAP + r)) for r in range(1, col.rounds + 1)],
        "held-out": [lap_config(cfg, training_seed(cfg.seed, offset)) for offset in held],
        "acceptance": [lap_config(cfg, training_seed(cfg.seed, ACCEPT + j)) for j in range(col.accept_laps)],
    }


def rand_worlds(cfg: Config, world: World) -> Callable[[int], World]:
    """The worlds of D_rand's episodes by seed: :func:`world_for` each seed under a protocol that
    draws phases, else ``world`` (the config's own, built once) for every one."""
    if protocol_of(cfg.collection.protocol).draws_conditions:
        return lambda seed: world_for(cfg, seed)
    return lambda seed: world


def collect_random(
    worlds: Callable[[int], World],
    vehicle: VehicleParams,
    excitation: Excitation,
    episodes: int,
    duration: float,
    span: float,
    seed: int,
    tracker: Callable[[World, int], object] | None = None,
    noise_cov=None,
) -> Transitions:
    """D_rand: ``episodes`` random-excitation episodes of ``duration`` seconds each.

    Args:
        worlds: the world (plant with ``reset(seed, state)``, ``step(u)``, ``time``; path) of an
            episode's seed; episodes start at a random time in [0, ``span``] along the path.
        vehicle: control bounds and period.
        excitation: start-state and control distributions (``mode``: uniform or around the plan).
        episodes, duration: how many episodes, and the most simulated seconds of each.
        span: the part of the path (s) that starts are drawn from (the task's duration).
        seed: seeds every draw (episode e uses the generator ``[seed, 7, e]`` and the plant seed
            ``training_seed(seed, e)``).
        tracker: for ``mode = "plan"``, ``tracker(world, seed)`` builds the controller (nominal
            MPPI) whose control is perturbed; noise_cov: the perturbation's variances (MPPI's Σ).
    """
    parts = []
    for e in range(episodes):
        rng = np.random.default_rng([seed, 7, e])
        ep_seed = training_seed(seed, RAND + e)
        world = worlds(ep_seed)
        states, controls, times, grounds = _random_episode(
            world, vehicle, excitation, duration, span, rng, ep_seed, tracker, noise_cov
        )
        if controls:
            steps = (np.array(states), np.array(controls), np.array(times))
            parts.append(Transitions.from_trajectory(*steps, RANDOM, e, np.array(grounds)))
    return Transitions.concat(parts)


def _random_episode(world: World, vehicle, ex: Excitation, duration, span, rng, ep_seed: int, tracker, noise_cov):
    """One D_rand episode (:func:`collect_random`): its states, controls and times, as lists. It
    ends early when the state is not finite or the car is more than ``max_distance`` off the path."""
    plant, path = world.plant, world.path
    ref_speed = path.sample(np.linspace(0.0, span, 200))[:, SPEED].max()
    distance = path.projector(0.0, span + 1.0)
    t0 = rng.uniform(0.0, span)
    state = plant.reset(ep_seed, _start_state(path.sample([t0])[0], ex, ref_speed, rng))
    if ex.mode == "plan":
        controller = Perturbed(tracker(world, ep_seed), vehicle, noise_cov, ex.hold, ep_seed)
        shifted = path.shifted(t0)

        def propose(state):
            return controller.act(state, plant.time, shifted)
    else:
        propose = _uniform_controls(vehicle, ex.hold, rng)
    states, controls, times, grounds = [state], [], [0.0], [plant.logged_ground(state)]
    for _ in range(round(duration / vehicle.dt)):
        a, w = propose(state)
        u_applied = _in_band(a, w, state, ex, ref_speed)
        state = plant.step(u_applied)
        if not np.isfinite(state).all():
            break
        states.append(state)
        controls.append(u_applied)
        times.append(plant.time)
        grounds.append(plant.logged_ground(state))
        if distance(state[POSITION])[0] > ex.max_distance:
            break
    return states, controls, times, grounds


def _start_state(ref: np.ndarray, ex: Excitation, ref_speed: float, rng) -> np.ndarray:
    """A D_rand episode's start: the reference point ``ref`` with a random heading offset, speed and steering."""
    return np.array(
        [
            ref[X],
            ref[Y],
            ref[YAW] + rng.uniform(-ex.heading, ex.heading),
            rng.uniform(*ex.speed) * ref_speed,
            rng.uniform(-ex.steer, ex.steer),
        ]
    )


def _uniform_controls(vehicle: VehicleParams, hold: tuple[int, int], rng) -> Callable[[np.ndarray], np.ndarray]:
    """``propose(state) → u``: controls uniform over the bounds, each held for a number of
    periods drawn from ``hold``."""
    u, left = np.zeros(2), 0

    def propose(_state: np.ndarray) -> np.ndarray:
        nonlocal u, left
        if left <= 0:
            u = rng.uniform(vehicle.u_min, vehicle.u_max)
            left = int(rng.integers(hold[0], hold[1] + 1))
        left -= 1
        return u

    return propose


def _in_band(a: float, w: float, state: np.ndarray, ex: Excitation, ref_speed: float) -> np.ndarray:
    """``[a, ω]`` turned back toward the speed band [0, speed_max × the top speed] and the steering band ±steer_max."""
    if state[SPEED] > ex.speed_max * ref_speed:
        a = -abs(a)
    elif state[SPEED] < 0.0:
        a = abs(a)
    if abs(state[STEER]) > ex.steer_max:
        w = -np.sign(state[STEER]) * abs(w)
    return np.array([a, w])


def lap_controllers(cfg: Config) -> tuple[str, str]:
    """(the learned controller, its baseline) that drive the training's laps: ``KIND-mppi`` and
    nominal MPPI, or under ``collection.under_observer`` ``KIND-dob-mppi`` and ``dob-mppi``."""
    if cfg.collection.under_observer:
        return observed_name(cfg.residual.kind), OBSERVER
    return learned_name(cfg.residual.kind), NOMINAL


def run_lap(
    cfg: Config,
    residual: Residual | None,
    seed: int,
    episode: int,
    noise: float | None = None,
    wrap=None,
    controllers: tuple[str, str] | None = None,
) -> tuple[EpisodeLog, Transitions]:
    """One task lap of ``cfg.duration`` seconds at ``seed`` in :func:`world_for` its seed, driven by
    the learned-model controller of ``residual`` (its current weights), or by its baseline when
    ``residual`` is None, its controls perturbed (:class:`Perturbed`) by ``noise`` × MPPI's Σ
    (default ``collection.lap_noise``; 0: not perturbed). Returns the log and its transitions
    (source TASK, id ``episode``). ``wrap(controller, plant)``: what drives the lap instead;
    ``controllers``: (learned, baseline) instead of :func:`lap_controllers`'."""
    world = world_for(cfg, seed)
    learned, baseline = controllers or lap_controllers(cfg)
    name = baseline if residual is None else learned
    controller = build_controller(name, cfg, world, seed=seed, residual=residual)
    noise = cfg.collection.lap_noise if noise is None else noise
    if noise > 0:
        cov = noise * np.asarray(cfg.mppi.noise_cov, dtype=float)
        controller = Perturbed(controller, cfg.vehicle, cov, cfg.collection.excitation.hold, seed)
    if wrap is not None:
        controller = wrap(controller, world.plant)
    meta = {"plant": cfg.plant.name, "controller": name}
    log = run_episode(world.plant, controller, world.path, cfg.duration, seed, cfg.episode, meta, world.start)
    return log, Transitions.from_trajectory(log.state, log.control, log.t, TASK, episode, log.extras.get("ground"))


def collect_task(cfg: Config, residual: Residual, round_: int) -> tuple[EpisodeLog, Transitions]:
    """One D_task round: the current model drives the task lap of seed ``training_seed(seed, 100 +
    round)`` (episode id ``10_000 + round``)."""
    return run_lap(cfg, residual, training_seed(cfg.seed, LAP + round_), 10_000 + round_)


def collect_held_out(cfg: Config, residual: Residual | None, round_: int, horizon: int) -> list[HeldOutLap]:
    """The held-out laps of one round (``collection.val_laps`` of them; nominal MPPI in round 0):
    seeds ``training_seed(seed, 500 + 10 × round + j)``, episode ids ``HELD_OUT + 10 × round + j``.
    Under the transfer protocol their phases are ones no training lap ran under. Each lap's log,
    transitions and ``collection.val_branches`` starts of ``horizon``-step open-loop branches
    (:class:`~experiments.learning.branching.Brancher`; None when 0) — under the transfer protocol
    on a plant without a simulator (the kinematic one) also under another phase of δ(t), drawn
    from seed ``training_seed(seed, 600 + 10 × round + j)``."""
    col, steps = cfg.collection, round(cfg.duration / cfg.vehicle.dt)
    stride = max(1, (steps - horizon) // col.val_branches + 1) if col.val_branches else 0
    laps = []
    for j in range(col.val_laps):
        seed = training_seed(cfg.seed, HELD + 10 * round_ + j)
        made: list[Brancher] = []
        other = _other_realisation(cfg, training_seed(cfg.seed, OTHER + 10 * round_ + j))

        def wrap(controller, plant, seed=seed, made=made, other=other):
            other = None if plant.offers("simulator") else other
            made.append(
                Brancher(controller, plant, cfg.vehicle, horizon, stride, steps, cfg.mppi.noise_cov, seed, other)
            )
            return made[-1]

        log, part = run_lap(cfg, residual if round_ > 0 else None, seed, HELD_OUT + 10 * round_ + j,
                            wrap=wrap if stride else None)  # fmt: skip
        laps.append(HeldOutLap(log, part, *(made[0].branches(len(part)) if made else (None, None))))
    return laps


def _other_realisation(cfg: Config, seed: int):
    """Another phase of δ(t) (seed ``seed``) under a protocol that draws conditions, else None."""
    if not (protocol_of(cfg.collection.protocol).draws_conditions and cfg.disturbance.enabled):
        return None
    return dataclasses.replace(cfg.disturbance, random_phase=True).realize(seed)


def closed_loop_laps(
    cfg: Config, residual: Residual | None, offset: int, n: int, first_episode: int, controllers=None
) -> list[dict]:
    """The metrics of ``n`` unperturbed laps at seeds ``training_seed(seed, offset + j)``, driven by
    the learned-model MPPI of ``residual`` (its baseline when None: :func:`lap_controllers`, or
    ``controllers``)."""
    from mjx_vehicle.metrics import episode_metrics

    path = build_path(cfg)
    laps = (
        run_lap(
            cfg, residual, training_seed(cfg.seed, offset + j), first_episode + j, noise=0.0, controllers=controllers
        )
        for j in range(n)
    )
    return [episode_metrics(log, path) for log, _ in laps]


def accept(cfg: Config, residual: Residual) -> dict:
    """The closed-loop acceptance test of a trained residual: its learned-model MPPI and its
    baseline (:func:`lap_controllers`: nominal MPPI, or ``dob-mppi`` under the observer) drive
    ``collection.accept_laps`` laps at seeds ``training_seed(seed, 700 + j)`` (unperturbed; under the
    transfer protocol at phases no other training lap saw); while the learned controller tracks
    them worse than the baseline (mean position RMSE), β is halved — twice at most, then β = 0,
    the bicycle. Sets ``residual.gate``; with ``collection.accept_observed`` then ``KIND-dob-mppi``
    and ``KIND-adapt-mppi`` against ``dob-mppi`` on the same laps set ``residual.observer_scale``
    and ``adapt_scale``: 1 where each tracks no worse, else 0 (no halving: on the car ICODE + the
    observer tracked worse the more of ICODE it kept, 8 of 9 trainings at f4d7632). Returns what it measured."""
    col, kind = cfg.collection, cfg.residual.kind
    report = _halving(cfg, residual, residual.gate, lap_controllers(cfg))
    report["gate"] = [float(b) for b in residual.gate]
    if not col.accept_observed or col.under_observer:
        return report
    observer = None  # dob-mppi's laps, driven once for both tests (the same seeds: the same laps)
    for name, knob, key in ((observed_name(kind), residual.observer_scale, "observed"),
                            (adapted_name(kind), residual.adapt_scale, "adapted")):  # fmt: skip
        if key == "observed" and not residual.gate.any():  # β = 0: it is dob-mppi already
            continue
        test = _halving(cfg, residual, knob, (name, OBSERVER), (1.0,), observer)  # kept whole, or 0
        report[key], observer = test | {"against": OBSERVER, "scale": float(knob)}, test["nominal"]
    return report


def _halving(cfg: Config, residual: Residual, knob, controllers, scales=(1.0, 0.5, 0.25), baseline=None) -> dict:
    """The acceptance's rule on ``knob`` (a buffer of ``residual``): the learned controller of
    ``controllers`` at knob × each of ``scales`` (1, ½, ¼) against its baseline on the acceptance
    laps (``baseline``: its ``nominal`` entry, measured already), the first that tracks no worse (to
    :data:`ROUNDING`; and loses no more laps) kept, else 0."""
    n = cfg.collection.accept_laps

    def rmse(model: Residual | None) -> tuple[float, int]:
        metrics = closed_loop_laps(cfg, model, ACCEPT, n, 40_000, controllers)
        return float(np.mean([m["rmse_position"] for m in metrics])), sum(bool(m["failed"]) for m in metrics)

    nominal, nominal_failed = (baseline["rmse_position"], baseline["failed"]) if baseline else rmse(None)
    start = knob.clone()
    tries = []
    for scale in scales:
        knob.copy_(start * scale)
        learned, failed = rmse(residual)
        tries.append({"scale": scale, "rmse_position": learned, "failed": failed})
        if learned <= nominal * (1.0 + ROUNDING) and failed <= nominal_failed:
            break
    else:
        knob.zero_()
        tries.append({"scale": 0.0, "rmse_position": nominal, "failed": nominal_failed})
    return {"laps": n, "nominal": {"rmse_position": nominal, "failed": nominal_failed}, "tries": tries}
