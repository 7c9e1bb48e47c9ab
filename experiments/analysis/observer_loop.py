"""``mjx-vehicle observer-loop EPISODE... [--out FILE.md]``: why an observer holds or diverges,
read per step from its episodes' logs.

For each episode (an ``episode.npz`` as ``run`` or a study writes it, of a controller that logs
its ``drift_estimate``: ``dob-mppi``, ``dob-ab-mppi``, ``hdob-mppi``, ``kdob-mppi``, ``KIND-dob-mppi``) it
measures, on the yaw channel:

- what the observer is fed: the bicycle's residual r_θ(k) = (θ_{k+1} − F(x_k, u_k)_θ) / dt, from
  the logged states and controls (F the nominal bicycle of ``--wheelbase``);
- how the estimate follows it: the lag ℓ (s) at which the estimate ê_θ(k) correlates best with
  r_θ(k − ℓ), that correlation, and the gain (the slope of ê_θ on r_θ at that lag);
- the steering loop: δ's dominant period and its std, the share of steps with the steering rate
  at its bound, and the estimate's gain and phase against δ at δ's dominant period (the
  cross-spectrum's): an estimate that moves with the steering, behind it, is one MPPI steers
  against on the next swing.

Writes the table to stdout (and ``--out``), its command in its first line. A lap lost within its
first ``2 × MAX_LAG`` steps keeps its row (lost, its RMSE) without the measures, which need more.
"""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path as FilePath

import numpy as np

from mjx_vehicle.bicycle import bicycle_step
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_write_text
from mjx_vehicle.metrics import lost

HEAD = (
    "Episode", "Controller", "Lost", "Position RMSE (m)", "Estimate lag behind r_θ (s)", "corr", "gain",
    "δ period (s)", "δ std (rad)", "ω at bound", "ê_θ against δ: gain (rad/s per rad)", "phase (°)",
)  # fmt: skip
MAX_LAG = 40  # steps (2 s at 50 ms)
MEASURES = ("lag", "corr", "gain", "period", "delta_std", "at_bound", "cross_gain", "cross_phase")
"""The per-step measures: None in the row of a log shorter than ``2 × MAX_LAG`` steps (a lap lost
early), which the table shows as "—" and names below it."""


def _log(file: FilePath) -> dict:
    try:
        d = np.load(file, allow_pickle=False)
        return {k: d[k] for k in d.files}
    except (OSError, ValueError) as exc:
        raise UsageError(f"cannot read {file} as an episode log ({exc})") from None


def loop_row(file: FilePath, wheelbase: float, steer_rate: float, band: float = 5.0) -> dict:
    """The measures of one episode log (see the module's docstring); lost by the study's one rule
    (:func:`mjx_vehicle.metrics.lost` at ``band``)."""
    log = _log(file)
    if "extra_drift_estimate" not in log:
        observers = "dob-mppi, hdob-mppi, kdob-mppi, KIND-dob-mppi"
        raise UsageError(f"{file} logs no drift estimate (an observer's episode: {observers})")
    t, x, u, est = log["t"], log["state"], log["control"], log["extra_drift_estimate"][:, 2]
    n = len(u)
    meta = str(log.get("meta", ""))
    rmse = float(np.sqrt(((x[:, :2] - log["reference"][:, :2]) ** 2).sum(1).mean()))
    row = {
        "episode": file.parent.name if file.name == "episode.npz" else file.stem,
        "controller": _meta(meta, "controller"),
        "lost": lost({"failed": bool(log.get("failed", False)), "rmse_position": rmse}, band),
        "rmse": rmse,
        "steps": n,
    }
    if n < 2 * MAX_LAG:  # a lap lost within its first seconds: too short to measure a lag; its row says so
        return row | dict.fromkeys(MEASURES)
    dt = float(np.median(np.diff(t)))
    vehicle = VehicleParams(wheelbase=wheelbase, dt=dt, delta_max=np.pi, steer_rate_max=1e6, a_max=1e6)
    predicted = np.array([bicycle_step(x[k], u[k], vehicle) for k in range(n)])
    r = (x[1 : n + 1, 2] - predicted[:, 2]) / dt
    lags = range(MAX_LAG + 1)
    corr = [np.corrcoef(est[ell:], r[: n - ell])[0, 1] if est[ell:].std() > 0 else 0.0 for ell in lags]
    best = int(np.nanargmax(corr))
    gain = np.polyfit(r[: n - best], est[best:], 1)[0] if est.std() > 0 else 0.0
    delta = x[:n, 4] - x[:n, 4].mean()
    spectrum = np.fft.rfft(delta)
    freqs = np.fft.rfftfreq(n, dt)
    peak = int(np.argmax(np.abs(spectrum[1:]))) + 1
    cross = np.fft.rfft(est - est.mean())[peak] / spectrum[peak]
    return row | {
        "lag": best * dt, "corr": float(corr[best]), "gain": float(gain),
        "period": 1.0 / freqs[peak], "delta_std": float(delta.std()),
        "at_bound": float((np.abs(u[:, 1]) >= 0.99 * steer_rate).mean()),
        "cross_gain": float(np.abs(cross)), "cross_phase": float(np.degrees(np.angle(cross))),
    }  # fmt: skip


