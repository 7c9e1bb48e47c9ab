"""Online adaptation (``KIND-adapt-mppi``): the identity basis is the observer, ICODE's basis spans
its own output, RLS recovers a drift its basis spans, and the controller adapts on a plant whose
steering the model gets wrong."""

import dataclasses

import numpy as np
import pytest
import torch

from controllers.adaptation import AdaptiveModel, RLSHead, constant_basis
from controllers.families.learned import AdaptOptions, learned_adapt_mppi, learned_dob_mppi
from controllers.guard import ObservedModel
from controllers.models import PredictiveModel
from controllers.mppi import MPPIConfig
from controllers.observers import ObserverConfig
from controllers.residuals import make_residual
from controllers.residuals.icode import ICODEOptions
from controllers.task import Settings, Task
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.errors import UsageError

P = VehicleParams()
D = torch.float64


def states(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 5, generator=g, dtype=D) * torch.tensor([3.0, 3.0, 1.0, 1.0, 0.2], dtype=D)
    x[:, 3] += 4.0
    return x, torch.randn(n, 2, generator=g, dtype=D) * torch.tensor([1.0, 0.5], dtype=D)


def test_the_identity_basis_is_the_observer_step_for_step():
    """RLS on a constant with forgetting λ = 1 − α is the observer's low-pass: the same estimate,
    the same predictions, on the same channels (speed and steering stay 0)."""
    observer = ObserverConfig(alpha=0.3)
    adaptive = AdaptiveModel(PredictiveModel(P).double(), constant_basis, 1, observer)
    observed = ObservedModel(PredictiveModel(P).double(), observer)
    x, u = states(60, 0)
    for k in range(1, 60):
        for model in (adaptive, observed):
            model.observe(x[k], x[k - 1], u[k - 1], (k - 1) * P.dt)
        torch.testing.assert_close(adaptive.estimate(), observed.estimate(), rtol=0, atol=1e-12)
    assert float(adaptive.estimate().abs()[:3].min()) > 0 and float(adaptive.estimate().abs()[3:].max()) == 0
    torch.testing.assert_close(adaptive.step(x, u, 1.0), observed.step(x, u, 1.0), rtol=0, atol=1e-12)
    adaptive.reset_estimate()
    assert float(adaptive.estimate().abs().max()) == 0


@pytest.mark.parametrize(
    ("kind", "shared"), [("icode", False), ("icode", True), ("icode-time", False), ("node", False), ("mlp", False)]
)
def test_a_residual_is_exactly_linear_in_its_basis(kind, shared):
    """ICODE's basis is the input of its last layers: least squares on it reproduces the residual
    to rounding (so a head on it is ICODE's last layer); other kinds' basis holds their output."""
    options = ICODEOptions(hidden=(16, 16), shared=shared) if kind.startswith("icode") else None
    torch.manual_seed(0)
    r = make_residual(kind, options).double()
    with torch.no_grad():
        for p in r.parameters():
            p.normal_(0.0, 0.5)  # every layer non-zero, the output layers included
    x, u = states(400, 1)
    args = (1.5,) if r.uses_time else ()
    with torch.no_grad():
        phi, out = r.basis(x, u, *args), r(x, u, *args)
    assert phi.shape == (400, r.basis_width())
    coef = torch.linalg.lstsq(phi, out).solution
    assert float((phi @ coef - out).abs().max()) < 1e-9 * float(out.abs().max().detach())
    if kind.startswith("icode"):
        assert r.basis_width() == 3 * 16 + 3


