"""``run_study``: plan, validate, prepare the directory, run the units, write the outputs."""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path as FilePath

from experiments.configuration.config import Config, plant_of
from experiments.runner import build_parts, build_path
from experiments.study.executors import make_executor
from experiments.study.plan import plan
from experiments.study.report.recommend import write_recommendation
from experiments.study.report.write import write_outputs
from experiments.study.roles import check
from experiments.study.scheduler import execute, make_units
from experiments.study.store import Store, prepare
from experiments.study.vocabulary import with_path
from mjx_vehicle.errors import UsageError


def run_study(
    cfg: Config,
    out: FilePath,
    workers: int = 1,
    plant_configs: dict[str, Config] | None = None,
    executor: str = "local",
    ray_address: str | None = None,
    models: FilePath | None = None,
    force: bool = False,
) -> dict:
    """Run (or resume) the study of ``cfg`` in ``out``; ``plant_configs`` are the per-plant resolved
    configs (``load_config(..., plant=P)``: each plant's default scenario beneath the user's keys).
    ``models``: the trained-model cache (default ``out/models``), shared between studies."""
    out = FilePath(out)
    plant_configs = plant_configs or {
        p: dataclasses.replace(cfg, plant=cfg.plant.switch(plant_of(p)[0])) for p in cfg.study.keys
    }
    plan_ = plan(cfg, plant_configs)
    check(plan_)  # no evaluation condition is a choice condition (outside the paper's protocol)
    for ep in plan_.episodes.values():  # validate every part before anything runs or is written
        if not ep.training:
            build_parts(ep.config)
        else:
            build_path(ep.config)
    for path in plan_.path_configs.values():
        build_path(with_path(cfg, path))
    cache = FilePath(models) if models else out / "models"
    if cache.exists() and not cache.is_dir() and not (force and not models):
        raise UsageError(f"the model cache {cache} is a file, not a folder")
    pool = make_executor(executor, workers, ray_address)
    prepare(cfg, plant_configs, out, force)
    store = Store(out, cache)
    store.models.mkdir(parents=True, exist_ok=True)
    epochs_bar = executor == "local" and workers == 1 and sys.stderr.isatty()  # one process: bars nest cleanly
    units = make_units(plan_, store, plant_configs, epochs_bar)
    done = sum(store.done(u.kind, u.name) for u in units)
    if done:
        print(f"resuming: {done}/{len(units)} units already done", file=sys.stderr)
    start = time.perf_counter()
    execute(units, store, pool, lambda: write_recommendation(cfg.study, plan_, store))  # before any episode
    summary = write_outputs(cfg, plan_, store, plant_configs)
    ran = len(units) - done
    print(f"study: {ran} units in {(time.perf_counter() - start) / 60:.1f} min"
          + (f" ({done} done before)" if done else ""), file=sys.stderr)  # fmt: skip
    return summary
