"""``python -m experiments.icode_heads``: ICODE with a shared trunk vs separate f and g networks —
rollout cost inside MPPI and accuracy on a known input-affine residual. Prints a markdown table."""

from __future__ import annotations

import time

import numpy as np
import torch

from controllers.models import PredictiveModel, learned_model
from controllers.residuals import ICODE
from controllers.training import RANDOM, Trainer, TrainingConfig, Transitions
from mjx_vehicle.bicycle import bicycle_derivative
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.integrators import rk4_step

P = VehicleParams()


def truth(x, u):
    out = np.zeros_like(x)
    out[:, 0] = 0.4 * np.cos(x[:, 2]) * np.tanh(x[:, 3] / 3) + 0.2 * u[:, 0]
    out[:, 1] = -0.3 * np.sin(x[:, 2])
    out[:, 2] = 0.1 * x[:, 4] * u[:, 1] + 0.05
    out[:, 3] = -0.25 * u[:, 0]
    return out


def data(n: int, seed: int, residual=truth) -> Transitions:
    """Transitions of ẋ = f_nom + residual(x, u) (RK4) from random states and controls."""
    rng = np.random.default_rng(seed)
    x = np.column_stack(
        (
            rng.uniform(-10, 10, n),
            rng.uniform(-10, 10, n),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(0.5, 5.0, n),
            rng.uniform(-0.5, 0.5, n),
        )
    )
    u = rng.uniform(P.u_min, P.u_max, size=(n, 2))
    xn = rk4_step(lambda s, a, t: bicycle_derivative(s, a, P.wheelbase) + residual(s, a), x, u, 0.0, P.dt)
    return Transitions(x, u, xn, np.zeros(n), np.full(n, RANDOM), np.arange(n), np.zeros(n, dtype=int))


def rollout_ms(model, k: int, h: int = 20, reps: int = 10) -> float:
    x, u = torch.randn(k, 5), torch.randn(k, 2)
    times = []
    with torch.no_grad():
        for _ in range(reps):
            start = time.perf_counter()
            s = x
            for _ in range(h):
                s = model.step(s, u, 0.0)
            times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def main() -> None:
    torch.set_num_threads(1)
    d = data(4000, 0)
    print("| hidden | ICODE heads | parameters | rollout K=1000, H=20 (ms) | held-out error / residual |")
    print("|---|---|---|---|---|")
    for hidden in ((64, 64), (256, 256)):
        for shared in (True, False):
            r = ICODE(hidden, "softplus", ("heading", "speed", "steer"), shared=shared)
            trainer = Trainer(P, TrainingConfig(lr=3e-3, epochs=150, patience=20), seed=0, progress=False)
            trainer.fit(r, d)
            val = d.select(trainer.last_val_idx)
            m, n = learned_model(P, r), PredictiveModel(P)
            with torch.no_grad():
                xs, us = torch.tensor(val.x, dtype=torch.float32), torch.tensor(val.u, dtype=torch.float32)
                ratio = np.linalg.norm(val.x_next - m.step(xs, us, 0.0).double().numpy()) / np.linalg.norm(
                    val.x_next - n.step(xs, us, 0.0).double().numpy()
                )
            params = sum(p.numel() for p in r.parameters())
            print(
                f"| {list(hidden)} | {'shared trunk' if shared else 'separate f, g'} | {params} | "
                f"{rollout_ms(m, 1000):.1f} | {ratio:.3f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
