"""The report's first screen: a few sentences on which controller wins where, generated from
``summary.json``'s ``comparisons`` (never written by hand).

One sentence per plant (and scenario), evaluation and learned controller against nominal MPPI —
and, for a learned model that rides on an observer (``KIND-dob-mppi``, ``KIND-hdob-mppi``), against
that observer —
over every path it ran on with a model of its own path or of another (a held-out path). A path is
"better" or "worse" only where the paired ratio's 95% interval excludes 1; each is quoted with its
interval (and its lost runs, where some were), and the lost runs of both sides are counted. A path
where either side was lost in more than half its runs has no verdict: "without a ratio (lost k/n)"
— a ratio over the few runs that survived says nothing of the controller that lost the rest.
Each line ends with the floor on the same paths against the same baseline: the exact model,
nominal MPPI on a plant its model describes exactly at the same conditions, with δ(t) off — MPPI's
own error with nothing to mismatch, below which no prediction model is expected — so that every
ratio reads beside the part of the baseline's error no model removes. (Where δ(t) is on, even a
model that knew it would stay above the floor: the oracle's row says how far.)
"""

from __future__ import annotations

from controllers.registry import CONTROLLERS, NOMINAL
from experiments.study.report.comparisons import baseline_lost_most, floor_for, is_observer, lost_most
from mjx_vehicle.statistics import verdict

EVALUATIONS = {
    "unseen": "at unseen conditions",
    "paper": "trained and tested at the paper's realisation",
    "other-path": "on a path its model never saw",
}


def _scope(e: dict) -> str:
    return f"{e['plant']}@{e['scenario']}" if e["scenario"] else e["plant"]


def _path(e: dict) -> str:
    return e["path"] if e["trained_on"] in ("", e["path"]) else f"{e['path']} (held out; {e['trained_on']}'s models)"


def _ratio(e: dict) -> str:
    return f"{_path(e)} {e['ratio']:.2f}× [{e['ci'][0]:.2f}, {e['ci'][1]:.2f}]"


def _baseline_of(controller: str) -> list[str]:
    """Nominal MPPI, and the observer a learned model rides on (``KIND-dob-mppi`` → ``dob-mppi``,
    ``KIND-hdob-mppi`` → ``hdob-mppi``: the registered observer its name ends with)."""
    rides = [o for o in CONTROLLERS.names() if is_observer(o) and controller.endswith(f"-{o}")]
    return [NOMINAL, *rides]


def _groups(comparisons: list[dict], transfer_phases: bool) -> dict[tuple, list[dict]]:
    """(scope, evaluation, controller, model, baseline) → its cells, in order. With
    ``transfer_phases`` the held-out paths (``other-path``) ran at the unseen conditions and join
    their controller's ``unseen`` sentence; the paper's model off its realisation is left to the
    tables (Table II beside it)."""
    groups: dict[tuple, list[dict]] = {}
    for e in comparisons:
        evaluation = "unseen" if e["evaluation"] == "other-path" and transfer_phases else e["evaluation"]
        if e["baseline"] not in _baseline_of(e["controller"]) or evaluation not in EVALUATIONS:
            continue
        if evaluation == "unseen" and e["model"] == "paper":
            continue
        key = (_scope(e), evaluation, e["controller"], e["model"], e["baseline"])
        groups.setdefault(key, []).append(e)
    return dict(sorted(groups.items(), key=lambda kv: (kv[0][0].startswith("kinematic"), kv[0][0])))


def _floor(cells: list[dict], floors: list[dict], transfer_phases: bool) -> str:
    """The floor on each of ``cells``' paths: the exact model's ratio
    against the same baseline (:func:`~experiments.study.report.comparisons.floor_comparisons`),
    ``—`` where it has none; empty for a study without floor runs."""
    found = [floor_for(e, floors, transfer_phases) for e in cells]
    if not any(found):
        return ""
    ratios = [f"{e['path']} " + ("—" if f is None or f["ratio"] is None or lost_most(f) or baseline_lost_most(f)
              else f"{f['ratio']:.2f}×") for e, f in zip(cells, found, strict=True)]  # fmt: skip
    baseline = cells[0]["baseline"]
    return (
        f" The floor, MPPI's own error with nothing to mismatch and δ(t) off (no prediction model is expected"
        f" below it), is {'; '.join(ratios)} {baseline}."
    )


