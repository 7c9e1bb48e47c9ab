"""Runs a plan's units: each not yet done, once the units it needs are done, on an executor; a
unit whose need failed is recorded as failed without running. Progress on a terminal as a tqdm
bar, otherwise one line per finished unit."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

from experiments.configuration.config import Config, dumps
from experiments.study.store import Store
from experiments.study.units import decomposition_unit, episode_unit, timed, train_unit, unit_error, video_unit
from experiments.study.vocabulary import Plan, with_path
from mjx_vehicle.io import json_dumps


@dataclass
class Unit:
    kind: str  # train | episode | floor | video | decomposition
    name: str
    needs: tuple[tuple[str, str], ...]  # (kind, name) of the units whose files it reads
    task: Callable[[], tuple[Callable, tuple]]  # → (function, arguments), called once its needs are done


def make_units(plan_: Plan, store: Store, plant_configs: dict[str, Config], epochs_bar: bool = False) -> list[Unit]:
    units = [
        Unit("train", k, (), lambda t=t: (train_unit, (dumps(t.config), epochs_bar)))
        for k, t in plan_.trainings.items()
    ]
    for name, d in plan_.decompositions.items():  # the longest units that need nothing: early, not at the end
        units.append(
            Unit("decomposition", name, (), lambda d=d: (decomposition_unit, (dumps(d.config), *d.laps, d.seeds)))
        )
    for name, ep in plan_.episodes.items():
        needs = (("train", ep.training),) if ep.training else ()

        def task(ep=ep):
            model = (store.model_dir(ep.training) / "model.pt").read_bytes() if ep.training else None
            return episode_unit, (dumps(ep.config), model, ep.record())

        units.append(Unit("episode", name, needs, task))
    for name, f in plan_.floors.items():  # need nothing; last, as they matter least
        units.append(Unit("floor", name, (), lambda f=f: (episode_unit, (dumps(f.config), None, f.record()))))
    for name, v in plan_.videos.items():

        def vtask(v=v):
            cfg = with_path(plant_configs[v.plant], plan_.path_configs[v.path])
            logs = {
                label: (store.out / "episodes" / f"{e}.npz").read_bytes()
                for label, e in zip(v.labels, v.episodes, strict=True)
            }
            return video_unit, (dumps(cfg), logs)

        units.append(Unit("video", name, tuple(("episode", e) for e in v.episodes), vtask))
    return _videos_early(units)


def _videos_early(units: list[Unit]) -> list[Unit]:
    """Each video moved to just after the last unit it needs: units start in list order, so a
    video listed last ran after every episode, alone on one worker while the other idled (a minute
    at the end of `make study`)."""
    videos = [u for u in units if u.kind == "video"]
    out = [u for u in units if u.kind != "video"]
    for video in videos:
        at = max((i for i, u in enumerate(out) if (u.kind, u.name) in video.needs), default=len(out) - 1)
        out.insert(at + 1, video)
    return out


class Progress:
    """A tqdm bar with an ETA on a terminal; otherwise one line per finished unit."""

    def __init__(self, total: int, done: int):
        self.tty = sys.stderr.isatty()
        self.count, self.total, self.start = done, total, time.perf_counter()
        self.bar = None
        if self.tty:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, unit="unit", file=sys.stderr, dynamic_ncols=True)

    def finished(self, unit: Unit, note: str) -> None:
        self.count += 1
        if self.bar is not None:
            self.bar.set_postfix_str(f"{unit.kind} {unit.name}"[:60])
            self.bar.update(1)
            if note.startswith("FAILED") or note.startswith("ERROR"):
                self.bar.write(f"{unit.kind} {unit.name}: {note}", file=sys.stderr)
        else:
            elapsed = time.perf_counter() - self.start
            print(
                f"[{self.count}/{self.total}] {unit.kind} {unit.name}: {note} ({elapsed:.0f} s)",
                file=sys.stderr,
                flush=True,
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _note(store: Store, unit: Unit) -> str:
    err = store.error(unit.kind, unit.name)
    if err is not None:
        return f"ERROR {err}"
    if unit.kind in ("episode", "floor"):
        m = store.metrics(unit.name, unit.kind)
        return f"x {m['rmse_x']:.3f} y {m['rmse_y']:.3f} yaw {m['rmse_yaw']:.3f}" + (
            f" FAILED ({m['failure_reason']})" if m["failed"] else ""
        )
    return "done"


def execute(units: list[Unit], store: Store, executor, before_episodes: Callable[[], None] | None = None) -> None:
    """Run every unit not yet done, each once the units it needs are done; a unit whose need failed
    is recorded as failed without running. ``before_episodes``: called once, when no training is
    left to run and before any episode starts (the recommendation is written then); episodes wait
    for it, trainings and decompositions do not."""
    by_key = {(u.kind, u.name): u for u in units}
    pending = {key: u for key, u in by_key.items() if not store.done(*key)}
    progress = Progress(len(units), len(units) - len(pending))
    running: dict = {}
    try:
        while pending or running:
            if before_episodes is not None and not any(k == "train" for k, _ in (*pending, *running.values())):
                before_episodes()  # a failed training counts as done: its acceptance is simply absent
                before_episodes = None
            for key, unit in list(pending.items()):
                if len(running) >= executor.slots:
                    break
                if any(n in pending or n in running.values() for n in unit.needs):
                    continue
                if before_episodes is not None and unit.kind == "episode":
                    continue
                del pending[key]
                broken = [f"{k} {n}" for k, n in unit.needs if store.error(k, n) is not None]
                if broken:
                    message = f"needs {', '.join(broken)}, which failed"
                    store.write(unit.kind, unit.name, {"error.json": json_dumps({"error": message}).encode()})
                    progress.finished(unit, _note(store, unit))
                    continue
                fn, args = unit.task()
                running[executor.submit(timed, fn, *args)] = key
            if not running:
                continue
            job = executor.wait_one(list(running))
            unit = by_key[running.pop(job)]
            try:
                files = job.result()
            except Exception as exc:  # the executor itself failed (a worker died): recorded too
                files = unit_error(exc)
            store.write(unit.kind, unit.name, files)
            progress.finished(unit, _note(store, unit))
        if before_episodes is not None:  # nothing was left to run (a resumed study)
            before_episodes()
    finally:
        progress.close()
        executor.shutdown()
