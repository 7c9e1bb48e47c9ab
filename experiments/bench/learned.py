"""The learned-model rows of ``mjx-vehicle bench``: MPPI over f_nom + a residual of each kind at the
quick and the paper sizes, each speed-up measured on its own, against the machine's dense-matmul
FLOP rate measured in the same run.

A row's FLOPs are those of the residual networks in one control step (K samples × H steps × the
network evaluations per step: 4 RK4 stages, or 1 with ``hold = "step"`` or a discrete kind), so
``bound_fraction`` = (FLOPs / time) / (matmul FLOP rate) says how close the rollout is to the
hardware; the bicycle, the cost and the sampling are not counted, so it is a lower bound on use.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from controllers.adaptation import AdaptiveModel
from controllers.cost import TrackingCost
from controllers.families.learned import LearnedOptions
from controllers.models import PredictiveModel, inference_model
from controllers.mppi import DTYPES, MPPI
from controllers.residuals import RESIDUALS
from experiments.configuration.config import Config, load_config
from experiments.configuration.devices import with_device
from mjx_vehicle.paths import PATHS

VARIANTS = (
    # (label, kind, fused inference, hold, how: "" | "inference_mode" | "compile" | "adapt")
    ("icode (two networks, per RK4 stage)", "icode", False, "stage", ""),
    ("icode, fused f/g + affine head", "icode", True, "stage", ""),
    ("icode, hold = step", "icode", False, "step", ""),
    ("icode, hold = plan (default: linearised about the plan)", "icode", False, "plan", ""),
    ("icode, hold = step, torch.inference_mode", "icode", False, "step", "inference_mode"),
    ("icode, hold = step, torch.compile", "icode", False, "step", "compile"),
    ("icode-adapt, hold = step (one pass + head)", "icode", False, "step", "adapt"),
    ("icode-adapt, hold = plan (default: the head about the plan)", "icode", False, "plan", "adapt"),
    ("node, per RK4 stage", "node", False, "stage", ""),
    ("node, hold = step", "node", False, "step", ""),
    ("mlp (discrete: once per step)", "mlp", False, "stage", ""),
)


def matmul_rate(
    threads: int, dtype=torch.float32, device: str = "cpu", m: int = 60000, n: int = 256, reps: int = 5
) -> float:
    """Dense-matmul FLOP rate (FLOP/s) of ``[m, n] @ [n, n]`` on ``device``, median of ``reps``."""
    torch.set_num_threads(threads)
    a = torch.randn(m, n, dtype=dtype, device=device)
    b = torch.randn(n, n, dtype=dtype, device=device)
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    a @ b
    sync()
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        a @ b
        sync()
        times.append(time.perf_counter() - start)
    return 2.0 * m * n * n / float(np.median(times))


def residual_of(kind: str, cfg: Config):
    """An untrained residual of ``kind`` with the config's widths and a fitted normalisation (its
    speed does not depend on its weights)."""
    cls = RESIDUALS.get(kind)
    common = {k: getattr(cfg.residual.options, k) for k in ("hidden", "activation", "features", "clip")}
    residual = cls(cls.Options(**common))
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(256, 5, generator=gen) * torch.tensor([10.0, 10.0, 2.0, 2.0, 0.3])
    residual.fit_normalisation(x, torch.randn(256, 2, generator=gen), torch.randn(256, 5, generator=gen))
    return residual.eval()


def time_controller(
    controller: MPPI, cfg: Config, steps: int, warmup: int = 5, inference_mode: bool = False
) -> np.ndarray:
    """Per-step wall times (ms) of ``controller.act`` along the figure-8 (warm-up dropped), inside
    ``torch.inference_mode`` when asked (``act`` itself runs under ``no_grad``)."""
    path = PATHS.get("figure8")()
    out = []
    for i in range(steps + warmup):
        t = cfg.vehicle.dt * i
        ref = path.sample(np.array([t]))[0]
        x = np.array([ref[0], ref[1], ref[2], ref[3], 0.0])
        start = time.perf_counter()
        if inference_mode:
            with torch.inference_mode():
                controller.act(x, t, path)
        else:
            controller.act(x, t, path)
        out.append(time.perf_counter() - start)
    return 1e3 * np.array(out[warmup:])


def learned_rows(
    presets: list[str], steps: int, threads: int | None = None, device: str = "cpu", compile: bool = False
) -> list[dict]:
    """The rows of :data:`VARIANTS` for each preset (the ``torch.compile`` one only with ``compile``:
    its first call compiles for ≈ 20 s, which the warm-up absorbs and ``compile_s`` reports)."""
    rows = []
    for preset in presets:
        cfg = with_device(load_config(preset), device)
        n_threads = threads or cfg.threads
        bound = matmul_rate(n_threads, DTYPES[cfg.mppi.dtype], device)
        for label, kind, fused, hold, how in VARIANTS:
            if how == "compile" and not compile:
                continue
            torch.set_num_threads(n_threads)
            residual = residual_of(kind, cfg)
            model = inference_model(cfg.vehicle, residual, hold, fused)
            if how == "adapt":  # the rollouts' cost: the basis at every sample and step, and the head
                model = AdaptiveModel(
                    model,
                    lambda x, u, t, r=residual: r.basis(x, u),
                    residual.basis_width(),
                    cfg.observer,
                    ridge=0.1,
                    one_pass=hold == "step",
                )
            compile_s = None
            if how == "compile":
                start = time.perf_counter()
                model.network = torch.compile(model.network, dynamic=False)
                model.network(torch.zeros(cfg.mppi.num_samples, 5), torch.zeros(cfg.mppi.num_samples, 2))
                compile_s = time.perf_counter() - start
            controller = MPPI(model, TrackingCost(cfg.cost), cfg.mppi, cfg.vehicle, seed=cfg.seed)
            ms = time_controller(controller, cfg, steps, inference_mode=how == "inference_mode")
            evaluations = 1 if (residual.discrete or hold == "step") else 4
            batch = 13 if hold == "plan" and not residual.discrete else cfg.mppi.num_samples  # PlanHeldModel's probes
            flops = residual.flops() * batch * cfg.mppi.horizon * evaluations
            median = float(np.median(ms))
            rows.append(
                {
                    "preset": preset,
                    "variant": label,
                    "kind": kind,
                    "hidden": list(cfg.residual.options.hidden),
                    "K": cfg.mppi.num_samples,
                    "H": cfg.mppi.horizon,
                    "threads": n_threads,
                    "device": device,
                    "median_ms": median,
                    "p95_ms": float(np.percentile(ms, 95)),
                    "gflop_per_step": flops / 1e9,
                    "matmul_gflops": bound / 1e9,
                    "bound_fraction": flops / (median / 1e3) / bound,
                    "compile_s": compile_s,
                }
            )
    return rows


def ratio_rows(presets: list[str], steps: int, threads: int | None = None, device: str = "cpu") -> list[dict]:
    """ICODE-MPPI's control step against nominal MPPI's, the two (and ICODE at each hold) timed
    alternately step by step in one run, so that the machine's load hits them alike: per preset a
    row per hold, ``"model": "icode"``, with ``ratio_to_nominal`` (the ratio of medians); the
    config's default hold first, with ``"default": true``."""
    rows = []
    for preset in presets:
        cfg = with_device(load_config(preset), device)
        torch.set_num_threads(threads or cfg.threads)
        residual = residual_of("icode", cfg)
        default = getattr(cfg.controller.options, "hold", LearnedOptions.hold)
        holds = [default, *[h for h in ("plan", "step") if h != default]]
        models = {"nominal": PredictiveModel(cfg.vehicle)} | {
            h: inference_model(cfg.vehicle, residual, h) for h in holds
        }
        controllers = {
            k: MPPI(m, TrackingCost(cfg.cost), cfg.mppi, cfg.vehicle, seed=cfg.seed) for k, m in models.items()
        }
        ms = {k: [] for k in controllers}
        for _ in range(steps):  # one step of each in turn
            for k, c in controllers.items():
                ms[k].extend(time_controller(c, cfg, 1, warmup=0 if ms[k] else 5))
        nominal = float(np.median(ms["nominal"]))
        for h in holds:
            median = float(np.median(ms[h]))
            rows.append(
                {
                    "preset": preset, "model": "icode", "hold": h, "default": h == default,
                    "K": cfg.mppi.num_samples, "H": cfg.mppi.horizon, "hidden": list(cfg.residual.options.hidden),
                    "median_ms": median, "nominal_median_ms": nominal, "ratio_to_nominal": median / nominal,
                }
            )  # fmt: skip
    return rows


