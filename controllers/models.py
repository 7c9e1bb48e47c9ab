"""PredictiveModel: the discrete model that MPPI rolls out, f_nom (+ f_res) (+ δ(t)) under RK4.

The same object is what a residual is trained through, so the controller predicts exactly what
was trained (paper Eq. 11 integrated as in Eq. 12).
"""

from __future__ import annotations

from collections.abc import Iterator

import torch

from controllers.residuals import Residual
from controllers.residuals.base import body_to_world
from mjx_vehicle.bicycle import bicycle_derivative, clamp_steer, erred_bicycle_derivative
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

    def residual_term(self, x: torch.Tensor, u: torch.Tensor, t) -> torch.Tensor:
        """The residual's contribution ``[B, 5]`` in the world frame, scaled by its gate β."""
        return self.oriented(x, self.network(x, u, t) if self._timed else self.network(x, u))

    def oriented(self, x: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        """The residual's raw output ``r [B, 5]`` in the world frame (rotated by θ for a body-frame
        residual) and scaled by its gate β."""
        if self._body:
            r = body_to_world(x, r)
        return r * self.residual.gate

    def held_step(self, x: torch.Tensor, u: torch.Tensor, t: float, held: torch.Tensor) -> torch.Tensor:
        """One period of RK4 of f_nom plus ``held [B, 5]`` (or ``[5]``), constant over the stages."""

        def derivative(s, a, _t):
            return bicycle_derivative(s, a, self._wheelbase) + held

        return clamp_steer(rk4_step(derivative, x, u, t, self.vehicle.dt), self.vehicle.delta_max)

    def _nominal(self, x, u, t):
        return bicycle_derivative(x, u, self._wheelbase)

    def _with_residual(self, x, u, t):
        return bicycle_derivative(x, u, self._wheelbase) + self.residual_term(x, u, t)

    def derivative(self, x: torch.Tensor, u: torch.Tensor, t: float) -> torch.Tensor:
        """ẋ ``[B, 5]`` for ``x [B, 5]``, ``u [B, 2]`` at time t (s; a float, or ``[B]`` per sample)."""
        return self._derivative(x, u, t)

    def step(self, x: torch.Tensor, u: torch.Tensor, t: float) -> torch.Tensor:
        """One control period: ``x [B, 5]``, ``u [B, 2]`` (already within bounds) → ``[B, 5]``."""
        return clamp_steer(rk4_step(self.derivative, x, u, t, self.vehicle.dt), self.vehicle.delta_max)

    def rollout(self, x: torch.Tensor, v: torch.Tensor, t: float) -> Iterator[torch.Tensor]:
        """The states ``[B, 5]`` after each of the controls ``v [H, B, 2]`` from ``x [B, 5]`` at time t,
        one control period apart (what MPPI scores; a model that simulates more than the state, such
        as a physics rollout, overrides it)."""
        for k in range(len(v)):
            x = self.step(x, v[k], t + k * self.vehicle.dt)
            yield x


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
        nominal = rk4_step(self._nominal, x, u, t, self.vehicle.dt)
        return clamp_steer(nominal + self.residual_term(x, u, t), self.vehicle.delta_max)


class HeldResidualModel(PredictiveModel):
    """RK4 of f_nom with the residual evaluated once per control period, at (x_t, u_t), and held
    over the four stages (``controller.hold = "step"``): a quarter of the network evaluations, at
    the cost of the residual's change within one period (a test bounds it)."""

    def step(self, x: torch.Tensor, u: torch.Tensor, t: float) -> torch.Tensor:
        return self.held_step(x, u, t, self.residual_term(x, u, t))


class PlanHeldModel(HeldResidualModel):
    """``controller.hold = "plan"``: the residual evaluated along the plan, not at every sample.

    The rollout first follows the plan — the samples' mean control ū_k, from the shared start
    state — and at each of its states x̄_k evaluates the residual at ū_k and at ū_k plus a unit of
    each control (three evaluations, not K); every sample k then gets
    ``r(x̄_k, ū_k) + Σ_j (r(x̄_k, ū_k + e_j) − r(x̄_k, ū_k)) (u_kj − ū_kj)``, held over the period.
    For an input-affine residual (ICODE: f(x) + Σ g_j(x) u_j) that is exact in u and holds only the
    state at the plan's; for others it is a secant in u as well. ``step`` (one transition, as the
    guard and the observers use) stays the per-sample held step. H × 3 network evaluations per
    rollout instead of H × K: the step costs about what nominal MPPI's does."""

    def rollout(self, x: torch.Tensor, v: torch.Tensor, t: float) -> Iterator[torch.Tensor]:
        plan_x = x[:1]
        unit = torch.eye(2, dtype=v.dtype, device=v.device)
        for k in range(len(v)):
            tk = t + k * self.vehicle.dt
            plan_u = v[k].mean(0, keepdim=True)
            at = self.residual_term(plan_x.expand(3, -1), torch.cat([plan_u, plan_u + unit]), tk)
            slope = at[1:] - at[:1]  # [2, 5]: the residual's change per unit of each control
            held = at[:1] + (v[k] - plan_u) @ slope
            x = self.held_step(x, v[k], tk, held)
            plan_x = self.held_step(plan_x, plan_u, tk, at[:1])
            yield x


class DriftModel(PredictiveModel):
    """The nominal model plus a drift ``drift_at(t) [5]`` added to ẋ, constant within each control
    period that begins at t (the disturbance observer's estimate: held, or extrapolated over the
    horizon)."""

    def __init__(self, vehicle: VehicleParams, drift_at):
        super().__init__(vehicle)
        self.drift_at = drift_at

    def step(self, x: torch.Tensor, u: torch.Tensor, t: float) -> torch.Tensor:
        return self.held_step(x, u, t, self.drift_at(t))


HOLDS = ("stage", "step", "plan")


def learned_model(vehicle: VehicleParams, residual: Residual) -> PredictiveModel:
    """The predictive model a residual of this kind belongs in (discrete kinds correct the next state)."""
    return (DiscreteResidualModel if residual.discrete else PredictiveModel)(vehicle, residual)


def inference_model(
    vehicle: VehicleParams, residual: Residual, hold: str = "stage", fused: bool = False
) -> PredictiveModel:
    """:func:`learned_model` for rollouts: with ``hold = "step"`` one residual evaluation per control
    period instead of four; with ``hold = "plan"`` three per period along the plan, shared by the
    samples (:class:`PlanHeldModel`); with ``fused`` the residual's fused inference module (a snapshot of its
    weights; on this CPU it is slower, see docs/speed.md, "Speed")."""
    network = residual.inference() if fused else residual
    if residual.discrete:
        return DiscreteResidualModel(vehicle, residual, network)
    return {"step": HeldResidualModel, "plan": PlanHeldModel}.get(hold, PredictiveModel)(vehicle, residual, network)
