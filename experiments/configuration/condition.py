"""An episode's *condition*: everything random in it, as one string id (``condition_id``).

The study writes it into every ``episodes/NAME.json`` (``condition``) and pairs a learned run with
a baseline's run at the same condition (``summary.json``'s ``comparisons``). It is the one place
that says what an episode's random elements are; a new random element (a terrain's realisation, a
start offset) is added here, and every record and pairing follows.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json

from experiments.configuration.config import Config, to_dict


def condition_elements(cfg: Config) -> dict:
    """What the plant sees of ``cfg``'s random draws and of the task, as plain data: the plant and
    its options, its scenario, the path, δ(t) as realised for ``cfg.seed`` (its phases drawn from
    the seed when ``disturbance.random_phase``), and the seed (it also seeds MPPI's noise, so two
    seeds are two conditions even where the plant draws nothing from them)."""
    disturbance = cfg.disturbance.realize(cfg.seed)
    return {
        "plant": to_dict(cfg.plant),
        "scenario": cfg.scenario,
        "path": to_dict(cfg.path),
        "disturbance": {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(disturbance).items()},
        "seed": cfg.seed,
    }


def condition_id(cfg: Config) -> str:
    """The condition of the episode ``cfg`` runs, as a string: readable (the plant, the scenario,
    the path, δ(t)'s realised phases or "δ off", the seed) and ended by a hash of
    :func:`condition_elements`, so that two configs get one id exactly when they draw the same
    condition (``kinematic@paper sine δ φ=0.52,2.11,4.90 seed 3 #1f0c…``)."""
    elements = condition_elements(cfg)
    d = elements["disturbance"]
    delta = "δ φ=" + ",".join(f"{p:.2f}" for p in d["phase"]) if d["enabled"] else "δ off"
    digest = hashlib.sha256(json.dumps(elements, sort_keys=True).encode()).hexdigest()[:12]
    scenario = f"@{cfg.scenario}" if cfg.scenario else ""
    return f"{cfg.plant.name}{scenario} {cfg.path.name} {delta} seed {cfg.seed} #{digest}"
