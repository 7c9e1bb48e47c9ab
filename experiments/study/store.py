"""The study directory: created (or checked to hold this very study), and where each unit's files
live and whether a unit is done (its last file exists; every file is written atomically)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path as FilePath

from experiments.config import Config, dumps
from mjx_vehicle.errors import UsageError
from mjx_vehicle.io import atomic_dir, atomic_path, atomic_write_text


def prepare(cfg: Config, plant_configs: dict[str, Config], out: FilePath, force: bool) -> None:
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
