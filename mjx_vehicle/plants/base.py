"""The Plant base (what the closed loop drives; numpy in, numpy out), the plant registry and the
``[plant]`` config section.

A plant is a :class:`Plant` subclass built as ``cls(params, disturbance, options)`` and registered
with its options dataclass (``@PLANTS.register(name, doc, options=...)`` in its own module). Its
options are the keys of ``[plant]`` beside ``name``; an unknown key is an error naming the plant.
The built-in plants are the modules of this package (found by scan); other packages add theirs
through the entry-point group ``mjx_vehicle.plants``. A plant's named scenarios are TOML files in a
folder (:mod:`mjx_vehicle.scenario`; the built-in plants': :data:`SCENARIO_DIR`/PLANT/), registered
with it as ``scenario_dir``.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.facts import PlantFacts, measured_ground
from mjx_vehicle.registry import Choice, Registry


class Plant(abc.ABC):
    """A system advanced one control period at a time.

    A plant is built as ``cls(params, disturbance, options)``: the vehicle limits and control period,
    the disturbance realisation it applies, and its own options dataclass (registered with it in
    :data:`mjx_vehicle.plants.PLANTS`).

    ``reset(seed, state)`` puts it at ``state [5]`` (m, m, rad, m/s, rad) at t = 0 and returns the
    state it actually reached; ``step(u [2])`` applies u for ``params.dt`` and returns the new state.

    Optional surface, with defaults here:
        renderable: ``(MjModel, MjData)`` for plants that can be drawn, else None.
        record(): per-step arrays the episode log keeps (e.g. ``qpos`` for videos).
        place(state, time): ``reset`` at time ``time`` instead of 0 (a plant whose δ(t) has moved on),
            for an experiment that starts a plant of one realisation from another's state; or
            NotImplementedError (the default).
        simulator(nsim, nthread, timestep): copies of the plant that a controller can roll out from
            the plant's current state (``mujoco-mppi``), optionally at a coarser physics step, or None.
        bicycle: True when the plant *is* the kinematic bicycle moved by δ(t) added to ẋ, so that the
            bicycle plus δ(t) (``oracle-mppi``) is its model.
        facts(): what a controller may know of the plant (:class:`~mjx_vehicle.facts.PlantFacts`);
            by default only ``bicycle``. A plant with ``bicycle = True`` gives its δ(t) there (and its
            steering gain and drag, where it has those errors), which ``oracle-mppi`` reads.
        measure(): what the car's own sensors read now, ``{name: float}`` (``{}`` by default):
            ``grade`` and ``bank`` (the sines of its body's pitch, nose up > 0, and roll, left side up
            > 0: gravity along its x and y as an IMU reads it; what a ``car``-input residual sees,
            :mod:`controllers.ground`), and any others it documents. A plant that measures them
            also gives ``facts().sensors`` (and ``facts().ground_map``, where it has a known ground) and
            logs ``ground [4]`` in ``record()`` (:meth:`logged_ground`: the measured grade and bank,
            then the map's at its pose, zeros without a map), which training reads.
        pose_invariant: True when its own dynamics do not depend on where the car is or which way it
            points (a uniform, flat road; δ(t) aside); ``train`` then gives a transfer-protocol
            residual body-frame inputs (``residual.inputs = "auto"``). False, the safe default.
    """

    params: VehicleParams
    renderable = None
    bicycle: bool = False
    pose_invariant: bool = False

    def simulator(self, nsim: int, nthread: int = 0, timestep: float = 0.0):
        """K = ``nsim`` copies of this plant, each started from its current state by ``rollout(controls
        [H, K, 2]) -> states [H, K, 5]``, stepped at ``timestep`` (s; 0: the plant's own step); None
        when the plant cannot be copied (the default)."""
        return None

    def place(self, state: np.ndarray, time: float) -> np.ndarray:
        """Put the plant at ``state [5]`` at time ``time`` (s), whatever it did before, and return the
        state it reached: :meth:`reset` at ``time`` (what the plant holds beyond the five states, its
        choice for them as ``reset``'s). Not every plant can (the default raises NotImplementedError)."""
        raise NotImplementedError(f"plant {type(self).__name__} cannot be placed at a state and time")

    def measure(self) -> dict[str, float]:
        """What its sensors read now (nothing by default: see the class's optional surface)."""
        return {}

    def logged_ground(self, state) -> np.ndarray:
        """``[4]``: what training logs of the ground at ``state`` (the plant's current one) — the
        grade and bank it measures (:meth:`measure`; 0 where it has none) and those of its map at the
        state's pose (``facts().ground_map``; zeros without one)."""
        facts = self.facts()
        pose = np.asarray(state, float)[:3]
        mapped = np.zeros(2) if facts.ground_map is None else np.asarray(facts.ground_map(*pose[:, None]))[0]
        return np.concatenate([measured_ground(self.measure()), mapped])

    def facts(self) -> PlantFacts:
        """What a controller may know of this plant: by default only whether it is the bicycle
        plus δ(t) (``bicycle``), with none of its errors and no δ(t)."""
        return PlantFacts(bicycle=self.bicycle)

    @property
    @abc.abstractmethod
    def time(self) -> float:
        """Simulated time since the last reset (s)."""

    @abc.abstractmethod
    def reset(self, seed: int, state: np.ndarray) -> np.ndarray: ...

    @abc.abstractmethod
    def step(self, u: np.ndarray) -> np.ndarray: ...

    def record(self) -> dict[str, np.ndarray]:
        """What the episode log keeps of this instant beyond the state (nothing by default)."""
        return {}

    @classmethod
    def offers(cls, requirement: str) -> bool:
        """Whether this plant class offers what a controller ``requires`` (``bicycle``, ``simulator``)
        or a scene to draw (``render``), to be placed at a state and time (``place``), or sensors
        (``measure``)."""
        if requirement == "bicycle":
            return cls.bicycle
        if requirement == "render":
            return cls.renderable is not Plant.renderable
        if requirement == "simulator":
            return cls.simulator is not Plant.simulator
        if requirement == "place":
            return cls.place is not Plant.place
        if requirement == "measure":
            return cls.measure is not Plant.measure
        raise ValueError(f"unknown plant requirement {requirement!r}")


SCENARIO_DIR = Path(__file__).parent / "scenarios"
"""The built-in plants' scenario folders, one per plant (``kinematic/``, ``mujoco-car/``)."""

PLANTS: Registry[type[Plant]] = Registry("plant", group="mjx_vehicle.plants", scan="mjx_vehicle.plants")


@dataclass(frozen=True)
class PlantConfig(Choice):
    """Config section ``[plant]``: a registered plant (``name``) and its options (flat beside it)."""

    registry = PLANTS
    name: str = "kinematic"
