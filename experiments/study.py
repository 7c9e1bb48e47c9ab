"""``mjx-vehicle study``: train every residual, run every controller under every evaluation,
aggregate, draw, render and report — one command, resumable, on one machine or on Ray.

Layout of the study directory::

    config.toml                 the resolved config (a resumed study must match it)
    configs/PLANT.toml          each plant's resolved episode config (its default scenario included)
    models/KEY/                 one trained residual (model.pt, training.json, …); KEY names the
                                plant, path and kind and ends in the hash of the config that made it
    episodes/NAME.npz|json      one EpisodeLog and its metrics (the .json, written last, marks it done)
    episodes/NAME.error.json    a unit that raised: its error (the study goes on; --force retries)
    tables/                     table2 (the paper's layout), full, transfer, training (.md, .csv)
    figures/                    trajectories, error over time, box plots, control-rate densities
    videos/PLANT_PATH.mp4       nominal MPPI beside the first learned controller
    summary.json, report.html   every number, and one page with all of it

The work is a set of *units* (a training, an episode, a video), each a pure function of its
config text and the bytes of the units it needs, returning the bytes of the files it makes; the
driver writes those files atomically. So the same units run in this process, in a process pool or
as Ray tasks on a cluster without a shared file system, and an interrupted study (even by kill -9)
resumes from the units whose files are complete.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path as FilePath

from controllers.registry import CONTROLLERS, LEARNED, NOMINAL, ControllerConfig
from experiments.config import Config, StudyConfig, dumps, loads, with_setting
from experiments.runner import build_parts, build_path, run_config
from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_dir, atomic_path, atomic_write_text, json_dumps
from mjx_vehicle.plants import PLANTS

PHASES = "phases"
"""Evaluation on unseen realisations of δ(t): random phases drawn from the seed."""
PAPER = "paper"
"""Evaluation at the paper's fixed phase of δ(t): the realisation the models were trained under."""
OBSERVER = "dob-mppi"
"""The observer baseline every learned controller is also compared with."""


def episode_name(
    plant: str, path: str, controller: str, seed: int, evaluation: str = PHASES, trained_on: str = ""
) -> str:
    """The one spelling of an episode's name (``episodes/NAME.npz``): the unseen-phase runs keep
    the short name; other evaluations and a model from another path are spelled out."""
    parts = [plant, path, controller]
    if evaluation != PHASES:
        parts.append(slug(evaluation))
    if trained_on and trained_on != path:
        parts.append(f"from-{trained_on}")
    return "_".join(parts) + f"_s{seed}"


def slug(text: str) -> str:
    """A file-name-safe spelling of an evaluation (``mujoco-car:plant.friction=0.65`` → ``plant.friction-0.65``)."""
    text = text.split(":", 1)[-1]
    return "".join(c if c.isalnum() or c in ".-" else "-" for c in text)


def applies(controller: str, plant: str) -> bool:
    """Whether ``controller`` can drive ``plant`` (what its registration ``requires`` the plant offers)."""
    return all(PLANTS.get(plant).offers(r) for r in CONTROLLERS.entry(controller).requires)


def seeds_of(study: StudyConfig, controller: str) -> tuple[int, ...]:
    """The unseen-phase seeds a controller runs: ``reduced_seeds`` for the expensive ones in ``reduced``."""
    return study.reduced_seeds if controller in study.reduced else study.seeds


@dataclass(frozen=True)
class Training:
    """One residual trained on one plant and path (under the paper's phase)."""

    plant: str
    path: str
    kind: str
    key: str  # models/KEY: names plant, path, kind and the hash of the config that affects the model
    config: Config


@dataclass(frozen=True)
class Episode:
    """One closed-loop episode of the study."""

    plant: str
    path: str
    controller: str
    seed: int
    evaluation: str = PHASES  # PHASES, PAPER or a variant "PLANT:section.key=value"
    trained_on: str = ""  # the path the learned model was trained on ("" when none is needed)
    config: Config | None = field(default=None, compare=False)
    training: str = ""  # Training.key this episode needs

    @property
    def name(self) -> str:
        return episode_name(self.plant, self.path, self.controller, self.seed, self.evaluation, self.trained_on)

    @property
    def group(self) -> tuple[str, str, str, str, str]:
        """What the tables aggregate over seeds."""
        return (self.plant, self.path, self.controller, self.evaluation, self.trained_on)


