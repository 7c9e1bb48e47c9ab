"""The MuJoCo car plant: an MJCF multibody car driven through its steering and drive servos, on
MuJoCo's contact friction or on Magic Formula tyres, pushed by δ(t) as a moving road or a gust.

Control ``u = [a, ω]`` is turned into servo set-points within each physics substep: the commanded
speed integrates a (|a| ≤ a_max) and the commanded bicycle steering angle integrates ω
(|ω| ≤ ω_max) within δ_max and the wheels' steering limits. The steering set-point is split into
left/right wheel angles by Ackermann geometry; the drive set-point is a wheel speed v/r.

The state ``[x, y, θ, v, δ]`` is read after each step: the ``rear_axle`` site's position, the
chassis yaw (continuous, not wrapped), the site's forward speed in the chassis frame (relative to
the road in road mode), and the bicycle-equivalent of the measured steering joint angles. The
simulation itself is :class:`~mjx_vehicle.plants.car_physics.CarPhysics` with one copy; a
controller that plans on the true physics (``mujoco-mppi``) gets K more copies from
:meth:`MujocoCarPlant.simulator`.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import warnings
from dataclasses import dataclass

import mujoco
import numpy as np

from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.errors import UsageError
from mjx_vehicle.facts import PlantFacts
from mjx_vehicle.plants.base import PLANTS, SCENARIO_DIR, Plant
from mjx_vehicle.plants.car_contact import TyreModel
from mjx_vehicle.plants.car_drive import DRIVETRAINS, Drivetrain, SteeringActuator, torque_drive
from mjx_vehicle.plants.car_geometry import inspect_car, steering_lock
from mjx_vehicle.plants.car_physics import CarPhysics
from mjx_vehicle.plants.mjcf import build_spec, exclude_tyres, mujoco_warnings, resolve_xml
from mjx_vehicle.plants.terrain import Terrain, TerrainSpec, floor_is_terrain, grip_map
from mjx_vehicle.tyres import TyreParams

MEASUREMENTS = ("grade", "bank", "yaw_rate", "lateral_velocity")
"""The keys of :meth:`MujocoCarPlant.measure`."""

TYRES = ("contact", "magic-formula")
DRIVES = ("differential", "locked")

GROUND = TerrainSpec()  # the terrain keys' defaults


@dataclass(frozen=True)
class MujocoCarOptions:
    """``[plant]`` keys of the MJCF car: its file, its tyres and variants built with ``mujoco.MjSpec``.

    Attributes:
        xml: an MJCF file that follows models/xml/README.md; "" is the default car (models/xml/car.xml).
        tyres: ``contact`` — MuJoCo's friction cone (sticks, then lets go at μN); ``magic-formula`` —
            Pacejka's combined-slip forces from each wheel's slip (CommonRoad's formulas and its
            vehicle-2 tyre), applied at the contact point, MuJoCo's contact keeping only the normal
            support.
        relaxation: the Magic Formula tyres' relaxation length σ (m).
        drive: ``differential`` — each driven wheel's speed set-point follows its own rolling speed in
            a turn (Ackermann kinematics), as a differential lets it; ``locked`` — every driven wheel
            at v/r, a locked axle that scrubs in turns (understeer).
        mass_scale: multiplies every mass and inertia.
        friction: tyre–road friction (0: the tyre geoms' value in the file). With contact tyres it is
            MuJoCo's sliding friction; with the Magic Formula it scales the peak forces (Pacejka's
            λ_μ: 1 is the tyre data's dry road, ≈ 0.5 a wet one).
        wheelbase: moves the steered axle to this distance (m) (0: as in the file).
        steer_kp: stiffness of the steering servos (N·m/rad) (0: as in the file).
        steer_rate, steer_lag: the steering actuator (:class:`~mjx_vehicle.plants.car_drive.
            SteeringActuator`): the most steering rate it realises (rad/s, bicycle-equivalent; 0: the
            command's) and the time constant of its lag (s; 0: none). A road car's electric power
            steering turns the road wheels at up to ≈ 0.5–1 rad/s with a bandwidth of a few Hz.
        drivetrain, power, rolling_resistance, drag_area, traction: the drive (:class:`~mjx_vehicle.
            plants.car_drive.Drivetrain`): ``servo`` — the file's wheel-speed servos hold ∫a dt (an ideal
            drive that, with ``traction`` on, keeps each driven tyre's slip near its peak: a traction
            control and ABS, :class:`~mjx_vehicle.plants.car_drive.TractionControl`; Magic Formula
            tyres); ``torque`` — a is a force demand M·a on the driven wheels within ``power`` (W; 0:
            none) and brakes on every wheel; and the resistances, in either mode: C_rr and C_d·A (m²).
            A mid-size road car: ≈ 60–100 kW, C_rr ≈ 0.01–0.015, C_d·A ≈ 0.6–0.7 m².
        suspension, suspension_damping: a spring and damper at each corner
            (:func:`~mjx_vehicle.plants.mjcf.add_suspension`): the ride frequency (Hz; 0: the file's
            car as it is, rigid unless the file says otherwise) and damping ratio. A road car: ≈ 1–1.5 Hz, 0.2–0.4.
            A rigid car on a twisted surface (hills) stands on two wheels.
        terrain, terrain_height, terrain_wavelength, terrain_grade, terrain_seed, terrain_slope,
            terrain_size, terrain_grid: the ground (:mod:`~mjx_vehicle.plants.terrain`): "" — the
            file's floor (a height field if the file makes it one); ``hills`` — a random field of
            plane waves of wavelength λ = ``terrain_wavelength`` (m) (:class:`~mjx_vehicle.plants.
            terrain.Hills`), its peak at most A = ``terrain_height`` (m) and its steepest grade at
            most ``terrain_grade`` (0: no bound but A's), one of the two attained; its realisation
            is ``terrain_seed``'s (−1: drawn from the episode's seed where ``condition.draw``, else
            the one fixed realisation; ≥ 0: that seed's, whatever the episode's); ``plane`` — level;
            or a map file (``.png``: grey level × ``terrain_height``; ``.npy``: heights in m; first
            row the +y edge), ``terrain_size`` m either side of the origin along x. Every terrain is
            tilted by ``terrain_slope`` = (∂h/∂x, ∂h/∂y), and built on a grid of ``terrain_grid`` m
            out to ±``terrain_size`` m. It replaces the file's ``floor`` geom.
        grip, grip_low: the road's friction by position, a factor on the tyres' λ_μ
            (:func:`~mjx_vehicle.plants.terrain.grip_map`): "" — uniform; ``patches`` — a
            checkerboard of 10 m squares at ``grip_low`` and 1; or a map file (as ``terrain``). Magic
            Formula tyres only (MuJoCo's contact friction is one number per geom).
    """

    xml: str = ""
    tyres: str = "magic-formula"
    relaxation: float = 0.4
    drive: str = "differential"
    mass_scale: float = 1.0
    friction: float = 0.0
    wheelbase: float = 0.0
    steer_kp: float = 0.0
    steer_rate: float = 0.0
    steer_lag: float = 0.0
    drivetrain: str = "servo"
    power: float = 0.0
    rolling_resistance: float = 0.0
    drag_area: float = 0.0
    traction: bool = True
    suspension: float = 0.0
    suspension_damping: float = 0.3
    terrain: str = GROUND.terrain
    terrain_height: float = GROUND.height
    terrain_wavelength: float = GROUND.wavelength
    terrain_grade: float = GROUND.grade
    terrain_seed: int = GROUND.seed
    terrain_slope: tuple[float, float] = GROUND.slope
    terrain_size: float = GROUND.size
    terrain_grid: float = GROUND.grid
    grip: str = ""
    grip_low: float = 0.5

    @property
    def ground(self) -> TerrainSpec:
        return TerrainSpec(
            self.terrain, self.terrain_height, self.terrain_wavelength, tuple(self.terrain_slope),
            self.terrain_size, self.terrain_grid, self.terrain_grade, self.terrain_seed,
        )  # fmt: skip

    def realize(self, seed: int) -> MujocoCarOptions:
        """The options an episode of ``seed`` runs under where the condition is drawn
        (``condition.draw``): random hills (``terrain_seed`` −1) take that seed's realisation."""
        if self.terrain == "hills" and self.terrain_seed < 0:
            return dataclasses.replace(self, terrain_seed=seed)
        return self

    def limits(self) -> dict[str, float]:
        """The bounds of the car's own spec that every controller's bicycle is given (``[vehicle]``
        keys): its steering lock (:func:`~mjx_vehicle.plants.car_geometry.steering_lock`) and the
        power steering's rate, where it has one. (Its power bounds a = P / (M v) only above the
        speed P / (M a_max): 23 m/s for the `car` scenarios' 60 kW, past every path's speed.)"""
        lock = steering_lock(self)
        rate = {"steer_rate_max": self.steer_rate} if self.steer_rate > 0 else {}
        return ({"delta_max": lock} if math.isfinite(lock) else {}) | rate

    def condition(self) -> dict:
        """The random elements these (realised) options fix: the hills' realisation seed ("fixed": −1)."""
        if self.terrain != "hills":
            return {}
        return {"terrain": self.terrain_seed if self.terrain_seed >= 0 else "fixed"}

    def __post_init__(self):
        if self.tyres not in TYRES:
            raise UsageError(f"plant.tyres must be one of {', '.join(TYRES)}, got {self.tyres!r}")
        if self.drive not in DRIVES:
            raise UsageError(f"plant.drive must be one of {', '.join(DRIVES)}, got {self.drive!r}")
        if not self.mass_scale > 0 or not self.relaxation > 0:
            raise UsageError(
                f"plant.mass_scale and plant.relaxation must be > 0, got {self.mass_scale}, {self.relaxation}"
            )
        for key in ("friction", "wheelbase", "steer_kp"):
            if getattr(self, key) < 0:
                raise UsageError(f"plant.{key} must be ≥ 0 (0 keeps the file's value), got {getattr(self, key)}")
        if self.drivetrain not in DRIVETRAINS:
            raise UsageError(f"plant.drivetrain must be one of {', '.join(DRIVETRAINS)}, got {self.drivetrain!r}")
        for key in ("steer_rate", "steer_lag", "power", "rolling_resistance", "drag_area", "suspension"):
            if not (getattr(self, key) >= 0 and math.isfinite(getattr(self, key))):
                raise UsageError(f"plant.{key} must be ≥ 0 (0: none), got {getattr(self, key)}")
        if self.terrain_seed < -1 or not self.terrain_grade >= 0:
            raise UsageError(
                "plant.terrain_seed must be ≥ −1 and plant.terrain_grade ≥ 0, "
                f"got {self.terrain_seed}, {self.terrain_grade}"
            )
        if not all(math.isfinite(v) for v in (self.terrain_height, *self.terrain_slope)):
            raise UsageError(f"plant.terrain_height and plant.terrain_slope must be finite, got {self.terrain_height}")


@PLANTS.register(
    "mujoco-car",
    "MuJoCo multibody car (models/xml/car.xml or --plant-xml): Magic Formula or contact tyres, δ(t) as "
    "a moving road or a chassis wrench",
    options=MujocoCarOptions,
    scenario_dir=SCENARIO_DIR / "mujoco-car",
    default_scenario="clock",
)
class MujocoCarPlant(Plant):
    """A car from an MJCF file that follows the naming contract (``models/xml/README.md``).

    Args:
        params: control limits and period (the control period must be a whole number of physics steps).
        disturbance: δ(t). ``road``: the road under the tyres moves with δ_xy(t) and turns at δ_θ(t)
            about the rear axle (Magic Formula tyres only); ``velocity``: the chassis wrench that gives
            a free body exactly the drift δ(t) (F = M·dδ_xy/dt, τ_z = I_zz·dδ_θ/dt about the car's
            centre of mass); ``force``: the amplitudes read as N, N, N·m.
        options: the car's file, tyres and variant keys.
    """

    def __init__(self, params: VehicleParams, disturbance: Disturbance, options: MujocoCarOptions | None = None):
        options = options or MujocoCarOptions()
        self.params = params
        self.disturbance = disturbance
        self.options = options
        self.xml = resolve_xml(options.xml)
        with mujoco_warnings() as notes:  # shown once the car is known to be good (below)
            spec = build_spec(options)
            ground = Terrain.build(options.ground)
            if ground is not None:
                ground.install(spec)
            if options.tyres == "magic-formula" and (ground is not None or floor_is_terrain(spec)):
                exclude_tyres(spec)  # the tyres carry the car on a terrain themselves (CarPhysics)
            try:
                self.model = spec.compile()
            except ValueError as exc:  # MuJoCo's compiler: a bad value, a missing asset, a repeated name
                raise UsageError(f"cannot compile plant xml {self.xml}: {' '.join(str(exc).split())}") from None
        self.geometry = inspect_car(self.model, params.dt, str(self.xml))
        self.terrain = Terrain.from_model(self.model)  # as MuJoCo holds it: the heights its contacts see
        if options.drivetrain == "torque":
            torque_drive(self.model, self.geometry)
        if disturbance.enabled and disturbance.mode == "road" and options.tyres != "magic-formula":
            raise UsageError(
                "disturbance.mode 'road' moves the road under slipping tyres: it needs plant.tyres = 'magic-formula' "
                "(contact tyres only grip or let go)"
            )
        self.tyres = None
        if options.tyres == "magic-formula":
            mu = float(self.model.geom_friction[self.geometry.wheels.geoms[0], 0])  # the file's, or plant.friction
            self.tyres = TyreModel(TyreParams.from_commonroad(2), mu=mu, relaxation=options.relaxation)
        if options.grip and options.tyres != "magic-formula":
            raise UsageError(
                "plant.grip varies the road's friction under the tyres: it needs plant.tyres = 'magic-formula'"
            )
        self.grip = grip_map(options.grip, options.grip_low, options.terrain_size, options.terrain_grid)
        self.physics = self._physics(1, 1)
        # a floor that is a height field (or anything but planes) makes the dynamics depend on the pose
        self.pose_invariant = self.terrain is None
        for note in notes:
            warnings.warn(f"plant xml {self.xml}: MuJoCo: {note}", RuntimeWarning, stacklevel=2)

    def _physics(self, nsim: int, nthread: int, timestep: float = 0.0) -> CarPhysics:
        """``nsim`` copies of the car; ``timestep`` > 0 steps them at that physics step instead of the
        file's (it must divide the control period)."""
        differential = self.options.drive == "differential"
        o = self.options
        steering = SteeringActuator(o.steer_rate, o.steer_lag)
        drivetrain = Drivetrain(o.drivetrain, o.power, o.rolling_resistance, o.drag_area, o.traction)
        model, geometry = self.model, self.geometry
        if timestep > 0 and abs(timestep - model.opt.timestep) > 1e-12:
            substeps = round(self.params.dt / timestep)
            if substeps < 1 or abs(substeps * timestep - self.params.dt) > 1e-9:
                raise UsageError(
                    f"a physics step of {timestep} s does not divide the control period {self.params.dt} s"
                )
            model = copy.deepcopy(model)
            model.opt.timestep = self.params.dt / substeps
            geometry = dataclasses.replace(geometry, substeps=substeps)
        return CarPhysics(
            model, geometry, self.params, self.disturbance, self.tyres, differential, nsim, nthread,
            steering, drivetrain, self.terrain, self.grip,
        )  # fmt: skip

    @property
    def mass(self) -> float:
        return self.physics.mass

    @property
    def renderable(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        return self.model, self.physics.batch.get_data(0)

    @property
    def time(self) -> float:
        return self.physics.time

    def reset(self, seed: int, state: np.ndarray) -> np.ndarray:
        """Place the car at ``state`` (rear axle at (x, y), yaw θ, speed v, steering δ), rolling
        without slip (relative to the road in road mode).

        The plant is deterministic; ``seed`` is accepted for the shared protocol.
        """
        self.physics.reset(np.asarray(state, dtype=float))
        return self.physics.observe()[0]

    def place(self, state: np.ndarray, time: float) -> np.ndarray:
        """:meth:`reset` at time ``time`` (s): the car at ``state`` rolling without slip on its own
        ground (its terrain) and road (δ(t) at ``time``), at rest on its wheels — its yaw rate the
        kinematic one, its tyres undeflected: the car's hidden state as a reset makes it."""
        self.physics.reset(np.asarray(state, dtype=float), time)
        return self.physics.observe()[0]

    def step(self, u: np.ndarray) -> np.ndarray:
        self.physics.step(np.asarray(u, dtype=float)[None])
        return self.physics.observe()[0]

    def measure(self) -> dict[str, float]:
        """The car's sensors now: ``grade``, ``bank`` (its IMU: the sines of the body's pitch, nose
        up > 0, and roll, left side up > 0), ``yaw_rate`` (rad/s) and ``lateral_velocity`` (m/s at
        the rear axle, left > 0)."""
        return dict(zip(MEASUREMENTS, (float(v) for v in self._sensors()), strict=True))

    def _sensors(self) -> np.ndarray:
        """:meth:`measure`'s values ``[4]``: the z components of the body's x and y axes (gravity
        along them, as an IMU reads it), the body's yaw rate, the rear axle's left velocity."""
        R, velocity = self.physics.axle_velocity()
        yaw_rate = self.physics.bound("cvel")[0, self.physics.site_body, 2]
        return np.array([R[0, 2, 0], R[0, 2, 1], yaw_rate, float(R[0, :, 1] @ velocity[0])])

    def facts(self) -> PlantFacts:
        """Not the bicycle; its sensors (:meth:`measure`) and the slope of its known ground (the
        terrain it was built on; level without one) for ``residual.terrain = "map"``."""
        return PlantFacts(sensors=self.measure, ground_map=self.ground_map)

    def ground_map(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """``[B, 2]``: the grade and bank of a car whose body lies on this plant's ground at the rear
        axle's poses (x, y, θ): with s the ground's slope along the heading (and across it, to the
        left), s/√(1 + s²) — the z component of the body axis laid on the surface."""
        x, y, yaw = (np.atleast_1d(np.asarray(a, float)) for a in (x, y, yaw))
        if self.terrain is None:
            return np.zeros((len(x), 2))
        gx, gy = np.moveaxis(self.terrain.gradient(x, y), -1, 0)
        c, s = np.cos(yaw), np.sin(yaw)
        along, across = gx * c + gy * s, -gx * s + gy * c
        return np.column_stack((along / np.sqrt(1 + along**2), across / np.sqrt(1 + across**2)))

    def record(self) -> dict[str, np.ndarray]:
        """What a video needs to redraw this instant: the full ``qpos``; the tyre forces (N, world
        frame), their contact points and slips (κ, α) of the last substep (Magic Formula tyres); the
        disturbance: the road's velocity at the rear axle and its turn rate (road mode, m/s, m/s,
        rad/s) or the chassis force (gusts, N)."""
        physics = self.physics
        out = {"qpos": np.array(physics.bound("qpos")[0]), "ground": self.logged_ground(physics.observe()[0])}
        if self.tyres is not None:
            out["tyre_force"] = np.array(physics.tyre_force[0])
            out["tyre_contact"] = np.array(physics.tyre_contact[0])
            out["tyre_slip"] = np.array(physics.tyre_slip[0])
        if self.disturbance.enabled:
            if physics.road:
                out["road"] = self.disturbance.components(physics.time)
            else:
                out["gust"] = np.array(physics.bound("xfrc_applied")[0, self.geometry.chassis, :3])
        return out

    def simulator(self, nsim: int, nthread: int = 0, timestep: float = 0.0) -> CarRollout:
        """K = ``nsim`` copies of this plant for a controller that plans on its physics, stepped at
        ``timestep`` (s; 0: the plant's own physics step)."""
        return CarRollout(self, nsim, nthread, timestep)


class CarRollout:
    """Rollouts of the plant's own physics from its current state (what ``mujoco-mppi`` samples).

    Args:
        plant: the plant whose state every rollout starts from.
        nsim: K, the copies stepped together; nthread: their threads (0: all CPUs).
        timestep: the copies' physics step (s; 0: the plant's). A coarser step is cheaper and less
            exact: the copies then start from the plant's state and integrate it at their own step.
    """

    def __init__(self, plant: MujocoCarPlant, nsim: int, nthread: int = 0, timestep: float = 0.0):
        self.plant = plant
        self.nsim = nsim
        self._many = plant._physics(nsim, nthread, timestep)
        self._one = plant._physics(1, 1, timestep)

    def rollout(self, controls: np.ndarray) -> np.ndarray:
        """States ``[H, n, 5]`` after each of the controls ``[H, n, 2]``, every copy started from the
        plant's state now; n is K or 1."""
        controls = np.asarray(controls, dtype=float)
        physics = self._one if controls.shape[1] == 1 else self._many
        if controls.shape[1] != physics.nsim:
            raise ValueError(f"rollout takes {self.nsim} or 1 control sequences, got {controls.shape[1]}")
        physics.restore(self.plant.physics.snapshot())
        out = np.empty((len(controls), physics.nsim, 5))
        for k, u in enumerate(controls):
            physics.step(u)
            out[k] = physics.observe()
        return out