def print_ratio_rows(rows: list[dict]) -> None:
    title = "ICODE-MPPI against nominal MPPI, alternated"
    print(f"\n{'preset':7s} {title:46s} {'median':>10s} {'nominal':>10s} {'ratio':>6s}")
    for r in rows:
        label = f"icode, hold = {r['hold']}" + (" (default)" if r["default"] else "")
        times = f"{r['median_ms']:7.1f} ms {r['nominal_median_ms']:7.1f} ms"
        print(f"{r['preset']:7s} {label:46s} {times} {r['ratio_to_nominal']:6.2f}")


def print_rows(rows: list[dict]) -> None:
    print(f"\n{'preset':7s} {'variant':46s} {'K':>5s} {'median':>10s} {'p95':>10s} {'GFLOP':>7s} {'bound':>6s}")
    for r in rows:
        print(
            f"{r['preset']:7s} {r['variant']:46s} {r['K']:5d} {r['median_ms']:7.1f} ms {r['p95_ms']:7.1f} ms "
            f"{r['gflop_per_step']:7.2f} {r['bound_fraction']:6.0%}"
        )
    rates = {r["preset"]: r["matmul_gflops"] for r in rows}
    print("matmul bound (GFLOP/s, [60000, 256] @ [256, 256]): " + ", ".join(f"{k} {v:.1f}" for k, v in rates.items()))