@dataclass(frozen=True)
class Video:
    """Nominal MPPI beside a learned controller, one plant and path, from the paper-phase episodes."""

    plant: str
    path: str
    episodes: tuple[str, ...]
    labels: tuple[str, ...]

    @property
    def name(self) -> str:
        return f"{self.plant}_{self.path}"


@dataclass
class Plan:
    """Every unit of a study, in the order they are listed in the tables."""

    trainings: dict[str, Training]
    episodes: dict[str, Episode]
    videos: dict[str, Video]
    path_configs: dict[str, dict]  # path name → [path] fields (built-in names and CSV stems)


def csv_file(file: str) -> FilePath:
    """A ``study.csv_paths`` entry: relative to the working directory, else to this package (the
    CSV paths that ship with it, ``paths/lane_change.csv``)."""
    here = FilePath(file)
    shipped = FilePath(__file__).parent / file
    return shipped if not here.is_file() and shipped.is_file() else here


def training_key(cfg: Config, plant: str, path: str, kind: str) -> str:
    digest = hashlib.sha256(dumps(cfg).encode()).hexdigest()[:12]
    return f"{plant}_{path}_{kind}-{digest}"


def _with_path(cfg: Config, fields: dict) -> Config:
    return dataclasses.replace(cfg, path=dataclasses.replace(cfg.path, **fields))


def _with_phase(cfg: Config, random: bool) -> Config:
    return dataclasses.replace(cfg, disturbance=dataclasses.replace(cfg.disturbance, random_phase=random))


def _with_controller(cfg: Config, controller: str, model: str = "") -> Config:
    choice = cfg.controller.switch(controller)
    if model:
        choice = dataclasses.replace(choice, options=dataclasses.replace(choice.options, model=model))
    return dataclasses.replace(cfg, controller=choice)


def training_config(base: Config, path_fields: dict, kind: str, seed: int) -> Config:
    """What ``train`` gets for one residual: the plant's config on that path, the paper's phase,
    the training seed; the study and controller sections reset (they do not affect the model)."""
    cfg = _with_phase(_with_path(base, path_fields), random=False)
    return dataclasses.replace(
        cfg, seed=seed, residual=cfg.residual.switch(kind), controller=ControllerConfig(), study=StudyConfig()
    )


def plan(cfg: Config, plant_configs: dict[str, Config]) -> Plan:
    """Expand ``[study]`` into its units (validating it: a learned controller needs its kind in
    ``residuals``, a variant a plant of the study)."""
    study = cfg.study
    for c in study.controllers:
        if c in LEARNED and LEARNED[c] not in study.residuals:
            raise UsageError(f"study.controllers has {c}, which needs study.residuals to include {LEARNED[c]!r}")
    for spec in study.variants:
        if spec.partition(":")[0] not in PLANTS:
            raise UsageError(f"study.variants entry {spec!r} names no registered plant ({', '.join(PLANTS)})")
    path_configs = {p: {"name": p, "file": ""} for p in study.paths}
    for file in study.csv_paths:
        file = str(csv_file(file))
        stem = FilePath(file).stem
        if stem in path_configs:
            raise UsageError(f"study.csv_paths: {file} has the name of another path ({stem})")
        path_configs[stem] = {"name": stem, "file": file}
    learned = [c for c in study.controllers if c in LEARNED]
    trainings: dict[tuple[str, str, str], Training] = {}
    for plant in study.plants:
        for path in study.paths:
            for kind in study.residuals:
                tc = training_config(plant_configs[plant], path_configs[path], kind, study.train_seed)
                trainings[(plant, path, kind)] = Training(plant, path, kind, training_key(tc, plant, path, kind), tc)

    episodes: dict[str, Episode] = {}

    def add(plant: str, path: str, controller: str, seed: int, evaluation: str, trained_on: str = "") -> None:
        base = plant_configs[plant]
        if evaluation not in (PHASES, PAPER):
            base = with_setting(base, evaluation.partition(":")[2])
        ec = _with_controller(_with_phase(_with_path(base, path_configs[path]), evaluation == PHASES), controller)
        ec = dataclasses.replace(ec, seed=seed)
        key = ""
        if controller in LEARNED:
            training = trainings[(plant, trained_on or path, LEARNED[controller])]
            key, trained_on = training.key, trained_on or path
            ec = _with_controller(ec, controller, model=f"models/{key}/model.pt")
        ep = Episode(plant, path, controller, seed, evaluation, trained_on, ec, key)
        episodes[ep.name] = ep

    for plant in study.plants:
        usable = [c for c in study.controllers if applies(c, plant)]
        for path in study.paths:
            for c in usable:
                for s in seeds_of(study, c):
                    add(plant, path, c, s, PHASES)
            for c in (c for c in usable if c not in study.reduced):
                for s in study.paper_seeds:
                    add(plant, path, c, s, PAPER)
        if study.transfer:
            for path in path_configs:
                if path not in study.paths:  # a CSV path: the baselines on it too
                    for c in (c for c in usable if c not in study.reduced and c not in LEARNED):
                        for s in study.paper_seeds:
                            add(plant, path, c, s, PAPER)
                for c in (c for c in usable if c in LEARNED):
                    for trained_on in (p for p in study.paths if p != path):
                        for s in study.paper_seeds:
                            add(plant, path, c, s, PAPER, trained_on)
        for spec in (v for v in study.variants if v.partition(":")[0] == plant):
            for path in study.paths:
                for c in (c for c in usable if c not in study.reduced):
                    for s in study.paper_seeds:
                        add(plant, path, c, s, spec)

    videos: dict[str, Video] = {}
    if study.videos and learned and study.paper_seeds:
        for plant in study.plants:  # a plant with no scene is drawn with the MuJoCo car (pose_stand_in)
            for path in study.paths:
                names = tuple(episode_name(plant, path, c, study.paper_seeds[0], PAPER) for c in (NOMINAL, learned[0]))
                if all(n in episodes for n in names):
                    v = Video(plant, path, names, (NOMINAL, learned[0]))
                    videos[v.name] = v
    return Plan({t.key: t for t in trainings.values()}, episodes, videos, path_configs)


