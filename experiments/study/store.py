"""The study directory: created (or checked to hold this very study), and where each unit's files
live and whether a unit is done (its last file exists; every file is written atomically)."""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path as FilePath

from experiments.configuration.config import Config, dumps
from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_dir, atomic_path, atomic_write_text


def prepare(cfg: Config, plant_configs: dict[str, Config], out: FilePath, force: bool) -> None:
    """Create the study directory, or check that the one there holds this very study (``force``:
    remove the study there and start over)."""
    texts = {FilePath("config.toml"): dumps(cfg)}
    texts.update({FilePath("configs") / f"{p}.toml": dumps(c) for p, c in plant_configs.items()})
    saved = out / "config.toml"
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file, not a directory")
    if out.exists() and any(out.iterdir()) and not saved.exists():
        raise UsageError(f"--out {out} exists, is not empty and holds no study; choose a new directory")
    if saved.exists() and force:
        shutil.rmtree(out) if out.is_dir() else out.unlink()
    elif saved.exists():
        if any(_read(out / f) != text for f, text in texts.items()):
            raise UsageError(
                f"{out} holds a study with a different config; resume with the same options, "
                "use --force to start over, or use a new --out"
            )
    subs = ("episodes", "tables", "figures", "configs", "videos", "decompositions", "floor")
    blocked = [sub for sub in subs if (out / sub).exists() and not (out / sub).is_dir()]
    if blocked:  # checked before anything is written
        raise UsageError(f"{out} is damaged: {', '.join(blocked)} should be folders; use --force to start over")
    for sub in subs:
        (out / sub).mkdir(parents=True, exist_ok=True)
    for f, text in sorted(texts.items(), key=lambda item: item[0].name == "config.toml"):  # config.toml last
        if not (out / f).exists():
            atomic_write_text(out / f, text)


def _read(file: FilePath) -> str | None:
    """The text of ``file``, or None when it is missing, not a file or not UTF-8."""
    try:
        return file.read_text() if file.is_file() else None
    except (OSError, UnicodeDecodeError):
        return None


def _json(file: FilePath) -> object | None:
    """The JSON in ``file``, or None when it is missing or damaged."""
    text = _read(file)
    try:
        return json.loads(text) if text is not None else None
    except ValueError:
        return None


EPISODE_KEYS = ("failed", "failure_reason", "lost", "condition", "rmse_x", "rmse_y", "rmse_yaw", "rmse_position")
"""What a finished episode's metrics file must hold (the tables, the comparisons and the progress
lines read them; the rest of its record: :meth:`~experiments.study.vocabulary.Episode.record`)."""
RUNS = {"episode": "episodes", "floor": "floor"}
"""The units that are closed-loop runs, and their folders: the study's episodes, and the floor
(:class:`~experiments.study.vocabulary.Floor`, where ``mjx-vehicle floor`` finds them too)."""
TRAINING_KEYS = ("rounds", "held_out", "wall_s")
SECONDS = "seconds"
"""The key of a unit's own wall time (s) among the files it returns: logged, written as no file."""
TIMINGS = "timings.jsonl"
"""Each finished unit's wall time, one JSON line per unit run (``{kind, name, seconds}``; a resumed
unit appends another): timings, which no table reads, so that the tables are functions of the
config and the seeds."""


