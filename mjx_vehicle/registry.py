"""Name registries for the extension points (plants, paths, controllers, residual kinds), and the
config section that picks one entry of a registry and carries that entry's own options.

An entry describes itself: its factory, a one-line description and the dataclass of the options it
reads (``None`` when it has none). The command line, ``mjx-vehicle list`` and the config validation
all read the registries; nothing else lists the names. Looking up an unknown name raises a
:class:`UsageError` that lists the known ones.

Registration is by import: a module's ``@REGISTRY.register(...)`` lines run when it is imported.
A registry fills itself the first time it is asked for a name, by importing

- every module of its ``scan`` package (the built-ins: no hand-written import list), then
- every module named by an entry point of its ``group`` (``mjx_vehicle.plants``,
  ``mjx_vehicle.residuals``, ``mjx_vehicle.controllers``, ``mjx_vehicle.paths``): plugins from other
  installed packages. A plugin that fails to import is reported in one line on stderr, named, and
  skipped; the rest still works (:attr:`Registry.broken` keeps the messages).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import importlib.metadata
import pkgutil
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Generic, TypeVar

from mjx_vehicle.errors import UsageError
from mjx_vehicle.scenario import Scenario, is_scenario_file, read_scenario, scenario_folder

T = TypeVar("T")


@dataclass(frozen=True)
class Entry(Generic[T]):
    """One registered name.

    Attributes:
        name: the registered name.
        factory: what builds it (a class or a function).
        doc: one line for ``mjx-vehicle list``.
        options: the frozen dataclass of the config keys this entry reads, or None.
        scenario_dir: a folder of scenario files (``NAME.toml``, :mod:`mjx_vehicle.scenario`), one of
            which choosing this entry applies beneath the user's own settings — a plant's scenarios
            (``mjx-vehicle list`` shows them; the config's ``scenario`` key, ``--scenario NAME``,
            picks one); None: none.
        default_scenario: the one applied when none is named ("": the first by name).
        requires: what the entry needs of the other parts — for a controller, the plant attributes
            that must be true (``bicycle``, ``simulator``); a study skips the pairs that lack them.
    """

    name: str
    factory: T
    doc: str = ""
    options: type | None = None
    scenario_dir: Path | None = None
    default_scenario: str = ""
    requires: tuple[str, ...] = ()

    @functools.cached_property
    def scenarios(self) -> dict[str, Scenario]:
        """The scenarios of :attr:`scenario_dir` by name, the default first (read on first use)."""
        found = scenario_folder(self.scenario_dir) if self.scenario_dir is not None else {}
        if self.default_scenario and self.default_scenario not in found:
            raise ValueError(f"{self.name}: default scenario {self.default_scenario!r} is not one of its scenarios")
        for scenario in found.values():
            if scenario.plant and scenario.plant != self.name:
                raise ValueError(f"{self.name}: scenario {scenario.file} is for {scenario.plant}")
        first = self.default_scenario or next(iter(found), "")
        return dict(sorted(found.items(), key=lambda item: item[0] != first))

    def scenario(self, name: str = "") -> Scenario:
        """The scenario ``name``: one of :attr:`scenarios` (the default one when ``name`` is ""), or
        a user's scenario file when ``name`` ends in ``.toml`` (a path relative to the working
        directory; one that names another plant is refused); an empty scenario for an entry without
        scenarios asked for none."""
        if is_scenario_file(name):
            chosen = read_scenario(name)
            if chosen.plant and chosen.plant != self.name:
                hint = f"choose it: --plant {chosen.plant}"
                raise UsageError(f"scenario file {name} is for plant {chosen.plant}, not {self.name} ({hint})")
            return chosen
        name = name or next(iter(self.scenarios), "")
        if not name:
            return Scenario("")
        if name not in self.scenarios:
            known = ", ".join(self.scenarios) or "none"
            raise UsageError(f"unknown scenario {name!r} for {self.name}; its scenarios: {known} (or a FILE.toml)")
        return self.scenarios[name]


class Registry(Generic[T]):
    """A mapping from names to :class:`Entry`, with one-line errors for unknown names.

    Args:
        kind: what the entries are, for messages ("plant", "controller", …).
        group: the entry-point group whose modules register plugins (loaded on first use).
        scan: a package whose every module is imported on first use (the built-ins).
    """

    def __init__(self, kind: str, group: str = "", scan: str = ""):
        self.kind, self.group, self.scan = kind, group, scan
        self._entries: dict[str, Entry[T]] = {}
        self._loaded = False
        self.broken: list[str] = []
        """One line per plugin that failed to load."""

    def load(self) -> None:
        """Import the built-in modules of ``scan`` and the plugin modules of ``group`` (once)."""
        if self._loaded:
            return
        self._loaded = True  # first: the modules imported below register into this registry
        if self.scan:
            package = importlib.import_module(self.scan)
            for module in sorted(m.name for m in pkgutil.iter_modules(package.__path__)):
                importlib.import_module(f"{self.scan}.{module}")
        if self.group:
            for point in sorted(importlib.metadata.entry_points(group=self.group), key=lambda p: p.name):
                self._load_plugin(point)

    def _load_plugin(self, point: importlib.metadata.EntryPoint) -> None:
        before = dict(self._entries)
        try:
            point.load()
        except Exception as exc:  # a broken plugin is named and skipped; the rest still works
            self._entries = before
            detail = " ".join(f"{type(exc).__name__}: {exc}".split())[:300]
            line = f"plugin {point.name!r} ({point.value}, group {self.group}) failed to load and is skipped: {detail}"
            self.broken.append(line)
            print(f"mjx-vehicle: {line}", file=sys.stderr)

    def register(self, name: str, doc: str = "", **kwargs) -> Callable[[T], T]:
        """Decorator: register ``factory`` under ``name`` (``doc`` defaults to its docstring's first
        line); ``kwargs`` are :class:`Entry`'s ``options``, ``scenario_dir``, ``default_scenario``,
        ``requires``."""

        def decorator(factory: T) -> T:
            self.add(name, factory, doc, **kwargs)
            return factory

        return decorator

    def add(self, name: str, factory: T, doc: str = "", **kwargs) -> None:
        if name in self._entries:
            raise ValueError(f"{self.kind} {name!r} is already registered")
        lines = (getattr(factory, "__doc__", None) or "").strip().splitlines()
        self._entries[name] = Entry(name, factory, doc or (lines[0] if lines else ""), **kwargs)

    def entry(self, name: str) -> Entry[T]:
        self.load()
        try:
            return self._entries[name]
        except KeyError:
            raise UsageError(f"unknown {self.kind} {name!r}; known: {', '.join(self.names())}") from None

    def get(self, name: str) -> T:
        """The factory registered under ``name``."""
        return self.entry(name).factory

    def doc(self, name: str) -> str:
        return self.entry(name).doc

    def __contains__(self, name: object) -> bool:
        self.load()
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def names(self) -> list[str]:
        self.load()
        return sorted(self._entries)


@dataclass(frozen=True)
class Choice:
    """A config section that names one entry of ``registry`` (under the key ``selector``) and holds
    that entry's options, as in ``[plant] name = "mujoco-car"`` followed by the car's own keys.

    Subclasses set the class attributes ``registry`` and ``selector`` and a default for ``name``.
    ``options`` defaults to the entry's defaults; an options object of another entry's type is an
    error. In TOML the options are written flat beside the selector (see ``experiments/configuration/config.py``).
    """

    registry: ClassVar[Registry]
    selector: ClassVar[str] = "name"

    name: str = ""
    options: Any = None

    def __post_init__(self):
        entry = self.registry.entry(self.name)
        if entry.options is None:
            if self.options is not None:
                raise UsageError(f"{self.registry.kind} {self.name} takes no options")
        elif self.options is None:
            object.__setattr__(self, "options", entry.options())
        elif type(self.options) is not entry.options:
            raise UsageError(f"{self.registry.kind} {self.name} takes {entry.options.__name__}, got {self.options!r}")

    def switch(self, name: str):
        """The same section with another entry chosen; the options both entries have keep their values."""
        if name == self.name:
            return self
        target = self.registry.entry(name).options
        if target is None:
            return dataclasses.replace(self, name=name, options=None)
        shared = {}
        if self.options is not None:
            mine = {f.name for f in dataclasses.fields(self.options)}
            shared = {f.name: getattr(self.options, f.name) for f in dataclasses.fields(target) if f.name in mine}
        return dataclasses.replace(self, name=name, options=target(**shared))