def test_rls_recovers_a_drift_its_basis_spans():
    """A drift Θ*ᵀφ̂ that changes with the state and the control, in the span of the basis: RLS
    predicts it at states it has not seen; channels outside ``channels`` stay 0."""
    torch.manual_seed(2)
    basis = lambda x, u, t=0.0: torch.cat((torch.tanh(x[:, 2:5]), u, torch.ones_like(u[:, :1])), -1)  # noqa: E731
    truth = torch.randn(6, 5, dtype=D)
    head = RLSHead(6, ("x", "y", "yaw"), forgetting=0.95, ridge=1e-6)  # a memory of ≈ 20 steps for 6 features
    x, u = states(600, 3)
    for k in range(600):
        phi = basis(x[k : k + 1], u[k : k + 1])[0]
        head.update(phi, RLSHead.unit(phi) @ truth)
    x_new, u_new = states(50, 4)
    phi = basis(x_new, u_new)
    expected = RLSHead.unit(phi) @ truth
    np.testing.assert_allclose(head(phi)[:, :3].numpy(), expected[:, :3].numpy(), atol=1e-3)  # the ridge's bias
    assert float(head(phi)[:, 3:].abs().max()) == 0


def test_forgetting_returns_the_unvisited_directions_to_the_prior():
    """The same φ every step with heavy forgetting: the visited direction is fitted, the others'
    information settles at the ridge prior (it neither vanishes nor blows up) and their Θ stays 0."""
    head = RLSHead(20, ("x",), forgetting=0.5, ridge=0.1)
    phi = torch.zeros(20, dtype=D)
    phi[0] = 1.0
    for _ in range(200):
        head.update(phi, torch.ones(5, dtype=D))
    info = head.information.diagonal()
    torch.testing.assert_close(info[1:], torch.full((19,), 0.1, dtype=D))
    assert abs(float(head.theta[0, 0]) - 1.0 / (1.0 + 0.1 * 0.5)) < 1e-9  # the prior's shrinkage
    assert float(head.theta[1:].abs().max()) == 0 and float(head.theta[:, 1:].abs().max()) == 0


TASK = Task(mppi=MPPIConfig(num_samples=128, horizon=12))


def settings(**kwargs) -> Settings:
    return Settings(P, **kwargs)


def zero_icode():
    torch.manual_seed(0)
    r = make_residual("icode", ICODEOptions(hidden=(16, 16)))
    r.reset_parameters()  # zero output layers: the bicycle, with a basis of random hidden features
    return r.float()


def test_the_identity_ablation_acts_as_the_learned_observer():
    """``icode-adapt-mppi`` with ``basis = "identity"`` takes the controls of ``icode-dob-mppi``."""
    from mjx_vehicle.paths import PATHS
    from mjx_vehicle.plants.kinematic import KinematicPlant

    path = PATHS.get("ellipse")()
    own = settings(residual=zero_icode())
    identity = dataclasses.replace(own, options=AdaptOptions(basis="identity"))
    runs = []
    for controller in (learned_adapt_mppi(TASK, identity, "icode"), learned_dob_mppi(TASK, own, "icode")):
        plant = KinematicPlant(P, Disturbance())
        state = plant.reset(0, path.initial_state(P.wheelbase))
        controller.reset()
        controls, drifts = [], []
        for _ in range(25):
            u = controller.act(state, plant.time, path)
            controls.append(u)
            drifts.append(controller.last_info.extras["drift_estimate"])
            state = plant.step(u)
        runs.append((np.array(controls), np.array(drifts)))
    np.testing.assert_allclose(runs[0][0], runs[1][0], atol=1e-4)
    np.testing.assert_allclose(runs[0][1], runs[1][1], atol=1e-4)
    assert np.abs(runs[0][1][5:, :2]).max() > 0.05  # it did estimate δ(t)