def sentence(
    key: tuple, cells: list[dict], recommended: bool = False, floors: list[dict] = (), transfer_phases: bool = False
) -> str:
    """One finding: how a controller fared against a baseline over the paths of one evaluation
    (``recommended``: the controller ``summary.json`` recommends there, chosen on choice laps),
    and what the exact model reached there against the same baseline (``floors``)."""
    scope, evaluation, controller, model, baseline = key
    said = {"better": [], "worse": [], "undecided": []}
    no_ratio = []
    for e in cells:
        if e["ratio"] is None or lost_most(e):  # either side lost in more than half
            why = "baseline lost" if baseline_lost_most(e) else "lost"
            count = (e["baseline_lost"], e["conditions"]) if why == "baseline lost" else (e["lost"], e["pairs"])
            no_ratio.append(f"{_path(e)} ({why} {count[0]}/{count[1]})")
        else:
            said[verdict(e["ci"])].append(_ratio(e) + (f", lost {e['lost']}/{e['pairs']}" if e["lost"] else ""))
    n = len(cells)
    parts = []
    for word, items in (("better", said["better"]), ("worse", said["worse"]),
                        ("not distinguishable", said["undecided"]), ("without a ratio", no_ratio)):  # fmt: skip
        if items:
            count = f"{len(items)} of {n} paths" if not parts else f"{len(items)}"
            parts.append(f"{word} on {count} ({'; '.join(items)})")
    lost = sum(e["lost"] for e in cells)
    runs = sum(e["pairs"] for e in cells)
    base_lost = sum(e["baseline_lost"] for e in cells)
    base_runs = sum(e["conditions"] for e in cells)
    seeds = sorted({t for e in cells for t in e["training_seeds"]})
    learned = f" {len(seeds)} training seeds." if seeds else ""
    what = f"{controller}" + (
        f" ({model} model{'; recommended on choice laps' if recommended else ''})" if model else ""
    )
    return (
        f"{scope}, {EVALUATIONS[evaluation]}: {what} against {baseline} is " + ", ".join(parts)
        + f"; lost {lost} of {runs} runs ({baseline} {base_lost} of {base_runs})" + (f";{learned}" if learned else ".")
        + _floor(cells, floors, transfer_phases)
    )  # fmt: skip


MOST = 6
"""The first screen holds at most this many lines: the first ``MOST − 1`` groups in their fixed
order (plant, evaluation, controller — never by their numbers), then how many more there are."""


def headline(
    comparisons: list[dict],
    transfer_phases: bool = False,
    recommended: dict | None = None,
    observers=(),
    floors: list[dict] = (),
) -> list[str]:
    """The findings of :mod:`this module <experiments.study.report.headline>`, one per group (the
    MuJoCo car's first), at most :data:`MOST` lines; ``transfer_phases``: ``study.transfer_phases``;
    ``recommended``: ``summary.json``'s, whose controllers' sentences say so. A study with no
    learned controller says the same of its ``observers`` (``observer_comparisons``: each observer
    against nominal MPPI). Each line ends with the exact model's ratios on its paths (``floors``:
    ``floor_comparisons``), where the study has them."""
    groups = _groups(comparisons, transfer_phases) or _groups(list(observers), transfer_phases)
    if not groups:
        return ["No learned controller or observer was compared with a baseline in this study."]
    recommended = recommended or {}
    lines = [
        sentence(key, cells, key[1] == "unseen" and recommended.get(key[0]) == key[2], floors, transfer_phases)
        for key, cells in groups.items()
    ]
    if len(lines) <= MOST:
        return lines
    rest = len(lines) - (MOST - 1)
    return [*lines[: MOST - 1], f"{rest} more such findings: the map and the transfer table below, in the same terms."]
