"""PredictiveModel: the discrete model that MPPI rolls out, f_nom (+ f_res) (+ δ(t)) under RK4.

The same object is what a residual is trained through, so the controller predicts exactly what
was trained (paper Eq. 11 integrated as in Eq. 12).
"""

from __future__ import annotations

from collections.abc import Iterator

import torch

from controllers.residuals import Residual
from controllers.residuals.inputs import body_to_world
from mjx_vehicle.bicycle import (
    bicycle_columns,
    bicycle_derivative,
    bicycle_rk4,
    bicycle_trajectory,
    clamp_steer,
    erred_bicycle_derivative,
)
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.integrators import rk4_step


class PredictiveModel(torch.nn.Module):
    """``x_{t+1} = clamp_δ(RK4(f_nom + f_res, x_t, u_t, dt))``.

    Args:
        vehicle: wheelbase, δ_max and dt of the nominal model.
        residual: optional continuous-time residual, ``forward(x [B, 5], u [B, 2]) -> ẋ_res [B, 5]``
            (and a time argument when its kind ``uses_time``).
        network: what computes the residual, when not the residual itself (its fast
            :meth:`~controllers.residuals.Residual.inference` module, for rollouts).

    Attribute ``ground``: where a residual with ``car`` inputs reads the grade and bank under the
    states it is evaluated at (:mod:`controllers.ground`; set by whoever drives the model).
    """

    def __init__(
        self, vehicle: VehicleParams, residual: Residual | None = None, network: torch.nn.Module | None = None
    ):
        super().__init__()
        self.vehicle = vehicle
        self.residual = residual
        self.network = network if network is not None else residual
        self._wheelbase = vehicle.wheelbase
        # Resolved once so that the rollout loop has no branches.
        self._derivative = self._nominal if residual is None else self._with_residual
        self._timed = residual is not None and residual.uses_time
        self._body = residual is not None and residual.body
        self._grounded = residual is not None and residual.grounded
        self.ground = None

    def context(self, x: torch.Tensor, t) -> tuple:
        """What the residual takes beyond ``(x, u)`` at the states ``x [B, 5]`` and time t: ``(t,)``
        for a kind that ``uses_time``, ``(ground [B, 2],)`` for ``car`` inputs, else ``()``."""
        if self._timed:
            return (t,)
        if self._grounded:
            if self.ground is None:
                raise RuntimeError("a residual with car inputs needs its model's ground source (controllers.ground)")
            return (self.ground(x),)
        return ()

    def locate(self, starts: torch.Tensor, step: int = 0) -> None:
        """Point a logged ground (:class:`~controllers.ground.LoggedGround`) at the data rows being
        stepped: windows ``starts`` at their ``step``-th step; nothing for any other model."""
        at = getattr(self.ground, "at", None)
        if at is not None:
            at(starts, step)

    def residual_term(self, x: torch.Tensor, u: torch.Tensor, t) -> torch.Tensor:
        """The residual's contribution ``[B, 5]`` in the world frame, scaled by its gate β."""
        return self.oriented(x, self.network(x, u, *self.context(x, t)))

    def oriented(self, x: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        """The residual's raw output ``r [B, 5]`` in the world frame (rotated by θ for a body-frame
        residual) and scaled by its gate β."""
        if self._body:
            r = body_to_world(x, r)
        return r * self.residual.gate

    def held_step(self, x: torch.Tensor, u: torch.Tensor, t: float, held: torch.Tensor) -> torch.Tensor:
        """One period of RK4 of f_nom plus ``held [B, 5]`` (or ``[5]``), constant over the stages."""

        return bicycle_rk4(x, u, self._wheelbase, self.vehicle.dt, held, self.vehicle.delta_max)

    def _nominal(self, x, u, t):
        return bicycle_derivative(x, u, self._wheelbase)

    def _with_residual(self, x, u, t):
        return bicycle_derivative(x, u, self._wheelbase) + self.residual_term(x, u, t)

    def derivative(self, x: torch.Tensor, u: torch.Tensor, t: float) -> torch.Tensor:
        """ẋ ``[B, 5]`` for ``x [B, 5]``, ``u [B, 2]`` at time t (s; a float, or ``[B]`` per sample)."""
        return self._derivative(x, u, t)

    def step(self, x: torch.Tensor, u: torch.Tensor, t: float) -> torch.Tensor:
        """One control period: ``x [B, 5]``, ``u [B, 2]`` (already within bounds) → ``[B, 5]``."""
        if self._bare():  # the bare bicycle: its RK4 written out
            return bicycle_rk4(x, u, self._wheelbase, self.vehicle.dt, None, self.vehicle.delta_max)
        return clamp_steer(rk4_step(self.derivative, x, u, t, self.vehicle.dt), self.vehicle.delta_max)

    def rollout(self, x: torch.Tensor, v: torch.Tensor, t: float) -> Iterator[torch.Tensor]:
        """The states ``[B, 5]`` after each of the controls ``v [H, B, 2]`` from ``x [B, 5]`` at time t,
        one control period apart (what MPPI scores; a model that simulates more than the state, such
        as a physics rollout, overrides it)."""
        for k in range(len(v)):
            x = self.step(x, v[k], t + k * self.vehicle.dt)
            yield x

    def trajectory(self, x: torch.Tensor, v: torch.Tensor, t: float) -> torch.Tensor:
        """:meth:`rollout`'s states as one tensor ``[H, B, 5]`` (what MPPI scores); the bare bicycle's
        all at once (:func:`~mjx_vehicle.bicycle.bicycle_trajectory`)."""
        cls = type(self)
        if cls.step is PredictiveModel.step and cls.rollout is PredictiveModel.rollout and self._bare():
            return bicycle_trajectory(x, v, self._wheelbase, self.vehicle.dt, None, self.vehicle.delta_max)
        return torch.stack(list(self.rollout(x, v, t)))

    def _bare(self) -> bool:
        return self._derivative.__func__ is PredictiveModel._nominal


class OracleModel(PredictiveModel):
    """The nominal model plus the true δ(t) and the kinematic plant's own errors (its steering
    gain and drag): on the kinematic plant it is the plant itself.

    Args:
        vehicle: as for :class:`PredictiveModel`.
        disturbance: the δ(t) the plant applies.
        steer_gain, drag: the plant's (``plant.steer_gain``, ``plant.drag``; 1 and 0: the bicycle's).
    """

    def __init__(self, vehicle: VehicleParams, disturbance: Disturbance, steer_gain: float = 1.0, drag: float = 0.0):
        super().__init__(vehicle)
        self.disturbance = disturbance
        self.steer_gain, self.drag = steer_gain, drag
        self._derivative = self._oracle

    def _oracle(self, x, u, t):
        drift = torch.as_tensor(self.disturbance.drift(t), dtype=x.dtype, device=x.device)
        return erred_bicycle_derivative(x, u, self._wheelbase, drift, self.steer_gain, self.drag)


class DiscreteResidualModel(PredictiveModel):
    """``x_{t+1} = clamp_δ(RK4(f_nom) + Δ_θ(x_t, u_t))``: a discrete-time residual on the next state
    (the ``mlp`` baseline, as in Nagabandi et al. 2018)."""

    def step(self, x: torch.Tensor, u: torch.Tensor, t: float) -> torch.Tensor:
        nominal = bicycle_rk4(x, u, self._wheelbase, self.vehicle.dt)
        return clamp_steer(nominal + self.residual_term(x, u, t), self.vehicle.delta_max)


class HeldResidualModel(PredictiveModel):
    """RK4 of f_nom with the residual evaluated once per control period, at (x_t, u_t), and held
    over the four stages (``controller.hold = "step"``): a quarter of the network evaluations, at
    the cost of the residual's change within one period (a test bounds it)."""

    def step(self, x: torch.Tensor, u: torch.Tensor, t: float) -> torch.Tensor:
        return self.held_step(x, u, t, self.residual_term(x, u, t))


class PlanHeldModel(HeldResidualModel):
    """``controller.hold = "plan"``: the residual linearised about the plan, not evaluated at every sample.

    The plan is the samples' mean control ū_k. Its states x̄_k are predicted first, all at once, by
    the bicycle with the residual at the start, r(x_0, ū_0), held over the horizon as a drift (and
    the observer's estimate, with one: :func:`~mjx_vehicle.bicycle.bicycle_trajectory`). At every
    x̄_k the residual is then evaluated at (x̄_k, ū_k), at ū_k plus a unit of each control and at
    x̄_k ± :attr:`PROBE` along each state component — H × 13 evaluations in one batch, not H × K —
    and every sample gets the first-order expansion ``r(x̄_k, ū_k) + ∂r/∂u (u − ū_k) + ∂r/∂x
    (x − x̄_k)``, held over the period, in two whole-horizon passes of the bicycle (:meth:`trajectory`:
    x at the plan's states, then at the states the first pass reached). For an
    input-affine residual (ICODE: f(x) + Σ g_j(x) u_j) the u part is exact; the x part is a central
    secant over :attr:`PROBE`, about the spread of MPPI's samples over a horizon; what is left out
    is the cross term (x − x̄)(u − ū) of g and the residual's curvature between the predicted x̄_k
    and the states the samples reach. For other kinds the u part is a secant as well. ``step`` (one
    transition, as the guard and the observers use) stays the per-sample held step. Before
    2026-12-21 x̄_k was the plan row's own state, which cost the H network calls one after another
    that made the step 3× nominal MPPI's (docs/speed.md)."""

    PROBE = (0.25, 0.25, 0.05, 0.25, 0.05)
    """The secant's half-widths along x (m), y (m), θ (rad), v (m/s), δ (rad)."""

    def _probes(self, dtype, device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The 13 probes' offsets from the plan in x ``[13, 5]`` and u ``[13, 2]``, and the matrix
        ``[7, 13]`` that turns the residual at them into ∂r/∂u (rows 0–1) and ∂r/∂x (rows 2–6);
        built once per dtype and device, not at every control step."""
        cache = self.__dict__.setdefault("_probe_cache", {})
        if (dtype, device) not in cache:
            cache[(dtype, device)] = self._build_probes(dtype, device)
        return cache[(dtype, device)]

    def _build_probes(self, dtype, device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        h = torch.tensor(self.PROBE, dtype=dtype, device=device)
        zeros = torch.zeros(3, 5, dtype=dtype, device=device)
        dx = torch.cat([zeros, torch.diag(h), -torch.diag(h)])
        du = torch.cat([torch.zeros(1, 2), torch.eye(2), torch.zeros(10, 2)]).to(dtype=dtype, device=device)
        slopes = torch.zeros(7, 13, dtype=dtype, device=device)
        slopes[0:2, 0] = -1.0
        slopes[0, 1] = slopes[1, 2] = 1.0
        for i in range(5):
            slopes[2 + i, 3 + i], slopes[2 + i, 8 + i] = 0.5 / h[i], -0.5 / h[i]
        return dx, du, slopes

    def rollout(self, x: torch.Tensor, v: torch.Tensor, t: float, drift_at=None, after=None) -> Iterator[torch.Tensor]:
        """As :meth:`PredictiveModel.rollout` (:meth:`trajectory`'s states, one step at a time)."""
        yield from self.trajectory(x, v, t, drift_at, after)

    def trajectory(self, x: torch.Tensor, v: torch.Tensor, t: float, drift_at=None, after=None) -> torch.Tensor:
        """The samples' states ``[H, n, 5]`` under ``v [H, n, 2]`` from ``x [1|n, 5]``, in two passes of
        :func:`~mjx_vehicle.bicycle.bicycle_trajectory`: the residual's expansion taken at the plan's
        states x̄_k with each sample's own controls (exact in u for ICODE), then at the states that
        pass reached, ``x¹``: ``r(x̄_k, ū_k) + ∂r/∂u (u − ū_k) + ∂r/∂x (x¹_k − x̄_k)`` held over each
        period. ``drift_at(t) [5]``, when given, is added to the drift of each period as
        :class:`~controllers.guard.ObservedModel` adds its observer's estimate; ``after(x, u, t)
        [B, 5]``, when given, is expanded about the plan as the residual is and added too (the online
        head of :class:`~controllers.adaptation.AdaptiveModel`)."""
        n, horizon, dt = v.shape[1], len(v), self.vehicle.dt
        terms = self.residual_term
        if after is not None:
            terms = lambda a, b, c: torch.cat([self.residual_term(a, b, c), after(a, b, c)], -1)  # noqa: E731
        drifts = None if drift_at is None else drifts_along(drift_at, t, dt, horizon).to(x.dtype)
        plan_u = v.mean(1)  # the plan's control: the samples' mean
        per_u, per_x, const, points = self._expansions(terms, x[:1], plan_u, t, drifts)
        per_u, per_x = per_u.transpose(1, 2), per_x.transpose(1, 2)  # [H, C, 2], [H, C, 5]: component first
        held_u = torch.baddbmm(const[:, :, None], per_u, v.transpose(1, 2))  # [H, C, n]: all but the x part
        x = x.expand(n, -1)
        start = x.T[:, None]  # [5, 1, n]
        reached = points.T[:, :, None].expand(-1, -1, n)  # [5, H, n]: the state at each step's start
        for _ in range(2):
            held = torch.baddbmm(held_u, per_x, reached.transpose(0, 1)).transpose(0, 1)  # [C, H, n]
            post = _after_each_step(held, drifts)
            columns = bicycle_columns(x, v, self._wheelbase, dt, held[:5], self.vehicle.delta_max, post)
            reached = torch.cat([start, columns[:, :-1]], 1)
        return columns.movedim(0, -1)

    def _expansions(self, terms, x0: torch.Tensor, plan_u: torch.Tensor, t: float, drifts) -> tuple:
        """The plan's first-order expansions of ``terms`` at each step: ``(∂/∂u [H, 2, C], ∂/∂x
        [H, 5, C], r(x̄_k, ū_k) − ū_k ∂/∂u − x̄_k ∂/∂x [H, C], x̄ [H, 5])``, about the states ``x̄_k`` the
        bicycle predicts from ``x0 [1, 5]`` under ``plan_u [H, 2]`` with ``r(x0, ū_0)`` held (and
        ``drifts [H, 5]``, the observer's, added)."""
        horizon, dt = len(plan_u), self.vehicle.dt
        start = terms(x0, plan_u[:1], t).T[:, None]  # [C, 1, 1]: held over the horizon
        post = _after_each_step(start, drifts)
        states = bicycle_columns(x0, plan_u[:, None], self._wheelbase, dt, start[:5], self.vehicle.delta_max, post)
        points = torch.cat([x0, states[:, :-1, 0].T])  # x̄_k: the state at the start of each step
        dx, du, slopes = self._probes(x0.dtype, x0.device)
        probe_t = (t + dt * torch.arange(horizon, dtype=x0.dtype)).repeat_interleave(13) if self._timed else t
        r = terms((points[:, None] + dx).reshape(-1, 5), (plan_u[:, None] + du).reshape(-1, 2), probe_t)
        r = r.view(horizon, 13, -1)
        jacobian = slopes @ r  # [H, 7, C]: ∂r/∂u, then ∂r/∂x
        per_u, per_x = jacobian[:, :2], jacobian[:, 2:]
        const = r[:, 0] - (torch.bmm(plan_u[:, None], per_u) + torch.bmm(points[:, None], per_x))[:, 0]
        return per_u, per_x, const, points


def _after_each_step(held: torch.Tensor, drifts: torch.Tensor | None) -> torch.Tensor | None:
    """What is added after each step, ``[5, H|1, n|1]`` or None: the online head's drift (the rows
    of ``held [C, …]`` beyond the residual's five), then the observer's ``drifts [H, 5]``."""
    post = held[5:] if len(held) > 5 else None
    if drifts is None:
        return post
    extra = drifts.T[:, :, None]
    return extra if post is None else post + extra


class DriftModel(PredictiveModel):
    """The nominal model plus a drift ``drift_at(t) [5]`` added to ẋ, constant within each control
    period that begins at t (the disturbance observer's estimate: held, or extrapolated over the
    horizon)."""

    def __init__(self, vehicle: VehicleParams, drift_at):
        super().__init__(vehicle)
        self.drift_at = drift_at

    def step(self, x: torch.Tensor, u: torch.Tensor, t: float) -> torch.Tensor:
        return self.held_step(x, u, t, self.drift_at(t))

    def trajectory(self, x: torch.Tensor, v: torch.Tensor, t: float) -> torch.Tensor:
        """All H steps at once, the drift of each period taken at its start (as :meth:`step`)."""
        drift = drifts_along(self.drift_at, t, self.vehicle.dt, len(v))[:, None].to(x.dtype)
        return bicycle_trajectory(x, v, self._wheelbase, self.vehicle.dt, drift, self.vehicle.delta_max)


class CoupledDriftModel(DriftModel):
    """The coupled observer's model (``kdob-mppi``): ``x' = clamp_δ(F + dt·h(t) + κ ⊙ (F − x))`` with
    ``F = F(x, u)`` the bicycle's RK4 step, ``h(t)`` the fitted sinusoids and κ ``gain()`` the
    gains on the bicycle's own change (:class:`~controllers.observers.CoupledFit`) — the regression
    the observer fits, predicted at each sample's state and control."""

    def __init__(self, vehicle: VehicleParams, drift_at, gain):
        super().__init__(vehicle, drift_at)
        self.gain = gain

    def step(self, x: torch.Tensor, u: torch.Tensor, t: float) -> torch.Tensor:
        return self._coupled(x, u, torch.as_tensor(self.drift_at(t)).to(x), self.gain().to(x))

    def _coupled(self, x, u, drift, gain):
        bare = bicycle_rk4(x, u, self._wheelbase, self.vehicle.dt, None, self.vehicle.delta_max)
        return clamp_steer(bare + self.vehicle.dt * drift + gain * (bare - x), self.vehicle.delta_max)

    def trajectory(self, x: torch.Tensor, v: torch.Tensor, t: float) -> torch.Tensor:
        drifts, gain = drifts_along(self.drift_at, t, self.vehicle.dt, len(v)).to(x), self.gain().to(x)
        out = []
        for k in range(len(v)):
            x = self._coupled(x, v[k], drifts[k], gain)
            out.append(x)
        return torch.stack(out)

    def rollout(self, x: torch.Tensor, v: torch.Tensor, t: float) -> Iterator[torch.Tensor]:
        yield from self.trajectory(x, v, t)


def drifts_along(drift_at, t: float, dt: float, horizon: int) -> torch.Tensor:
    """``drift_at`` at the start of each of ``horizon`` periods from t: ``[H, 5]``."""
    return torch.stack([torch.as_tensor(drift_at(t + k * dt)) for k in range(horizon)])


HOLDS = ("stage", "step", "plan")


def learned_model(vehicle: VehicleParams, residual: Residual, hold: str = "stage") -> PredictiveModel:
    """The predictive model a residual of this kind is trained and judged in (discrete kinds correct
    the next state): the residual at every RK4 stage (``hold = "stage"``, the paper's Eq. 12), or
    evaluated at (x_t, u_t) and held over the stages (``"step"``, and ``"plan"``, which along one
    trajectory is the same step: ``training.hold``)."""
    if residual.discrete:
        return DiscreteResidualModel(vehicle, residual)
    return (PredictiveModel if hold == "stage" else HeldResidualModel)(vehicle, residual)


def inference_model(
    vehicle: VehicleParams, residual: Residual, hold: str = "stage", fused: bool = False
) -> PredictiveModel:
    """:func:`learned_model` for rollouts: with ``hold = "step"`` one residual evaluation per control
    period instead of four; with ``hold = "plan"`` 13 per period about the plan, linear in the
    samples (:class:`PlanHeldModel`); with ``fused`` the residual's fused inference module (a snapshot of its
    weights; on this CPU it is slower, see docs/speed.md, "Speed")."""
    network = residual.inference() if fused else residual
    if residual.discrete:
        return DiscreteResidualModel(vehicle, residual, network)
    return {"step": HeldResidualModel, "plan": PlanHeldModel}.get(hold, PredictiveModel)(vehicle, residual, network)
