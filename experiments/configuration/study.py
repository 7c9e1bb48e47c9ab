"""Section ``[study]`` of the config: what ``mjx-vehicle study`` trains and crosses, and the
study's plant keys (a plant, or a plant in one of its named scenarios: ``PLANT@SCENARIO``)."""

from __future__ import annotations

from dataclasses import dataclass

from controllers.transitions import TRAINING_SEEDS
from mjx_vehicle.errors import UsageError
from mjx_vehicle.plants import PLANTS
from mjx_vehicle.scenario import is_scenario_file


@dataclass(frozen=True)
class StudyConfig:
    """Section ``[study]``: what ``mjx-vehicle study`` trains and crosses.

    For every plant × path × residual kind in ``residuals`` it trains one model under the transfer
    protocol (``collection.protocol``; random phases of δ(t) from training seeds), and on the
    plants in ``paper_protocol`` a second one under the paper's protocol (trained under the paper's
    fixed phase) — each once per training seed of ``training_seeds`` (the training config's seed:
    independent D_rand, D_task laps and initialisation); then it runs every controller on every
    plant and path under these evaluations, a learned one once with each training seed's model:

    - ``seeds``: unseen realisations of δ(t) — seed s draws a random phase for each component
      (``disturbance.random_phase``) and seeds the controller; the main table's rows (learned
      controllers with the transfer model, and on ``paper_protocol`` plants also with the paper
      model, tagged ``paper-model``: the paper's method off its phase);
    - ``paper_seeds``: the paper's fixed phase (empty: none) on ``paper_protocol`` plants: the
      realisation the paper model was trained under (the paper's protocol, Table II); on the
      other plants the paper's phase is one more phase the transfer model never saw, run at
      ``other_seeds`` (and not at all when ``paper_seeds`` is empty);
    - ``transfer``: each learned controller on the study's other paths and on the ``csv_paths``
      (models trained on one path, run on another, at the paper's phase and ``other_seeds``; with
      ``transfer_phases``, at the unseen phases and their ``seeds`` instead). ``transfer_from``:
      the paths whose models drive the others (empty: every study path); ``transfer_to``: the
      paths they are run on (study paths or CSV stems; empty: every other one). The baselines
      run on each CSV path beside them;
    - ``variants``: ``"PLANT:section.key=value"`` — that plant with one setting changed (a road
      friction or a speed the models were not trained on), every controller, ``other_seeds``
      (skipped when the plant is not in ``plants``).

    ``scenarios``: the plants' named scenarios to run (``mjx-vehicle list``; not scenario files,
    whose paths cannot name a plant in the tables and file names); each plant that has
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
    scene is drawn with the MuJoCo car posed at its logged states); ``video_plants`` (plant names
    or ``PLANT@SCENARIO``; empty: every plant): the plants that get them. ``decomposition``: (fit laps,
    test laps) of the mismatch decomposition (``mjx-vehicle mismatch``'s) of each plant and path a
    learned controller runs on, shown beside its rows — the ceiling of a state-only residual there;
    0 fit laps: none; a third number: how many times each is drawn anew (its D_rand, laps,
    regressor and worlds at seeds ``seed + k``; 1 when omitted): the shares pool them, and the
    table gives their spread over these decomposition seeds. ``plant_controllers``:
    ``"PLANT:controller,controller"`` — on that plant (a name, or ``PLANT@SCENARIO``) only these of
    ``controllers`` run (the default study runs Table II's controllers on the kinematic plant and the
    map's on the car).
    """

    plants: tuple[str, ...] = ("kinematic", "mujoco-car")
    paths: tuple[str, ...] = ("ellipse", "sine", "figure8")
    scenarios: tuple[str, ...] = ()
    controllers: tuple[str, ...] = ("mppi", "dob-mppi", "oracle-mppi", "mujoco-mppi")
    residuals: tuple[str, ...] = ()
    seeds: tuple[int, ...] = (0, 1, 2)
    paper_seeds: tuple[int, ...] = (0,)
    other_seeds: tuple[int, ...] = (0,)
    training_seeds: tuple[int, ...] = (0,)
    paper_protocol: tuple[str, ...] = ("kinematic",)
    transfer: bool = True
    csv_paths: tuple[str, ...] = ()
    transfer_from: tuple[str, ...] = ()
    transfer_to: tuple[str, ...] = ()
    transfer_phases: bool = False
    variants: tuple[str, ...] = ()
    reduced: tuple[str, ...] = ("mujoco-mppi",)
    reduced_seeds: tuple[int, ...] = (0,)
    videos: bool = True
    video_plants: tuple[str, ...] = ()
    decomposition: tuple[int, ...] = (6, 2)
    plant_controllers: tuple[str, ...] = ()

    @property
    def decomposition_laps(self) -> tuple[int, int, int]:
        """``decomposition`` as (fit laps, test laps, seeds), the seeds 1 when omitted."""
        return (*self.decomposition, 1)[:3]

    def __post_init__(self):
        for key in ("plants", "paths", "controllers", "seeds", "reduced_seeds", "training_seeds"):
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
            "training_seeds",
            "paper_seeds",
            "other_seeds",
            "csv_paths",
            "transfer_from",
            "transfer_to",
            "variants",
            "video_plants",
        ):
            values = getattr(self, key)
            if len(set(values)) != len(values):
                raise UsageError(f"study.{key} has duplicates: {list(values)}")
        fit, test, seeds = self.decomposition_laps if len(self.decomposition) in (2, 3) else (-1, 0, 1)
        if fit < 0 or (fit > 0 and test < 1) or not 1 <= seeds <= 20:
            raise UsageError(
                "study.decomposition is [fit laps ≥ 0, test laps ≥ 1] or [fit laps, test laps, seeds 1 … 20], "
                f"got {list(self.decomposition)}"
            )
        evaluation_seeds = (*self.seeds, *self.reduced_seeds, *self.paper_seeds, *self.other_seeds)
        if any(s < 0 for s in (*evaluation_seeds, *self.training_seeds)):
            raise UsageError("study seeds must be ≥ 0")
        if any(s >= TRAINING_SEEDS for s in evaluation_seeds):
            raise UsageError(f"study evaluation seeds must be < {TRAINING_SEEDS} (training draws phases from there on)")
        if not set(self.transfer_from) <= set(self.paths):
            raise UsageError(f"study.transfer_from names paths of study.paths, got {list(self.transfer_from)}")
        for spec in self.variants:
            plant, sep, setting = spec.partition(":")
            if not sep or not plant or "=" not in setting:
                raise UsageError(f"study.variants entries are 'PLANT:section.key=value', got {spec!r}")
        for spec in self.plant_controllers:
            plant, sep, names = spec.partition(":")
            unknown = [c for c in names.split(",") if c.strip() not in self.controllers]
            if not sep or not plant or unknown:
                raise UsageError(
                    "study.plant_controllers entries are 'PLANT:controller,controller' (PLANT a plant or "
                    f"PLANT@SCENARIO, each controller one of study.controllers), got {spec!r}"
                )
        files = [s for s in self.scenarios if is_scenario_file(s)]
        if files:  # a path cannot name a plant in the study's tables and file names (PLANT@SCENARIO)
            raise UsageError(
                f"study.scenarios are the plants' scenario names (mjx-vehicle list), not files, got {files[0]!r}; "
                "run a scenario file with `mjx-vehicle run --scenario FILE.toml`"
            )
        if any(SCENARIO_SEP in p for p in self.plants):
            raise UsageError(
                f"study.plants are plant names; pick scenarios with study.scenarios, got {list(self.plants)}"
            )

    def runs(self, controller: str, key: str) -> bool:
        """Whether ``controller`` runs on the study's plant ``key``: every controller, unless an entry
        of ``plant_controllers`` names ``key`` (or its plant) and leaves it out."""
        for spec in self.plant_controllers:
            plant, _, names = spec.partition(":")
            if plant in (key, plant_of(key)[0]):
                return controller in [c.strip() for c in names.split(",")]
        return True

    def films(self, key: str) -> bool:
        """Whether the study's plant ``key`` gets its side-by-side videos (``videos`` and
        ``video_plants``, which name ``key`` or its plant, or are empty)."""
        return self.videos and (not self.video_plants or any(p in (key, plant_of(key)[0]) for p in self.video_plants))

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
