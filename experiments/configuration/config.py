"""Typed, validated configuration: defaults ← preset ← config files ← ``--set`` ← CLI flags.

Every section is a frozen dataclass owned by the part that reads it; :class:`Config` composes
them. ``[plant]``, ``[controller]`` and ``[residual]`` are :class:`~mjx_vehicle.registry.Choice`
sections: they name a registry entry and hold that entry's own options, written flat beside the
name. Unknown keys, wrong types and out-of-range values raise :class:`UsageError` naming the key
(and, for a choice section, the entry it is unknown to).
"""

from __future__ import annotations

import dataclasses
import sys
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path as FilePath

import tomli_w

from controllers.cost import CostWeights
from controllers.guard import GuardConfig
from controllers.mppi import MPPIConfig
from controllers.observers import ObserverConfig
from controllers.registry import ControllerConfig
from controllers.residuals import ResidualConfig
from controllers.trainer import TrainingConfig
from experiments.configuration.devices import check_device, check_threads
from experiments.configuration.study import SCENARIO_SEP, StudyConfig, plant_of  # noqa: F401  (re-exported)
from experiments.learning.collection import CollectionConfig
from mjx_vehicle.conditions import ConditionConfig
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.episode import EpisodeConfig
from mjx_vehicle.errors import UsageError
from mjx_vehicle.plants import PLANTS, PlantConfig
from mjx_vehicle.registry import Choice
from mjx_vehicle.render import RenderConfig

PRESET_DIR = FilePath(__file__).parents[1] / "configs"


@dataclass(frozen=True)
class PathConfig:
    """Section ``[path]``: a registered path ``name``, or a CSV ``file`` (``t,x,y``) when not "";
    ``speed_scale`` drives it that many times faster (speeds × s, accelerations × s²)."""

    name: str = "figure8"
    file: str = ""
    speed_scale: float = 1.0

    def __post_init__(self):
        if not self.speed_scale > 0:
            raise UsageError(f"path.speed_scale must be > 0, got {self.speed_scale}")