class Store:
    """Where each unit's files live, and whether a unit is done: its last file exists and is whole.

    A damaged file of a finished unit (truncated or foreign JSON, an empty ``.npz``, a model folder
    that lost its ``model.pt``) makes the unit not done, so a resumed study computes it again and
    replaces its files; a damaged ``.error.json`` is no record of an error.
    """

    def __init__(self, out: FilePath, models: FilePath):
        self.out, self.models = out, models

    def model_dir(self, key: str) -> FilePath:
        return self.models / key

    def done(self, kind: str, name: str) -> bool:
        if self.error(kind, name) is not None:
            return True
        if kind == "train":
            report = _json(self.model_dir(name) / "training.json")
            whole = isinstance(report, dict) and all(k in report for k in TRAINING_KEYS)
            return whole and (self.model_dir(name) / "model.pt").is_file()
        if kind in RUNS:
            npz = self.out / RUNS[kind] / f"{name}.npz"
            return self.metrics(name, kind) is not None and npz.is_file() and zipfile.is_zipfile(npz)
        if kind == "decomposition":
            return self.decomposition(name) is not None
        video = self.out / "videos" / f"{name}.mp4"
        return video.is_file() and video.stat().st_size > 0

    def error_file(self, kind: str, name: str) -> FilePath:
        folder = {
            "train": self.models,
            "episode": self.out / "episodes",
            "floor": self.out / "floor",
            "video": self.out / "videos",
            "decomposition": self.out / "decompositions",
        }[kind]
        return folder / f"{name}.error.json"

    def error(self, kind: str, name: str) -> str | None:
        record = _json(self.error_file(kind, name))
        return record["error"] if isinstance(record, dict) and isinstance(record.get("error"), str) else None

    def write(self, kind: str, name: str, files: dict[str, bytes]) -> None:
        files = dict(files)
        seconds = files.pop(SECONDS, None)
        if seconds is not None:  # the unit's wall time: a timing, kept apart from the results
            with open(self.out / TIMINGS, "a") as log:
                log.write(json.dumps({"kind": kind, "name": name, "seconds": float(seconds)}) + "\n")
        if "error.json" in files:
            with atomic_path(self.error_file(kind, name)) as tmp:
                tmp.write_bytes(files["error.json"])
            return
        self.error_file(kind, name).unlink(missing_ok=True)  # a damaged record the unit has now replaced
        if kind == "train":
            if self.model_dir(name).exists():  # a damaged model folder, replaced whole
                shutil.rmtree(self.model_dir(name)) if self.model_dir(name).is_dir() else self.model_dir(name).unlink()
            with atomic_dir(self.model_dir(name)) as tmp:
                for fname, data in files.items():
                    (tmp / fname).write_bytes(data)
        elif kind in RUNS:
            folder = self.out / RUNS[kind]
            with atomic_path(folder / f"{name}.npz") as tmp:
                tmp.write_bytes(files["episode.npz"])
            with atomic_path(folder / f"{name}.json") as tmp:  # last: marks the episode done
                tmp.write_bytes(files["metrics.json"])
        elif kind == "decomposition":
            (self.out / "decompositions").mkdir(exist_ok=True)
            with atomic_path(self.out / "decompositions" / f"{name}.json") as tmp:
                tmp.write_bytes(files["decomposition.json"])
        else:
            with atomic_path(self.out / "videos" / f"{name}.mp4") as tmp:
                tmp.write_bytes(files["video.mp4"])

    def training(self, key: str) -> dict | None:
        """A finished training's ``training.json``, or None."""
        report = _json(self.model_dir(key) / "training.json")
        return report if isinstance(report, dict) else None

    def seconds(self) -> dict[tuple[str, str], float]:
        """(kind, name) → the wall time of its last run, from :data:`TIMINGS` (damaged lines skipped)."""
        out: dict[tuple[str, str], float] = {}
        text = _read(self.out / TIMINGS) or ""
        for line in text.splitlines():
            try:
                r = json.loads(line)
                out[(r["kind"], r["name"])] = float(r["seconds"])
            except (ValueError, KeyError, TypeError):
                continue
        return out

    def decomposition(self, name: str) -> dict | None:
        """A finished decomposition (``decompositions/NAME.json``), or None."""
        d = _json(self.out / "decompositions" / f"{name}.json")
        return d if isinstance(d, dict) and "state_share" in d and "clock_share" in d else None

    def metrics(self, name: str, kind: str = "episode") -> dict | None:
        """A finished episode's metrics (``kind`` ``floor``: a floor run's), or None when it has
        none (or they are damaged)."""
        m = _json(self.out / RUNS[kind] / f"{name}.json")
        return m if isinstance(m, dict) and all(k in m for k in EPISODE_KEYS) else None