def test_the_adapted_model_learns_a_steering_gain_the_bicycle_gets_wrong():
    """Kinematic plant whose steering rate is 0.6× the command (no δ(t)): after a lap, the adapted
    model's one-step prediction error is well below the nominal bicycle's (physics, not a fit to
    one drift: the lost steering rate depends on the control, which the ICODE basis carries)."""
    from experiments.configuration.config import load_config
    from experiments.runner import build_controller, build_world
    from mjx_vehicle.episode import run_episode

    def episode(name: str):
        cfg = load_config(
            "quick",
            overrides=[
                "plant.name='kinematic'", "plant.steer_gain=0.6", "disturbance.enabled=false", "path.name='ellipse'",
                f"controller.name={name!r}", "mppi.num_samples=256", "residual.hidden=[16,16]",
            ],
        )  # fmt: skip
        world = build_world(cfg)
        controller = build_controller(name, cfg, world, residual=zero_icode())
        return run_episode(world.plant, controller, world.path, 12.0, 0), world.path

    log, path = episode("icode-adapt-mppi")
    nominal = PredictiveModel(P).double()
    x, u = torch.as_tensor(log.state, dtype=D), torch.as_tensor(log.control, dtype=D)
    nominal_next = torch.stack([nominal.step(x[k : k + 1], u[k : k + 1], 0.0)[0] for k in range(len(u))])
    late = slice(len(u) // 2, None)
    err_nominal = (nominal_next - x[1:])[late, :3].norm(dim=-1).mean()
    err_adapted = (torch.as_tensor(log.predicted[late], dtype=D) - x[1:][late])[:, :3].norm(dim=-1).mean()
    assert err_adapted < 0.5 * err_nominal, (float(err_adapted), float(err_nominal))  # 0.26 against 5.4 mm
    from mjx_vehicle.metrics import episode_metrics

    adapted, plain = episode_metrics(log, path), episode_metrics(episode("mppi")[0], path)
    assert not adapted["failed"] and adapted["rmse_position"] < 0.6 * plain["rmse_position"]  # 0.033 against 0.111 m


def test_the_adaptation_keys_are_checked():
    with pytest.raises(UsageError, match="controller.basis"):
        AdaptOptions(basis="fourier")
    with pytest.raises(UsageError, match="controller.forgetting"):
        AdaptOptions(forgetting=1.0)
    with pytest.raises(UsageError, match="controller.ridge"):
        AdaptOptions(ridge=0.0)
    own = settings(residual=zero_icode(), observer=ObserverConfig(alpha=1.0))
    with pytest.raises(UsageError, match="forgetting factor"):
        learned_adapt_mppi(TASK, own, "icode")
    adapted = learned_adapt_mppi(TASK, dataclasses.replace(own, options=AdaptOptions(forgetting=0.9)), "icode")
    assert adapted.learned.head.forgetting == 0.9 and adapted.learned.head.ridge == 0.1


def test_on_a_path_of_its_own_the_head_keeps_the_scenario_s_memory():
    """A per-path observer (``observer.paths``) sets the fallback observer's α on that path; the
    online head's λ = 1 − α stays the scenario-wide one (its memory is never tuned per path)."""
    table = ObserverConfig(alpha=0.3, paths=("sine",), path_alpha=(0.6,), path_beta=(0.2,))
    for path, filter_alpha in (("sine", 0.6), ("ellipse", 0.3)):
        adapted = learned_adapt_mppi(TASK, settings(residual=zero_icode(), observer=table, path=path), "icode")
        assert adapted.nominal.filter.alpha == filter_alpha
        assert adapted.learned.head.forgetting == pytest.approx(0.7)
        observed = learned_dob_mppi(TASK, settings(residual=zero_icode(), observer=table, path=path), "icode")
        assert observed.learned.filter.alpha == filter_alpha


@pytest.mark.parametrize("shared", [False, True])
def test_the_one_pass_model_is_the_two_pass_model(shared):
    """The residual computed from the basis it shares with the head gives the held-residual model's
    step to rounding, the gate and a body frame included."""
    from controllers.adaptation import basis_weights
    from controllers.models import HeldResidualModel

    torch.manual_seed(1)
    r = make_residual("icode", ICODEOptions(hidden=(16, 16), shared=shared, inputs="body")).double()
    with torch.no_grad():
        for p in r.parameters():
            p.normal_(0.0, 0.3)
        r.gate.copy_(torch.tensor([1.0, 0.5, 1.0, 0.0, 1.0], dtype=D))
    assert basis_weights(r) is not None
    inner = HeldResidualModel(P, r)
    basis = lambda x, u, t: r.basis(x, u)  # noqa: E731
    one = AdaptiveModel(inner, basis, r.basis_width(), ObserverConfig(), ridge=0.1, one_pass=True).double()
    two = AdaptiveModel(inner, basis, r.basis_width(), ObserverConfig(), ridge=0.1).double()
    x, u = states(300, 5)
    for k in range(1, 30):  # the same head on both
        for m in (one, two):
            m.observe(x[k], x[k - 1], u[k - 1], 0.0)
    assert float(two.head.theta.abs().max()) > 0
    torch.testing.assert_close(one.step(x, u, 0.0), two.step(x, u, 0.0), rtol=0, atol=1e-9)


def test_the_head_rides_on_the_plan_as_it_does_on_the_step():
    """icode-adapt-mppi's rollout with hold = "plan": the head's drift is expanded about the plan as
    the residual is and added after each step, so where the samples are the plan the plan rollout is
    the step-by-step rollout of :meth:`AdaptiveModel.step` — exactly over the first step, within a
    twentieth of the head's effect over the horizon (2% measured, with a head whose effect is 20 m);
    with samples spread about it, it stays close."""
    from controllers.models import HeldResidualModel, PlanHeldModel

    torch.manual_seed(2)
    r = make_residual("icode", ICODEOptions(hidden=(16, 16), inputs="body")).double()
    with torch.no_grad():
        for p in r.parameters():
            p.normal_(0.0, 0.3)
    basis = lambda x, u, t: r.basis(x, u)  # noqa: E731
    models = [
        AdaptiveModel(inner(P, r), basis, r.basis_width(), ObserverConfig(), ridge=0.1).double()
        for inner in (HeldResidualModel, PlanHeldModel)
    ]
    x, u = states(300, 6)
    for k in range(1, 30):
        for m in models:
            m.observe(x[k], x[k - 1], u[k - 1], 0.0)
    assert float(models[1].head.theta.abs().max()) > 0
    x0, plan = x[:1].expand(64, -1), u[:1].expand(64, -1)
    v = plan[None].repeat(10, 1, 1) * torch.linspace(0.5, 1.5, 10, dtype=D)[:, None, None]
    step, shared = (torch.stack(list(m.rollout(x0, v, 1.0))) for m in models)
    torch.testing.assert_close(shared[0], step[0], atol=1e-10, rtol=1e-10)
    head_free = torch.stack(list(PlanHeldModel(P, r).double().rollout(x0, v, 1.0)))
    assert (shared - head_free).abs().max() > 1e-4  # the head's drift is in it
    assert float((shared - step).detach().abs().max()) < 0.05 * float((step - head_free).detach().abs().max())
    spread = v + 0.05 * torch.randn(v.shape, dtype=D)
    spread = spread - spread.mean(1, keepdim=True) + v.mean(1, keepdim=True)
    near, exact = (torch.stack(list(m.rollout(x0, spread, 1.0))) for m in (models[1], models[0]))
    effect = float((exact - head_free).detach().abs().max())
    assert float((near - exact).detach().abs().max()) < 0.05 * effect + 1e-3


@pytest.mark.parametrize(("kind", "shared"), [("icode", False), ("icode", True), ("icode-time", False), ("mlp", False)])
def test_the_basis_product_is_the_basis_times_the_weights(kind, shared):
    """:meth:`Residual.basis_product` (ICODE's without forming φ) is ``(φ @ W, |φ|)``."""
    torch.manual_seed(3)
    options = ICODEOptions(hidden=(16, 16), shared=shared) if kind.startswith("icode") else None
    r = make_residual(kind, options).double()
    with torch.no_grad():
        for p in r.parameters():
            p.normal_(0.0, 0.3)
    x, u = states(64, 6)
    t = (torch.linspace(0.0, 20.0, 64, dtype=D),) if r.uses_time else ()
    w = torch.randn(r.basis_width(), 7, dtype=D)
    phi = r.basis(x, u, *t)
    out, norm = r.basis_product(x, u, w, *t)
    torch.testing.assert_close(out, phi @ w, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(norm, phi.norm(dim=-1, keepdim=True), rtol=1e-12, atol=1e-12)
