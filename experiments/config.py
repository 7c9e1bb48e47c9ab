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
from controllers.transitions import TRAINING_SEEDS
from experiments.devices import check_device
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.episode import EpisodeConfig
from mjx_vehicle.errors import UsageError
from mjx_vehicle.plants import PLANTS, PlantConfig
from mjx_vehicle.registry import Choice
from mjx_vehicle.render import RenderConfig

PRESET_DIR = FilePath(__file__).parent / "configs"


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
class StudyConfig:
    """Section ``[study]``: what ``mjx-vehicle study`` trains and crosses.

    For every plant × path × residual kind in ``residuals`` it trains one model under the transfer
    protocol (``training.protocol``; random phases of δ(t) from training seeds, training seed
    ``train_seed``), and on the plants in ``paper_protocol`` a second one under the paper's
    protocol (trained under the paper's fixed phase); then it runs every controller on every plant
    and path under these evaluations:

    - ``seeds``: unseen realisations of δ(t) — seed s draws a random phase for each component
      (``disturbance.random_phase``) and seeds the controller; the main table's rows (learned
      controllers with the transfer model, and on ``paper_protocol`` plants also with the paper
      model, tagged ``paper-model``: the paper's method off its phase);
    - ``paper_seeds``: the paper's fixed phase (empty: none) on ``paper_protocol`` plants: the
      realisation the paper model was trained under (the paper's protocol, Table II); on the
      other plants the paper's phase is one more phase the transfer model never saw, run at
      ``other_seeds`` (and not at all when ``paper_seeds`` is empty);
    - ``transfer``: each learned controller on the study's other paths and on the ``csv_paths``
      (models trained on one path, run on another, at the paper's phase and ``other_seeds``);
    - ``variants``: ``"PLANT:section.key=value"`` — that plant with one setting changed (a road
      friction or a speed the models were not trained on), every controller, ``other_seeds``
      (skipped when the plant is not in ``plants``).

    ``scenarios``: the plants' named scenarios to run (``mjx-vehicle list``); each plant that has
    any of them runs once per scenario, as the plant ``PLANT@SCENARIO`` of the tables and file
    names; a plant with none of them (the kinematic plant), and every plant when the list is empty,
    runs once in its default scenario, under its own name.

    ``other_seeds`` (empty: no other-path, CSV-path or variant episodes) is a list of its own so
    that Table II's seeds at the paper's phase do not multiply every transfer cell; with
    ``paper_seeds`` empty nothing runs at the paper's phase.

    A controller runs on the plants that offer what it requires (``oracle-mppi`` on the kinematic
    plant, ``mujoco-mppi`` on MJCF plants). The expensive ones listed in ``reduced`` run only the
    seeds ``reduced_seeds`` of the unseen realisations (the tables say how many). ``videos``: one
    video per plant and path, nominal MPPI beside the first learned controller (a plant with no
    scene is drawn with the MuJoCo car posed at its logged states). ``decomposition``: (fit laps,
    test laps) of the mismatch decomposition (``mjx-vehicle mismatch``'s) of each plant and path a
    learned controller runs on, shown beside its rows — the ceiling of a state-only residual there;
    0 fit laps: none.
    """

    plants: tuple[str, ...] = ("kinematic", "mujoco-car")
    paths: tuple[str, ...] = ("ellipse", "sine", "figure8")
    scenarios: tuple[str, ...] = ()
    controllers: tuple[str, ...] = ("mppi", "dob-mppi", "oracle-mppi", "mujoco-mppi")
    residuals: tuple[str, ...] = ()
    seeds: tuple[int, ...] = (0, 1, 2)
    paper_seeds: tuple[int, ...] = (0,)
    other_seeds: tuple[int, ...] = (0,)
    train_seed: int = 0
    paper_protocol: tuple[str, ...] = ("kinematic",)
    transfer: bool = True
    csv_paths: tuple[str, ...] = ()
    variants: tuple[str, ...] = ()
    reduced: tuple[str, ...] = ("mujoco-mppi",)
    reduced_seeds: tuple[int, ...] = (0,)
    videos: bool = True
    decomposition: tuple[int, int] = (6, 2)

    def __post_init__(self):
        for key in ("plants", "paths", "controllers", "seeds", "reduced_seeds"):
            values = getattr(self, key)
            if not values:
                raise UsageError(f"study.{key} must not be empty")
        for key in (
            "plants",
            "scenarios",
            "paths",
            "controllers",
            "residuals",
            "seeds",
            "paper_seeds",
            "other_seeds",
            "csv_paths",
            "variants",
        ):
            values = getattr(self, key)
            if len(set(values)) != len(values):
                raise UsageError(f"study.{key} has duplicates: {list(values)}")
        fit, test = self.decomposition
        if fit < 0 or (fit > 0 and test < 1):
            raise UsageError(f"study.decomposition is [fit laps ≥ 0, test laps ≥ 1], got {list(self.decomposition)}")
        evaluation_seeds = (*self.seeds, *self.reduced_seeds, *self.paper_seeds, *self.other_seeds)
        if any(s < 0 for s in (*evaluation_seeds, self.train_seed)):
            raise UsageError("study seeds must be ≥ 0")
        if any(s >= TRAINING_SEEDS for s in evaluation_seeds):
            raise UsageError(f"study evaluation seeds must be < {TRAINING_SEEDS} (training draws phases from there on)")
        for spec in self.variants:
            plant, sep, setting = spec.partition(":")
            if not sep or not plant or "=" not in setting:
                raise UsageError(f"study.variants entries are 'PLANT:section.key=value', got {spec!r}")
        if any(SCENARIO_SEP in p for p in self.plants):
            raise UsageError(
                f"study.plants are plant names; pick scenarios with study.scenarios, got {list(self.plants)}"
            )

    def on_paper_protocol(self, key: str) -> bool:
        """Whether the plant of ``key`` (a name or ``PLANT@SCENARIO``) is in ``paper_protocol``."""
        return plant_of(key)[0] in self.paper_protocol

    @property
    def keys(self) -> tuple[str, ...]:
        """The study's plants as its tables name them: ``PLANT@SCENARIO`` for each of
        ``scenarios`` a plant has, else the plant's name (its default scenario)."""
        keys = []
        for plant in self.plants:
            own = PLANTS.entry(plant).scenarios if plant in PLANTS else {}
            chosen = [s for s in self.scenarios if s in own]
            keys += [f"{plant}{SCENARIO_SEP}{s}" for s in chosen] or [plant]
        unused = [s for s in self.scenarios if not any(k.endswith(f"{SCENARIO_SEP}{s}") for k in keys)]
        if unused:
            raise UsageError(f"study.scenarios: no plant of the study has the scenario {unused[0]!r}")
        return tuple(keys)


