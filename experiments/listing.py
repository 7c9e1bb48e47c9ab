"""What ``mjx-vehicle list`` prints: every registry's names with their one-line docs and options,
each plant's scenarios (name, default, doc, keys) and the user's scenario files under their plant,
the presets, and the plugins that failed to load."""

from __future__ import annotations

import dataclasses

from mjx_vehicle.errors import UsageError
from mjx_vehicle.scenario import Scenario, is_scenario_file, read_scenario


def scenario_files(names: list[str]) -> list[Scenario]:
    """The user's scenario files, read, and those that name a plant checked against its config keys.

    Raises:
        UsageError: a name that is not a ``FILE.toml``, a missing or malformed file, an unknown plant
            or config key.
    """
    from experiments.configuration.config import load_config
    from mjx_vehicle.plants import PLANTS

    files = []
    for name in names:
        if not is_scenario_file(name):
            raise UsageError(f"list --scenario takes a scenario file (FILE.toml), got {name!r}")
        scenario = read_scenario(name)
        if scenario.plant:
            PLANTS.entry(scenario.plant)  # an unknown plant lists the known ones
            load_config(flags={"scenario": name, "plant": {"name": scenario.plant}})  # its keys are config keys
        files.append(scenario)
    return files


def _print_scenarios(scenarios: list[Scenario], default: str, indent: str) -> None:
    for scenario in scenarios:
        tag = " (default)" if scenario.name == default else ""
        print(f"{indent}scenario {scenario.name}{tag}: {scenario.doc or 'no doc'}")
        print(f"{indent}  {'; '.join(scenario.settings()) or 'the plant as configured'}")


def print_listing(scenarios: list[str]) -> None:
    """Print the listing, with the scenario files ``scenarios`` (paths) under their plants; a bad
    file is a UsageError before anything is printed."""
    from controllers.registry import CONTROLLERS
    from controllers.residuals import RESIDUALS
    from experiments.configuration.config import presets
    from mjx_vehicle.paths import PATHS
    from mjx_vehicle.plants import PLANTS

    files = scenario_files(scenarios)
    registries = (
        ("plants (config [plant] name / --plant)", PLANTS),
        ("paths (config [path] name / --path)", PATHS),
        ("controllers (config [controller] name / --controller)", CONTROLLERS),
        ("residuals (config [residual] kind / train --residual)", RESIDUALS),
    )
    width = max(len(name) for _, registry in registries for name in registry)
    for title, registry in registries:
        print(f"{title}:")
        for name in registry:
            entry = registry.entry(name)
            print(f"  {name:{width}s}  {entry.doc}")
            if entry.options is not None:
                keys = ", ".join(f.name for f in dataclasses.fields(entry.options))
                print(f"  {'':{width}s}  options: {keys}")
            mine = [s for s in files if s.plant == name]
            _print_scenarios([*entry.scenarios.values(), *mine], entry.scenario().name, f"  {'':{width}s}  ")
    anywhere = [s for s in files if not s.plant]
    if anywhere:
        print("scenario files that name no plant ([plant] name):")
        _print_scenarios(anywhere, "", "  ")
    print("presets:")
    print("  " + ", ".join(presets()))
    broken = [line for _, registry in registries for line in registry.broken]
    if broken:  # each was also reported on stderr when it failed
        print("plugins that failed to load (skipped):")
        for line in broken:
            print(f"  {line}")