# ----------------------------------------------------------------------------- the units


def _error(exc: BaseException) -> dict[str, bytes]:
    message = f"{type(exc).__name__}: {exc}".strip()
    detail = traceback.format_exc(limit=6)
    return {"error.json": json_dumps({"error": " ".join(message.split())[:500], "traceback": detail}).encode()}


def train_unit(cfg_text: str, progress: bool = False) -> dict[str, bytes]:
    """Train one residual; the files of its model directory (or ``error.json``). ``progress``:
    its epochs as a progress bar (a study in one process on a terminal)."""
    from experiments.train import write_training

    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = FilePath(tmp) / "model"
            write_training(loads(cfg_text), out, progress=progress)
            return {f.name: f.read_bytes() for f in sorted(out.iterdir())}
    except Exception as exc:  # recorded; the study goes on
        return _error(exc)


def episode_unit(cfg_text: str, model: bytes | None = None) -> dict[str, bytes]:
    """Run one episode (with the checkpoint bytes of its model, if it needs one); ``episode.npz``
    and ``metrics.json`` (or ``error.json``)."""
    try:
        cfg = loads(cfg_text)
        with tempfile.TemporaryDirectory() as tmp:
            if model is not None:
                (FilePath(tmp) / "model.pt").write_bytes(model)
                cfg = _with_controller(cfg, cfg.controller.name, model=str(FilePath(tmp) / "model.pt"))
            log, metrics = run_config(cfg, record_horizon=False)
            npz = FilePath(tmp) / "episode.npz"
            log.save(npz)
            return {"episode.npz": npz.read_bytes(), "metrics.json": json_dumps(metrics).encode()}
    except Exception as exc:
        return _error(exc)


def video_unit(cfg_text: str, logs: dict[str, bytes]) -> dict[str, bytes]:
    """Render the episodes ``logs`` (label → ``episode.npz`` bytes) side by side; ``video.mp4``.
    The GL backend is ``MUJOCO_GL`` as this process imported MuJoCo (the CLI sets it before
    anything imports MuJoCo; workers inherit it, Ray workers through the runtime environment)."""
    try:
        from experiments.runner import build_world
        from mjx_vehicle.episode import EpisodeLog
        from mjx_vehicle.render import render_side_by_side

        cfg = loads(cfg_text)
        world = build_world(cfg)
        with tempfile.TemporaryDirectory() as tmp:
            loaded = {}
            for label, data in logs.items():
                (FilePath(tmp) / f"{label}.npz").write_bytes(data)
                loaded[label] = EpisodeLog.load(FilePath(tmp) / f"{label}.npz")
            if world.plant.renderable is not None:
                model = world.plant.renderable[0]
            else:  # a plant with no scene (the kinematic bicycle): the MuJoCo car posed at each state
                model = pose_stand_in(cfg, loaded)
            out = FilePath(tmp) / "video.mp4"
            render_side_by_side(model, loaded, world.path, out, cfg.render)
            return {"video.mp4": out.read_bytes()}
    except Exception as exc:
        return _error(exc)