@dataclass(frozen=True)
class Config:
    """The whole resolved configuration of a run (saved as ``config.toml`` next to its results).

    Attributes:
        duration: simulated time of an episode (s).
        scenario: the plant's named scenario applied beneath the user's keys ("" or absent: the
            plant's default; ``mjx-vehicle list`` shows each plant's), or a scenario file
            (``FILE.toml``, relative to the working directory); the resolved config records the one
            applied (a file: its path as given).
        seed: seeds the controller's noise and the plant.
        threads: torch intra-op threads per process (1 is fastest for K ≤ 10⁴ here; more than
            the machine's cores warns at load).
    """

    duration: float = 30.0
    scenario: str = ""
    seed: int = 0
    threads: int = 1
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    disturbance: Disturbance = field(default_factory=Disturbance)
    mppi: MPPIConfig = field(default_factory=MPPIConfig)
    cost: CostWeights = field(default_factory=CostWeights)
    residual: ResidualConfig = field(default_factory=ResidualConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    collection: CollectionConfig = field(default_factory=CollectionConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    path: PathConfig = field(default_factory=PathConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    guard: GuardConfig = field(default_factory=GuardConfig)
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    study: StudyConfig = field(default_factory=StudyConfig)
    condition: ConditionConfig = field(default_factory=ConditionConfig)

    def __post_init__(self):
        if not self.duration > 0:
            raise UsageError(f"duration must be > 0, got {self.duration}")
        if self.seed < 0:
            raise UsageError(f"seed must be ≥ 0, got {self.seed}")
        if not 1 <= self.threads <= 2**31 - 1:  # torch.set_num_threads takes a C int
            raise UsageError(f"threads must be in [1, 2147483647], got {self.threads}")


MOVED = {f"training.{f.name}": f"collection.{f.name}" for f in dataclasses.fields(CollectionConfig)}
"""Keys that have moved to another section: the old spelling is refused with the new one named."""


# ----------------------------------------------------------------------------- building from dicts


def _describe(value) -> str:
    return f"{type(value).__name__} {value!r}"


def _convert(value, hint, key: str):
    """Check ``value`` (from TOML) against the annotation ``hint``; return it in the field's type."""
    origin = typing.get_origin(hint)
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise UsageError(f"config key {key}: expected true or false, got {_describe(value)}")
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            if not -(2**63) <= value < 2**63:  # TOML integers are 64-bit (tomllib reads any size)
                raise UsageError(f"config key {key}: {value} is out of the 64-bit integer range")
            return value
        raise UsageError(f"config key {key}: expected an integer, got {_describe(value)}")
    if hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            if not abs(value) <= sys.float_info.max:  # nan, ±inf, an integer too big for a float
                raise UsageError(f"config key {key}: expected a finite number, got {value!r:.40}")
            return float(value)
        raise UsageError(f"config key {key}: expected a number, got {_describe(value)}")
    if hint is str:
        if isinstance(value, str):
            return value
        raise UsageError(f"config key {key}: expected a string, got {_describe(value)}")
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            raise UsageError(f"config key {key}: expected a list, got {_describe(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise UsageError(f"config key {key}: expected a list of {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    raise TypeError(f"unsupported config annotation {hint!r} for {key}")  # a programming error


def _build_choice(cls: type[Choice], data: dict, prefix: str) -> Choice:
    """A choice section: the selector picks the registry entry, whose options dataclass takes the rest."""
    key = cls.selector
    default = next(f.default for f in dataclasses.fields(cls) if f.name == "name")
    name = _convert(data.get(key, default), str, prefix + key)
    entry = cls.registry.entry(name)
    rest = {k: v for k, v in data.items() if k != key}
    owner = f"{cls.registry.kind} {name}"
    if entry.options is None:
        if rest:
            raise UsageError(f"unknown config key {prefix}{sorted(rest)[0]}: {owner} has no options")
        return cls(name=name)
    return cls(name=name, options=_build(entry.options, rest, prefix, owner))


def _build(cls, data: dict, prefix: str = "", owner: str = ""):
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown and prefix + unknown[0] in MOVED:
        raise UsageError(f"config key {prefix}{unknown[0]} has moved: it is {MOVED[prefix + unknown[0]]} now")
    if unknown:
        if owner:
            where = f"for {owner} (its keys: {', '.join(fields)})"
        else:
            section = f"section [{prefix.rstrip('.')}]" if prefix else "the top level"
            where = f"(known in {section}: {', '.join(fields)})"
        raise UsageError(f"unknown config key {prefix}{unknown[0]} {where}")
    kwargs = {}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            if not isinstance(value, dict):
                raise UsageError(f"config key {prefix}{name} must be a table [{prefix}{name}], got {_describe(value)}")
            builder = _build_choice if issubclass(hint, Choice) else _build
            kwargs[name] = builder(hint, value, f"{prefix}{name}.")
        else:
            if isinstance(value, dict):
                raise UsageError(f"config key {prefix}{name} is a value, not a table")
            kwargs[name] = _convert(value, hint, prefix + name)
    return cls(**kwargs)


def _merge(base: dict, update: dict) -> dict:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def read_toml(file: str | FilePath) -> dict:
    file = FilePath(file)
    if not file.is_file():
        raise UsageError(f"config file not found: {file}")
    try:
        return tomllib.loads(file.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"cannot parse {file}: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"cannot read {file}: {exc}") from None


def presets() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml"))


def parse_override(text: str) -> dict:
    """``"section.key=value"`` → ``{"section": {"key": value}}``; value is a TOML literal, or a
    bare string when it does not parse as one (``--set plant.name=kinematic``)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise UsageError(f"--set expects section.key=value, got {text!r}")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError as exc:
        if raw.strip()[:1] in ("[", "{", '"', "'"):  # meant as a TOML list, table or string, and malformed
            raise UsageError(f"--set {key}: {raw.strip()!r} is not a TOML value ({exc})") from None
        value = raw.strip()
    out: dict = value
    for part in reversed(key.split(".")):
        out = {part: out}
    return out


def load_config(
    preset: str = "quick",
    files: typing.Sequence[str] = (),
    overrides: typing.Sequence[str] = (),
    flags: dict | None = None,
    plant: str | None = None,
) -> Config:
    """Resolve a :class:`Config`: defaults ← preset ← the plant's scenario (``scenario``, else its
    default) ← files ← overrides ← flags.

    Args:
        preset: a name from :func:`presets`.
        files: TOML files applied in order.
        overrides: ``section.key=value`` strings applied after the files.
        flags: a nested dict from CLI flags (``{"path": {"name": "sine"}}``), applied last.
        plant: resolve for this plant instead (a study resolves once per plant): the user's
            ``[plant]`` keys that this plant does not have are left out.
    """
    if preset not in presets():
        raise UsageError(f"unknown preset {preset!r}; known: {', '.join(presets())}")
    base = read_toml(PRESET_DIR / f"{preset}.toml")
    user: dict = {}
    for file in files:
        user = _merge(user, read_toml(file))
    for text in overrides:
        user = _merge(user, parse_override(text))
    user = _merge(user, flags or {})
    if plant is not None:
        options = PLANTS.entry(plant).options
        keys = {f.name for f in dataclasses.fields(options)} if options is not None else set()
        mine = user.get("plant", {}) if isinstance(user.get("plant"), dict) else {}
        user = {**user, "plant": {**{k: v for k, v in mine.items() if k in keys}, "name": plant}}
    name, overlay = plant_scenario(_merge(base, user))
    cfg = with_known_limits(_build(Config, _merge(_merge(_merge(base, overlay), user), {"scenario": name})))
    check_device(cfg.mppi.device)
    check_threads(cfg.threads)
    return cfg


def with_known_limits(cfg: Config) -> Config:
    """``cfg`` with ``[vehicle]`` tightened to the plant's own bounds (its options' ``limits()``,
    e.g. the MuJoCo car's power-steering rate): ``[vehicle]`` is what every controller's bicycle,
    the trainer and the plant's command clip read, so each controller is given the same known
    facts of the plant (a config that asks for less keeps its own)."""
    limits = getattr(cfg.plant.options, "limits", None)
    if limits is None:
        return cfg
    tighter = {key: min(getattr(cfg.vehicle, key), value) for key, value in limits().items()}
    return dataclasses.replace(cfg, vehicle=dataclasses.replace(cfg.vehicle, **tighter)) if tighter else cfg


def plant_scenario(data: dict) -> tuple[str, dict]:
    """The chosen plant's scenario named by ``data["scenario"]`` (or its default): its name and
    config overlay, applied beneath the user's settings so that ``run --plant NAME`` with no other
    flags gets it; ("", {}) for an unknown plant (the build then reports it).

    A name that ends in ``.toml`` is a scenario file (relative to the working directory), recorded
    as the path given; a file for another plant, a missing or a malformed one is a UsageError."""
    plant = data.get("plant", {})
    name = plant.get("name", PlantConfig.name) if isinstance(plant, dict) else None
    scenario = data.get("scenario", "")
    if not isinstance(scenario, str):
        raise UsageError(f"config key scenario must be a name or a FILE.toml (str), got {_describe(scenario)}")
    if not (isinstance(name, str) and name in PLANTS):
        return "", {}
    chosen = PLANTS.entry(name).scenario(scenario)
    return chosen.name, chosen.overlay


def to_dict(cfg) -> dict:
    """Nested plain dict of a config, scalars before tables (TOML needs that order); a choice
    section is its selector followed by its entry's options."""
    if isinstance(cfg, Choice):
        return {cfg.selector: cfg.name, **(to_dict(cfg.options) if cfg.options is not None else {})}
    scalars, tables = {}, {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            tables[f.name] = to_dict(value)
        else:
            scalars[f.name] = list(value) if isinstance(value, tuple) else value
    return {**scalars, **tables}


def dumps(cfg: Config) -> str:
    return tomli_w.dumps(to_dict(cfg))


def loads(text: str) -> Config:
    """Parse a resolved ``config.toml`` (as written by :func:`dumps`) back into a Config."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"cannot parse config: {exc}") from None
    return _build(Config, data)


def with_setting(cfg: Config, text: str) -> Config:
    """``cfg`` with one ``section.key=value`` setting changed (as ``--set`` would), validated."""
    return _build(Config, _merge(to_dict(cfg), parse_override(text)))
