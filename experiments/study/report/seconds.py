"""What a study cost: seconds per unit kind (training, an episode of each controller, video,
decomposition) and each training's seconds, from the units' own wall times (``timings.jsonl``)
and the trainings' ``training.json``. Timings, not results: shown in ``report.html`` and
``summary.json``, never in ``tables/`` (whose files are functions of the config and the seeds)."""

from __future__ import annotations

import numpy as np

SECONDS_HEAD = ["Unit", "Units timed", "Total (s)", "Median (s)", "Max (s)"]
TRAINING_SECONDS_HEAD = ["Plant", "Trajectory", "Residual", "Protocol", "Training seed", "Seconds (train)"]


def unit_seconds(plan_, store) -> dict[str, list[float]]:
    """Unit kind → the wall times of its units that ran (episodes by controller: ``episode, NAME``)."""
    kinds: dict[str, list[float]] = {}
    for (kind, name), s in store.seconds().items():
        if kind == "episode":
            ep = plan_.episodes.get(name)
            if ep is None:
                continue
            label = f"episode, {ep.controller}"
        else:
            label = {"train": "training"}.get(kind, kind)
        kinds.setdefault(label, []).append(s)
    order = ["training", *sorted(k for k in kinds if k.startswith("episode")), "video", "decomposition"]
    return {k: kinds[k] for k in order if k in kinds}


def seconds_body(kinds: dict[str, list[float]]) -> list[list[str]]:
    """One line per unit kind of ``kinds`` (:func:`unit_seconds`, or ``summary.json``
    ``unit_seconds``): how many ran, their total, median and longest wall time (s)."""
    return [[k, str(len(v)), f"{sum(v):.0f}", f"{np.median(v):.1f}", f"{max(v):.1f}"] for k, v in kinds.items() if v]


def seconds_table(plan_, store) -> tuple[list[str], list[list[str]]]:
    """One line per unit kind: how many ran, their total, median and longest wall time (s)."""
    return SECONDS_HEAD, seconds_body(unit_seconds(plan_, store))


def training_seconds(plan_, store) -> dict[str, float]:
    """Training key → its ``training.json`` ``wall_s`` (the trainings that finished)."""
    done = (key for key in plan_.trainings if store.error("train", key) is None and store.done("train", key))
    reports = {key: store.training(key) for key in done}
    return {key: float(r["wall_s"]) for key, r in reports.items() if r is not None and "wall_s" in r}


def training_seconds_table(plan_, store) -> tuple[list[str], list[list[str]]]:
    """Each training's seconds (``train``'s own clock, beside the unit's in :func:`seconds_table`)."""
    seconds = training_seconds(plan_, store)
    body = [
        [t.plant, t.path, t.kind, t.protocol, str(t.seed), f"{seconds[k]:.0f}" if k in seconds else "—"]
        for k, t in plan_.trainings.items()
    ]
    return TRAINING_SECONDS_HEAD, body