def pose_stand_in(cfg: Config, logs: dict) -> object:
    """Draw episodes of a plant that has no scene with the default MuJoCo car: each log gains the
    car's ``qpos`` posed at every logged state (rear axle at x, y; yaw θ; steering δ, clamped to
    the car's lock). Returns the car's MjModel."""
    import numpy as np

    from mjx_vehicle.disturbance import Disturbance

    car = PLANTS.get("mujoco-car")(cfg.vehicle, Disturbance(enabled=False), None)
    for log in logs.values():
        poses = []
        for state in log.state:
            car.physics.reset(np.asarray(state, dtype=float))
            poses.append(np.array(car.physics.bound("qpos")[0]))
        log.extras["qpos"] = np.stack(poses)
    return car.renderable[0]


# ----------------------------------------------------------------------------- the driver


def _prepare(cfg: Config, plant_configs: dict[str, Config], out: FilePath, force: bool) -> None:
    """Create the study directory, or check that the one there holds this very study (``force``:
    remove the study there and start over)."""
    texts = {FilePath("config.toml"): dumps(cfg)}
    texts.update({FilePath("configs") / f"{p}.toml": dumps(c) for p, c in plant_configs.items()})
    saved = out / "config.toml"
    if out.exists() and any(out.iterdir()) and not saved.exists():
        raise UsageError(f"--out {out} exists, is not empty and holds no study; choose a new directory")
    if saved.exists() and force:
        shutil.rmtree(out)
    elif saved.exists():
        if any(not (out / f).is_file() or (out / f).read_text() != text for f, text in texts.items()):
            raise UsageError(
                f"{out} holds a study with a different config; resume with the same options, "
                "use --force to start over, or use a new --out"
            )
    for sub in ("episodes", "tables", "figures", "configs", "videos"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    for f, text in sorted(texts.items(), key=lambda item: item[0].name == "config.toml"):  # config.toml last
        if not (out / f).exists():
            atomic_write_text(out / f, text)


class Store:
    """Where each unit's files live, and whether a unit is done (its last file exists)."""

    def __init__(self, out: FilePath, models: FilePath):
        self.out, self.models = out, models

    def model_dir(self, key: str) -> FilePath:
        return self.models / key

    def done(self, kind: str, name: str) -> bool:
        return (
            self.error(kind, name) is not None
            or {
                "train": lambda: (self.model_dir(name) / "model.pt").is_file(),
                "episode": lambda: (
                    (self.out / "episodes" / f"{name}.json").is_file()
                    and (self.out / "episodes" / f"{name}.npz").is_file()
                ),
                "video": lambda: (self.out / "videos" / f"{name}.mp4").is_file(),
            }[kind]()
        )

    def error_file(self, kind: str, name: str) -> FilePath:
        folder = {"train": self.models, "episode": self.out / "episodes", "video": self.out / "videos"}[kind]
        return folder / f"{name}.error.json"

    def error(self, kind: str, name: str) -> str | None:
        f = self.error_file(kind, name)
        return json.loads(f.read_text())["error"] if f.is_file() else None

    def write(self, kind: str, name: str, files: dict[str, bytes]) -> None:
        if "error.json" in files:
            with atomic_path(self.error_file(kind, name)) as tmp:
                tmp.write_bytes(files["error.json"])
        elif kind == "train":
            with atomic_dir(self.model_dir(name)) as tmp:
                for fname, data in files.items():
                    (tmp / fname).write_bytes(data)
        elif kind == "episode":
            folder = self.out / "episodes"
            with atomic_path(folder / f"{name}.npz") as tmp:
                tmp.write_bytes(files["episode.npz"])
            with atomic_path(folder / f"{name}.json") as tmp:  # last: marks the episode done
                tmp.write_bytes(files["metrics.json"])
        else:
            with atomic_path(self.out / "videos" / f"{name}.mp4") as tmp:
                tmp.write_bytes(files["video.mp4"])

    def metrics(self, name: str) -> dict | None:
        f = self.out / "episodes" / f"{name}.json"
        return json.loads(f.read_text()) if f.is_file() else None


@dataclass
class Unit:
    kind: str  # train | episode | video
    name: str
    needs: tuple[tuple[str, str], ...]  # (kind, name) of the units whose files it reads
    task: Callable[[], tuple[Callable, tuple]]  # → (function, arguments), called once its needs are done


def _units(plan_: Plan, store: Store, plant_configs: dict[str, Config], epochs_bar: bool = False) -> list[Unit]:
    units = [
        Unit("train", k, (), lambda t=t: (train_unit, (dumps(t.config), epochs_bar)))
        for k, t in plan_.trainings.items()
    ]
    for name, ep in plan_.episodes.items():
        needs = (("train", ep.training),) if ep.training else ()

        def task(ep=ep):
            model = (store.model_dir(ep.training) / "model.pt").read_bytes() if ep.training else None
            return episode_unit, (dumps(ep.config), model)

        units.append(Unit("episode", name, needs, task))
    for name, v in plan_.videos.items():

        def vtask(v=v):
            cfg = _with_path(plant_configs[v.plant], plan_.path_configs[v.path])
            logs = {
                label: (store.out / "episodes" / f"{e}.npz").read_bytes()
                for label, e in zip(v.labels, v.episodes, strict=True)
            }
            return video_unit, (dumps(cfg), logs)

        units.append(Unit("video", name, tuple(("episode", e) for e in v.episodes), vtask))
    return units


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
    if unit.kind == "episode":
        m = store.metrics(unit.name)
        return f"x {m['rmse_x']:.3f} y {m['rmse_y']:.3f} yaw {m['rmse_yaw']:.3f}" + (
            f" FAILED ({m['failure_reason']})" if m["failed"] else ""
        )
    return "done"


def execute(units: list[Unit], store: Store, executor) -> None:
    """Run every unit not yet done, each once the units it needs are done; a unit whose need failed
    is recorded as failed without running."""
    by_key = {(u.kind, u.name): u for u in units}
    pending = {key: u for key, u in by_key.items() if not store.done(*key)}
    progress = Progress(len(units), len(units) - len(pending))
    running: dict = {}
    try:
        while pending or running:
            for key, unit in list(pending.items()):
                if len(running) >= executor.slots:
                    break
                if any(n in pending or n in running.values() for n in unit.needs):
                    continue
                del pending[key]
                broken = [f"{k} {n}" for k, n in unit.needs if store.error(k, n) is not None]
                if broken:
                    message = f"needs {', '.join(broken)}, which failed"
                    store.write(unit.kind, unit.name, {"error.json": json_dumps({"error": message}).encode()})
                    progress.finished(unit, _note(store, unit))
                    continue
                fn, args = unit.task()
                running[executor.submit(fn, *args)] = key
            if not running:
                continue
            job = executor.wait_one(list(running))
            unit = by_key[running.pop(job)]
            try:
                files = job.result()
            except Exception as exc:  # the executor itself failed (a worker died): recorded too
                files = _error(exc)
            store.write(unit.kind, unit.name, files)
            progress.finished(unit, _note(store, unit))
    finally:
        progress.close()
        executor.shutdown()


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
    from experiments.executors import make_executor
    from experiments.report import write_outputs

    out = FilePath(out)
    plant_configs = plant_configs or {p: dataclasses.replace(cfg, plant=cfg.plant.switch(p)) for p in cfg.study.plants}
    plan_ = plan(cfg, plant_configs)
    for ep in plan_.episodes.values():  # validate every part before anything runs or is written
        if not ep.training:
            build_parts(ep.config)
        else:
            build_path(ep.config)
    for path in plan_.path_configs.values():
        build_path(_with_path(cfg, path))
    pool = make_executor(executor, workers, ray_address)
    _prepare(cfg, plant_configs, out, force)
    store = Store(out, FilePath(models) if models else out / "models")
    store.models.mkdir(parents=True, exist_ok=True)
    epochs_bar = executor == "local" and workers == 1 and sys.stderr.isatty()  # one process: bars nest cleanly
    units = _units(plan_, store, plant_configs, epochs_bar)
    done = sum(store.done(u.kind, u.name) for u in units)
    if done:
        print(f"resuming: {done}/{len(units)} units already done", file=sys.stderr)
    execute(units, store, pool)
    return write_outputs(cfg, plan_, store, plant_configs)
