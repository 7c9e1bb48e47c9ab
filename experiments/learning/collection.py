"""Section ``[collection]``: what ``train`` collects for the fitter — the protocol, D_rand and its
excitation, the aggregation rounds, the held-out and acceptance laps — and the protocol's rules.

The fitter's own keys (loss, optimiser, split, validation horizon, gate) are ``[training]``
(:class:`controllers.trainer.TrainingConfig`); this section is read only by
:mod:`experiments.learning.collect` and :mod:`experiments.learning.train`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mjx_vehicle.errors import UsageError

EXCITATIONS = ("uniform", "plan")


@dataclass(frozen=True)
class Protocol:
    """What a training protocol decides: everything else asks this object, never the name.

    Attributes:
        name: ``transfer`` or ``paper`` (``collection.protocol``).
        draws_conditions: every training episode — D_rand, the D_task laps, the held-out and the
            acceptance laps — runs under a condition drawn from its own training seed (δ(t)'s
            phases, the terrain's realisation, the start offset: :mod:`mjx_vehicle.conditions`;
            none an evaluation draws), and ``inputs = "auto"`` is chosen for a model of the car's
            own physics; False: everything under the one realisation the config names, D_rand in
            the config's own world, and ``auto`` inputs see the pose (the place on the lap).
    """

    name: str
    draws_conditions: bool


_PROTOCOLS = {
    "transfer": Protocol("transfer", draws_conditions=True),
    "paper": Protocol("paper", draws_conditions=False),
}
PROTOCOLS = tuple(_PROTOCOLS)


def protocol_of(name: str) -> Protocol:
    """The rules of the protocol ``name`` (one of :data:`PROTOCOLS`) — the one place that tells
    the protocols apart."""
    if name not in _PROTOCOLS:
        raise UsageError(f"collection.protocol must be one of {', '.join(PROTOCOLS)}, got {name!r}")
    return _PROTOCOLS[name]


@dataclass(frozen=True)
class Excitation:
    """Section ``[collection.excitation]``: how D_rand's episodes start and what controls they get.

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
                "collection.excitation.speed and .hold must be ordered ranges (speed ≥ 0, hold ≥ 1), "
                f"got {list(self.speed)}, {list(self.hold)}"
            )
        if self.mode not in EXCITATIONS:
            raise UsageError(f"collection.excitation.mode must be one of {', '.join(EXCITATIONS)}, got {self.mode!r}")
        for key in ("heading", "steer", "speed_max", "steer_max", "max_distance"):
            if getattr(self, key) < 0:
                raise UsageError(f"collection.excitation.{key} must be ≥ 0, got {getattr(self, key)}")


@dataclass(frozen=True)
class CollectionConfig:
    """Section ``[collection]`` (read by ``train``'s collection).

    Attributes:
        protocol: ``transfer`` — D_rand and the D_task laps run under random realisations of δ(t)
            (phases drawn from training seeds, never an evaluation's), and the held-out laps under
            phases no training lap saw: a model for unseen realisations, other paths and a user's
            own paths; ``paper`` — everything under the one realisation the config names (the
            paper's protocol: trained and tested under the same δ(t)), held-out laps at other seeds.
            Its rules: :class:`Protocol`.
        rounds: data-aggregation rounds after the first fit on D_rand (paper Fig. 3).
        val_laps: held-out task laps collected in every round (round 0 with nominal MPPI, later
            rounds with the current model), never trained on: early stopping, model selection and
            the gate use their H-step prediction error. 0: validation on held-out D_rand episodes.
        lap_noise: the D_task and held-out laps' controls are perturbed by Gaussian noise of
            ``lap_noise`` × MPPI's Σ, each draw held for ``excitation.hold`` periods — a part of the
            control that does not depend on δ(t), so that the controller's reaction to δ(t) is not
            learned as an effect of the control and the held-out laps expose a model that did
            (0: unperturbed closed-loop laps, the paper's D_task).
        val_branches: open-loop branches of the plant started along each held-out lap (each
            with 4 noise draws; :mod:`~experiments.learning.branching`), driven by controls that do
            not depend on the lap's δ(t): the leak-free H-step error ``training.json`` reports
            beside the closed-loop one, and what validation uses with ``training.validate =
            "branched"``. 0: none.
        accept_laps: after training, the closed-loop acceptance test on that many more laps (the
            learned controller against nominal MPPI; β halved while it tracks worse, at last 0; 0:
            no test).
        accept_observed: also test ``KIND-dob-mppi`` against ``dob-mppi`` on the same laps, and
            set the scale of β it rides on (the residual's ``observer_scale``) to 0 where it tracks
            them worse — where the learned model does not beat the observer on choice laps,
            ``KIND-dob-mppi`` is ``dob-mppi`` (not under ``under_observer``, whose test is that one);
            and ``KIND-adapt-mppi`` against ``dob-mppi`` alike (the residual's ``adapt_scale``:
            where the online head does not beat the observer it falls back to, it is ``dob-mppi``).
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
    rounds: int = 3
    val_laps: int = 1
    lap_noise: float = 1.0
    accept_laps: int = 2
    val_branches: int = 16
    rand_episodes: int = 20
    rand_duration: float = 10.0
    excitation: Excitation = field(default_factory=Excitation)
    under_observer: bool = False
    accept_observed: bool = False

    def __post_init__(self):
        protocol_of(self.protocol)
        if self.rounds < 0:
            raise UsageError(f"collection.rounds must be ≥ 0, got {self.rounds}")
        if not (self.lap_noise >= 0 and math.isfinite(self.lap_noise)):
            raise UsageError(f"collection.lap_noise must be ≥ 0, got {self.lap_noise}")
        if self.val_laps < 0 or self.accept_laps < 0 or self.val_branches < 0:
            raise UsageError("collection.val_laps, .accept_laps and .val_branches must be ≥ 0")
        if self.rand_episodes < 1:
            raise UsageError(f"collection.rand_episodes must be ≥ 1, got {self.rand_episodes}")
        if not self.rand_duration > 0:
            raise UsageError(f"collection.rand_duration must be > 0, got {self.rand_duration}")
