"""Learned-model controllers: MPPI over f_nom + a trained residual, guarded by the nominal model.

Four families, each a function of the task, the settings and a residual kind:

- ``KIND-mppi`` (:func:`learned_mppi`): the residual alone, e.g. ``icode-mppi``, ``node-mppi``;
- ``KIND-dob-mppi`` (:func:`learned_dob_mppi`): the residual plus a disturbance observer on what
  it misses, e.g. ``icode-dob-mppi``;
- ``KIND-hdob-mppi`` (:func:`learned_hdob_mppi`): the same with the harmonic observer of
  ``hdob-mppi`` (δ(t)'s sinusoids fitted online), e.g. ``icode-hdob-mppi``;
- ``KIND-adapt-mppi`` (:func:`learned_adapt_mppi`): the residual plus a linear head on its basis
  adapted online by recursive least squares (:mod:`controllers.adaptation`), e.g. ``icode-adapt-mppi``.

All are registered for every residual kind in :data:`controllers.residuals.RESIDUALS` — a kind
from a plugin package included — as a :class:`LearnedController` (family, kind), so
:func:`residual_kind` tells which trained model a controller needs.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

from controllers.adaptation import AdaptiveModel, constant_basis
from controllers.ground import control_ground
from controllers.guard import GuardedMPPI, ObservedModel
from controllers.models import HOLDS, PredictiveModel, inference_model
from controllers.observers import DisturbanceObserverMPPI, ObserverConfig
from controllers.registry import CONTROLLERS
from controllers.residuals import RESIDUALS, Residual
from controllers.task import Settings, Task
from mjx_vehicle.episode import Controller
from mjx_vehicle.errors import UsageError


@dataclass(frozen=True)
class LearnedOptions:
    """``[controller]`` keys of a learned-model controller.

    Attributes:
        model: a trained residual checkpoint (``DIR/model.pt`` from ``train``; ``run --model``).
        hold: ``plan`` (default) linearises the residual about the plan's rollout and shares it
            by the K samples (:class:`~controllers.models.PlanHeldModel`: 13 evaluations per
            period, not K; the step costs about 1.5–2× nominal MPPI's, docs/speed.md); ``step``
            evaluates it once per control period at every sample and holds it over the four RK4
            stages (the model as trained, ``training.hold = "step"``); ``stage`` at every stage.
            Their closed-loop RMSE: docs/speed.md, "Speed".
        fused: roll out the residual's fused inference module (ICODE: f and g stacked, one affine
            head) — measured slower on this CPU (docs/speed.md, "Speed"), kept for accelerators.
    """

    model: str = ""
    hold: str = "plan"
    fused: bool = False

    def __post_init__(self):
        if self.hold not in HOLDS:
            raise UsageError(f"controller.hold must be one of {', '.join(HOLDS)}, got {self.hold!r}")


BASES = ("features", "identity")


@dataclass(frozen=True)
class AdaptOptions(LearnedOptions):
    """``[controller]`` keys of ``KIND-adapt-mppi``, beside the learned-model ones.

    Attributes:
        basis: ``features`` — the residual's own (:meth:`~controllers.residuals.Residual.basis`;
            for ICODE the inputs of its last layers); ``identity`` — a constant, which makes the
            head the disturbance observer's low-pass (the ablation).
        forgetting: RLS's λ ∈ (0, 1); 0 (default) takes 1 − ``observer.alpha``, so that the identity
            basis is exactly ``KIND-dob-mppi``'s observer (on a path with no α of its own: the
            head's memory is the scenario's, never tuned per path). The channels are
            ``observer.channels``.
        ridge: the weight r > 0 of the prior Θ = 0, in observations, to which the directions of
            the basis the data stop visiting return (:class:`~controllers.adaptation.RLSHead`); the
            identity basis, whose one direction is visited at every step, takes none.
        hold: as for the learned-model controllers: ``plan`` (the default since 2026-12-22)
            expands the head's drift about the plan as the residual is (13 basis evaluations per
            period, not K); ``step`` evaluates the head's basis at every sample, and the held
            residual comes from it in the same pass (a car episode 3.4× longer). On choice
            conditions, with the car-input models, the plan-held head tracked at 0.95–1.03× the
            per-sample one and lost nothing (docs/speed-plan-hold.md); with the pose-input models
            before them ``plan`` lost a figure-8 run, which kept ``step`` the default until then.
    """

    basis: str = "features"
    forgetting: float = 0.0
    ridge: float = 0.1

    def __post_init__(self):
        super().__post_init__()
        if self.basis not in BASES:
            raise UsageError(f"controller.basis must be one of {', '.join(BASES)}, got {self.basis!r}")
        if not 0 <= self.forgetting < 1:
            raise UsageError(
                f"controller.forgetting must be in (0, 1), or 0 for 1 − observer.alpha, got {self.forgetting}"
            )
        if not self.ridge > 0:
            raise UsageError(f"controller.ridge must be > 0, got {self.ridge}")


def learned_name(kind: str) -> str:
    """The learned-model controller of a residual kind."""
    return f"{kind}-mppi"


def observed_name(kind: str) -> str:
    """The learned-model controller of a residual kind with a disturbance observer on top."""
    return f"{kind}-dob-mppi"


def harmonic_name(kind: str) -> str:
    """The learned-model controller of a residual kind with the harmonic observer on top."""
    return f"{kind}-hdob-mppi"


def adapted_name(kind: str) -> str:
    """The learned-model controller of a residual kind with a head adapted online on its basis."""
    return f"{kind}-adapt-mppi"


def trained_residual(settings: Settings, kind: str) -> Residual:
    """``settings.residual``, or the checkpoint ``settings.options.model`` (which must hold a ``kind`` residual)."""
    from controllers.checkpoint import load_checkpoint

    if settings.residual is not None:
        return settings.residual
    model = settings.options.model if settings.options is not None else ""
    if not model:
        raise UsageError(
            f"controller {learned_name(kind)} (and {observed_name(kind)}, {adapted_name(kind)}) needs a trained "
            "residual: --model DIR/model.pt (from `train`)"
        )
    residual, _ = load_checkpoint(model, settings.vehicle, kind=kind)
    return residual


def _guarded(
    task: Task, settings: Settings, kind: str, observer: ObserverConfig | None, adapt: bool = False
) -> GuardedMPPI | DisturbanceObserverMPPI:
    residual = trained_residual(settings, kind)
    if adapt and float(residual.adapt_scale) == 0.0:  # the head's acceptance against dob-mppi: what it falls back to
        return DisturbanceObserverMPPI(settings.vehicle, task.cost, task.mppi, settings.seed, settings.path_observer)
    if observer is not None and float(residual.observer_scale) != 1.0:  # the acceptance against dob-mppi
        if float(residual.observer_scale) == 0.0:  # scaled away: the observer alone, as it was tested
            return DisturbanceObserverMPPI(settings.vehicle, task.cost, task.mppi, settings.seed, observer)
        residual = copy.deepcopy(residual)
        residual.gate.mul_(residual.observer_scale)
    options = settings.options or (AdaptOptions() if adapt else LearnedOptions())  # train passes no options
    vehicle, guard = settings.vehicle, settings.guard
    scale = residual.y_scale.double().cpu().numpy() * (1.0 if residual.discrete else vehicle.dt)
    learned, nominal = inference_model(vehicle, residual, options.hold, options.fused), PredictiveModel(vehicle)
    learned.ground = control_ground(residual, task.plant)  # car inputs: the grade and bank (residual.terrain)
    if adapt:
        learned = _adapted(settings, residual, learned, options)
        nominal = ObservedModel(nominal, settings.path_observer)
    return GuardedMPPI(
        learned,
        nominal,
        task.cost,
        task.mppi,
        vehicle,
        settings.seed,
        scale,
        guard.window,
        guard.margin,
        guard.enabled,
        observer,
    )


def _adapted(settings: Settings, residual: Residual, learned: PredictiveModel, options) -> AdaptiveModel:
    if options.basis == "identity":
        basis, width = constant_basis, 1
    else:
        basis, width = (lambda x, u, t: residual.basis(x, u, *learned.context(x, t))), residual.basis_width()
    forgetting = options.forgetting or 1.0 - settings.observer.alpha
    if not 0 < forgetting < 1:
        raise UsageError(
            f"controller {adapted_name(residual.kind)} needs a forgetting factor in (0, 1): set "
            f"controller.forgetting, or observer.alpha < 1 (got {settings.observer.alpha})"
        )
    ridge = 0.0 if options.basis == "identity" else options.ridge
    one_pass = options.basis == "features" and options.hold == "step" and not residual.discrete
    return AdaptiveModel(learned, basis, width, settings.observer, forgetting, ridge, one_pass)


def learned_mppi(task: Task, settings: Settings, kind: str) -> GuardedMPPI:
    """``KIND-mppi``: MPPI over f_nom + a trained residual of ``kind``, guarded by the nominal model
    (it falls back to nominal MPPI while the residual predicts worse)."""
    return _guarded(task, settings, kind, observer=None)


def learned_dob_mppi(task: Task, settings: Settings, kind: str) -> GuardedMPPI | DisturbanceObserverMPPI:
    """``KIND-dob-mppi``: :func:`learned_mppi` plus a disturbance observer (``[observer]``) that
    estimates what the residual leaves over; the guard falls back to ``dob-mppi``. β is scaled by
    the residual's ``observer_scale`` (``collection.accept_observed``'s test against ``dob-mppi`` on
    the acceptance laps); at 0 this is ``dob-mppi`` itself."""
    return _guarded(task, settings, kind, observer=settings.path_observer)


def learned_hdob_mppi(task: Task, settings: Settings, kind: str) -> GuardedMPPI | DisturbanceObserverMPPI:
    """``KIND-hdob-mppi``: :func:`learned_dob_mppi` with ``hdob-mppi``'s harmonic observer (δ(t)'s
    sinusoids at ``observer.harmonics`` fitted online and predicted along the horizon) on what the
    residual leaves over; the guard falls back to ``hdob-mppi``. β is scaled by the residual's
    ``observer_scale`` as for ``KIND-dob-mppi`` — a scale the acceptance chose against the
    low-pass ``dob-mppi``, not against ``hdob-mppi`` (docs/learning.md, "`both`")."""
    return _guarded(task, settings, kind, observer=dataclasses.replace(settings.path_observer, harmonic=True))


def learned_adapt_mppi(task: Task, settings: Settings, kind: str) -> GuardedMPPI | DisturbanceObserverMPPI:
    """``KIND-adapt-mppi``: :func:`learned_mppi` plus a linear head on the residual's basis, fitted
    online by RLS with forgetting on what the residual misses (``controller.basis``,
    ``controller.forgetting``; channels ``observer.channels``); the guard falls back to ``dob-mppi``.
    Where the residual's ``adapt_scale`` is 0 (``collection.accept_observed``'s test of the head
    against ``dob-mppi`` on the acceptance laps) this is ``dob-mppi`` itself."""
    return _guarded(task, settings, kind, observer=None, adapt=True)


@dataclass(frozen=True)
class LearnedController:
    """The registered factory of one learned-model controller: ``family(task, settings, kind)``."""

    family: Callable[[Task, Settings, str], Controller]
    kind: str

    def __call__(self, task: Task, settings: Settings) -> Controller:
        return self.family(task, settings, self.kind)


def register_learned(kind: str) -> None:
    """Register ``KIND-mppi``, ``KIND-dob-mppi``, ``KIND-hdob-mppi`` and ``KIND-adapt-mppi`` for the
    residual kind ``kind``."""
    about = f"a residual of kind {kind} ({RESIDUALS.doc(kind)})"
    CONTROLLERS.add(
        learned_name(kind),
        LearnedController(learned_mppi, kind),
        f"MPPI on f_nom + {about}; guarded, needs --model",
        options=LearnedOptions,
    )
    CONTROLLERS.add(
        observed_name(kind),
        LearnedController(learned_dob_mppi, kind),
        f"{learned_name(kind)} plus a disturbance observer on what the residual misses; guarded, needs --model",
        options=LearnedOptions,
    )
    CONTROLLERS.add(
        harmonic_name(kind),
        LearnedController(learned_hdob_mppi, kind),
        f"{observed_name(kind)} with hdob-mppi's harmonic observer (δ(t)'s sinusoids fitted online); guarded, "
        "needs --model",
        options=LearnedOptions,
    )
    CONTROLLERS.add(
        adapted_name(kind),
        LearnedController(learned_adapt_mppi, kind),
        f"{learned_name(kind)} plus a linear head on its basis adapted online by RLS; guarded, needs --model",
        options=AdaptOptions,
    )


def residual_kind(controller: str) -> str | None:
    """The residual kind whose trained model ``controller`` needs, or None for a controller that
    needs none (an unknown name raises UsageError)."""
    factory = CONTROLLERS.get(controller)
    return factory.kind if isinstance(factory, LearnedController) else None


for _kind in RESIDUALS:
    register_learned(_kind)
