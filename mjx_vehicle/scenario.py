"""A plant's scenarios: named config overlays, one TOML file each.

A scenario file holds config sections as a config file does (``[plant]``, ``[disturbance]``,
``[path]``, …: applied beneath the user's own settings) and two keys of its own:

- ``doc`` (top level): what the scenario is, in one line (``mjx-vehicle list`` shows it);
- ``[plant] name``: the plant it is for. A scenario of another plant than the one chosen is refused.

A plant's own scenarios are the files of its folder (``mjx_vehicle/plants/scenarios/PLANT/NAME.toml``;
the scenario's name is the file's stem). A user's file is named by its path
(``--scenario my/file.toml``: a name that ends in ``.toml``, relative to the working directory).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from mjx_vehicle.errors import UsageError

SUFFIX = ".toml"


def is_scenario_file(name: str) -> bool:
    """Whether a scenario name is a file's path (it ends in ``.toml``)."""
    return name.endswith(SUFFIX)


@dataclass(frozen=True)
class Scenario:
    """One scenario.

    Attributes:
        name: the scenario's name (its file's stem), or a user's file's path as it was given.
        overlay: the config overlay (nested dicts, as TOML), without ``doc`` and ``[plant] name``.
        doc: one line on what it is.
        plant: the plant it is for ("": not said).
        file: the file it was read from (None: no file).
    """

    name: str
    overlay: dict = field(default_factory=dict)
    doc: str = ""
    plant: str = ""
    file: Path | None = None

    def settings(self) -> list[str]:
        """The overlay's keys as ``section.key=value``, in the file's order."""

        def flat(table: dict, prefix: str) -> list[str]:
            out = []
            for key, value in table.items():
                if isinstance(value, dict):
                    out += flat(value, f"{prefix}{key}.")
                else:
                    out.append(f"{prefix}{key}={value}")
            return out

        return flat(self.overlay, "")


def read_scenario(file: str | Path, name: str = "") -> Scenario:
    """The scenario in ``file``, named ``name`` (default: the path as given).

    Raises:
        UsageError: one line, when the file is missing, is not TOML, or its ``doc``, ``plant`` or
            ``scenario`` keys are wrong.
    """
    name = name or str(file)
    path = Path(file)
    where = f"scenario file {name}"
    if not path.is_file():
        raise UsageError(f"{where} not found")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"cannot parse {where}: {' '.join(str(exc).split())}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"cannot read {where}: {' '.join(str(exc).split())}") from None
    doc = data.pop("doc", "")
    if not isinstance(doc, str):
        raise UsageError(f"{where}: doc must be a string, got {type(doc).__name__}")
    if "scenario" in data:
        raise UsageError(f"{where}: a scenario cannot name a scenario (key scenario)")
    table = data.get("plant", {})
    if not isinstance(table, dict):
        raise UsageError(f'{where}: plant must be a table ([plant] name = "…"), got {type(table).__name__}')
    plant = table.get("name", "")
    if not isinstance(plant, str):
        raise UsageError(f"{where}: plant.name must be a plant's name (str), got {type(plant).__name__}")
    rest = {k: v for k, v in table.items() if k != "name"}
    overlay = {k: (rest if k == "plant" else v) for k, v in data.items() if k != "plant" or rest}
    return Scenario(name, overlay, " ".join(doc.split()), plant, path)


def scenario_folder(folder: Path) -> dict[str, Scenario]:
    """The scenarios of a folder's ``*.toml`` files by name (the file's stem), sorted."""
    files = sorted(Path(folder).glob(f"*{SUFFIX}"), key=lambda file: file.stem)
    return {file.stem: read_scenario(file, file.stem) for file in files}