def _meta(meta: str, key: str) -> str:
    import json

    try:
        return str(json.loads(meta).get(key, "?"))
    except (ValueError, AttributeError):
        return "?"


def table(rows: list[dict], command: str) -> str:
    lines = [f"Written by `{command}`.", "", "| " + " | ".join(HEAD) + " |", "|" + "---|" * len(HEAD)]
    short = []
    for r in rows:
        if r["lag"] is None:
            short.append(f"{r['episode']} ({r['steps']} steps)")
            measures = ["—"] * len(MEASURES)
        else:
            measures = [f"{r['lag']:.2f}", f"{r['corr']:.2f}", f"{r['gain']:.2f}", f"{r['period']:.2f}",
                        f"{r['delta_std']:.3f}", f"{r['at_bound']:.0%}", f"{r['cross_gain']:.2f}",
                        f"{r['cross_phase']:+.0f}"]  # fmt: skip
        cells = (r["episode"], r["controller"], "lost" if r["lost"] else "no", f"{r['rmse']:.3f}", *measures)
        lines.append("| " + " | ".join(cells) + " |")
    if short:
        lines += ["", f"—: the log ended before {2 * MAX_LAG} steps, too short to measure a lag of up to {MAX_LAG} "
                  f"(lost early): {', '.join(short)}."]  # fmt: skip
    return "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("episodes", nargs="+", type=FilePath, help="episode.npz files, or run directories holding one")
    p.add_argument("--wheelbase", type=float, default=2.5, help="the nominal bicycle's L (m)")
    p.add_argument("--steer-rate", type=float, default=2.0, help="the steering-rate bound ω_max (rad/s)")
    p.add_argument("--band", type=float, default=5.0, help="episode.max_deviation: the lost rule's band (m)")
    p.add_argument("--out", type=FilePath, help="also write the table to this file")


def command(args) -> int:
    if not (args.wheelbase > 0 and args.steer_rate > 0 and args.band > 0):
        raise UsageError(
            f"--wheelbase, --steer-rate and --band must be > 0, got {args.wheelbase}, {args.steer_rate}, {args.band}"
        )
    files = [e / "episode.npz" if e.is_dir() else e for e in args.episodes]
    missing = [f for f in files if not f.is_file()]
    if missing:
        raise UsageError(f"no episode log at {missing[0]}")
    rows = [loop_row(f, args.wheelbase, args.steer_rate, args.band) for f in files]
    text = table(rows, shlex.join(["mjx-vehicle", *args.argv]))
    if args.out is not None:
        atomic_write_text(args.out, text)
    print(text, end="")
    return 0