SCENARIO_SEP = "@"


def plant_of(key: str) -> tuple[str, str]:
    """A study's plant key (:attr:`StudyConfig.keys`) as (plant name, scenario name or "")."""
    name, _, scenario = key.partition(SCENARIO_SEP)
    return name, scenario


@dataclass(frozen=True)
class Config:
    """The whole resolved configuration of a run (saved as ``config.toml`` next to its results).

    Attributes:
        duration: simulated time of an episode (s).
        scenario: the plant's named scenario applied beneath the user's keys ("" or absent: the
            plant's default; ``mjx-vehicle list`` shows each plant's); the resolved config records
            the one applied.
        seed: seeds the controller's noise and the plant.
        threads: torch intra-op threads per process (1 is fastest for K ≤ 10⁴ here).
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
    plant: PlantConfig = field(default_factory=PlantConfig)
    path: PathConfig = field(default_factory=PathConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    guard: GuardConfig = field(default_factory=GuardConfig)
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    study: StudyConfig = field(default_factory=StudyConfig)

    def __post_init__(self):
        if not self.duration > 0:
            raise UsageError(f"duration must be > 0, got {self.duration}")
        if self.seed < 0:
            raise UsageError(f"seed must be ≥ 0, got {self.seed}")
        if not 1 <= self.threads <= 2**31 - 1:  # torch.set_num_threads takes a C int
            raise UsageError(f"threads must be in [1, 2147483647], got {self.threads}")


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
    cfg = _build(Config, _merge(_merge(_merge(base, overlay), user), {"scenario": name}))
    check_device(cfg.mppi.device)
    return cfg


def plant_scenario(data: dict) -> tuple[str, dict]:
    """The chosen plant's scenario named by ``data["scenario"]`` (or its default): its name and
    config overlay, applied beneath the user's settings so that ``run --plant NAME`` with no other
    flags gets it; ("", {}) for an unknown plant (the build then reports it)."""
    plant = data.get("plant", {})
    name = plant.get("name", PlantConfig.name) if isinstance(plant, dict) else None
    scenario = data.get("scenario", "")
    if not isinstance(scenario, str):
        raise UsageError(f"config key scenario must be a name (str), got {_describe(scenario)}")
    if not (isinstance(name, str) and name in PLANTS):
        return "", {}
    chosen, overlay = PLANTS.entry(name).scenario(scenario)
    if "scenario" in overlay:
        raise ValueError(f"plant {name}: a scenario's overlay cannot name a scenario")
    return chosen, overlay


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
