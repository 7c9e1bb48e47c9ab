"""The study's statistics: the one lost rule, the paired ratio and its bootstrap interval on cases
with known answers, the comparisons from episode records, training seeds in the plan, and a tiny
study whose every ``comparisons`` ratio recomputes from ``episodes/*.json`` by the rule."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from experiments.study.report.comparisons import comparisons, observer_comparisons, ratio_text
from experiments.study.vocabulary import with_controller
from mjx_vehicle.metrics import lost
from mjx_vehicle.statistics import bootstrap_interval, paired_comparison, ratio_of_means, verdict


def test_the_lost_rule_failed_or_a_position_rmse_beyond_the_band_or_none():
    assert lost({"failed": True, "rmse_position": 0.1}, 5.0)
    assert lost({"failed": False, "rmse_position": 5.01}, 5.0)  # fell behind along the path
    assert lost({"failed": False, "rmse_position": math.nan}, 5.0)
    assert lost({"failed": False, "rmse_position": None}, 5.0)
    assert not lost({"failed": False, "rmse_position": 5.0}, 5.0)
    assert not lost({"failed": False, "rmse_position": 0}, 5.0)


def test_the_ratio_is_of_the_means_over_the_pairs_where_neither_was_lost():
    errors = np.array([[1.0, 3.0], [2.0, 100.0], [4.0, 4.0]])  # [conditions, training seeds]
    lost_ = np.array([[False, False], [False, True], [False, False]])
    baseline = np.array([2.0, 4.0, 50.0])
    baseline_lost = np.array([False, False, True])
    c = paired_comparison(errors, lost_, baseline, baseline_lost)
    # valid pairs: (0,0), (0,1), (1,0): learned 1 + 3 + 2 = 6, baseline 2 + 2 + 4 = 8
    assert c["ratio"] == pytest.approx(6 / 8, abs=1e-12)
    assert (c["pairs"], c["conditions"], c["n"], c["lost"], c["baseline_lost"]) == (6, 3, 3, 1, 1)
    low, high = c["ci"]
    assert low <= c["ratio"] <= high
    valid = ~lost_ & ~baseline_lost[:, None]
    assert ratio_of_means(errors, baseline, valid) == pytest.approx(0.75)
    assert ratio_of_means(errors, baseline, np.zeros_like(valid)) is None


def test_the_bootstrap_is_seeded_deterministic_and_degenerate_where_every_pair_agrees():
    rng = np.random.default_rng(3)
    errors, baseline = rng.uniform(0.5, 1.5, (6, 3)), rng.uniform(0.5, 1.5, 6)
    valid = np.ones((6, 3), bool)
    a = bootstrap_interval(errors, baseline, valid, seed=0)
    assert a == bootstrap_interval(errors, baseline, valid, seed=0)  # the same numbers, bit for bit
    assert a != bootstrap_interval(errors, baseline, valid, seed=1)
    assert a[0] < ratio_of_means(errors, baseline, valid) < a[1]
    same = np.full((4, 2), 0.8)  # every pair at ratio 0.8: every resample gives 0.8
    low, high = bootstrap_interval(same, np.ones(4), np.ones((4, 2), bool))
    assert low == pytest.approx(0.8) and high == pytest.approx(0.8)
    assert bootstrap_interval(errors, baseline, np.zeros((6, 3), bool)) is None


def test_the_interval_resamples_conditions_whole_and_narrows_with_more_of_them():
    """A baseline run is shared by its T pairs: with one training seed the interval is that of the
    conditions, and more conditions of the same spread narrow it."""
    rng = np.random.default_rng(0)

    def width(n_c):
        errors = rng.normal(1.0, 0.2, (n_c, 1))
        return np.diff(bootstrap_interval(errors, np.ones(n_c), np.ones((n_c, 1), bool)))[0]

    assert width(200) < width(5)


def test_a_baseline_lost_in_more_than_half_the_conditions_gives_no_ratio():
    errors, no = np.ones((4, 3)), np.zeros((4, 3), bool)
    c = paired_comparison(errors, no, np.ones(4), np.array([True, True, True, False]))
    assert c["ratio"] is None and c["ci"] is None and c["baseline_lost"] == 3 and c["conditions"] == 4
    assert ratio_text(c) == "baseline lost 3/4"
    half = paired_comparison(errors, no, np.full(4, 2.0), np.array([True, True, False, False]))
    assert half["ratio"] == pytest.approx(0.5) and half["n"] == 6  # lost in exactly half: a ratio, of the rest
    assert ratio_text(half).startswith("0.50 [0.50, 0.50]")


def test_better_and_worse_only_where_the_interval_excludes_one():
    assert verdict([0.7, 0.95]) == "better" and verdict([1.02, 1.3]) == "worse"
    assert verdict([0.9, 1.1]) == verdict([0.8, 1.0]) == verdict(None) == "undecided"


def _record(controller, seed, rmse, *, training_seed=None, is_lost=False, path="sine", evaluation="unseen"):
    return {
        "plant": "kinematic", "scenario": "paper", "path": path, "controller": controller,
        "evaluation": evaluation, "condition": f"c{seed}", "seed": seed, "training_seed": training_seed,
        "trained_on": path if training_seed is not None else "",
        "model": "transfer" if training_seed is not None else "",
        "lost": is_lost, "rmse_position": rmse,
    }  # fmt: skip


def test_comparisons_pair_each_learned_run_with_the_baselines_run_at_its_condition():
    records = [_record("mppi", s, 1.0 + s) for s in range(3)]
    records += [_record("dob-mppi", s, 0.5, is_lost=s == 2) for s in range(3)]
    records += [_record("oracle-mppi", s, 0.01) for s in range(3)]  # a ceiling: no baseline
    records += [_record("icode-mppi", s, 0.5 * (1.0 + s), training_seed=t) for s in range(3) for t in (0, 1, 2)]
    records += [_record("icode-mppi", 9, 0.1, training_seed=0)]  # a condition no baseline ran: unpaired
    got = {(c["controller"], c["baseline"]): c for c in comparisons(records)}
    assert list(got) == [("icode-mppi", "mppi"), ("icode-mppi", "dob-mppi")]  # nominal first, no ceiling
    nominal, observer = got[("icode-mppi", "mppi")], got[("icode-mppi", "dob-mppi")]
    assert nominal["ratio"] == pytest.approx(0.5) and nominal["n"] == 9 and nominal["training_seeds"] == [0, 1, 2]
    assert nominal["ci"] == pytest.approx([0.5, 0.5])
    # against the observer: its condition 2 was lost, so the pairs there are out of both means
    assert observer["baseline_lost"] == 1 and observer["n"] == 6
    assert observer["ratio"] == pytest.approx((0.5 + 1.0) * 3 / (0.5 * 6))
    for key in ("plant", "scenario", "path", "evaluation", "lost", "ci"):
        assert key in nominal
    (obs,) = observer_comparisons(records)
    assert (obs["controller"], obs["baseline"], obs["training_seeds"], obs["lost"]) == ("dob-mppi", "mppi", [], 1)


def test_the_quick_preset_trains_every_learned_cell_from_three_training_seeds():
    from experiments.configuration.config import load_config, plant_of
    from experiments.study.plan import plan

    cfg = load_config("quick")
    assert cfg.study.training_seeds == (0, 1, 2)
    p = plan(cfg, {k: load_config("quick", plant=plant_of(k)[0]) for k in cfg.study.keys})
    seeds: dict[tuple, set] = {}
    for ep in p.episodes.values():
        if ep.training:
            seeds.setdefault((*ep.group, ep.seed), set()).add(ep.training_seed)
            assert p.trainings[ep.training].seed == ep.training_seed
    assert seeds and all(s == {0, 1, 2} for s in seeds.values())
    assert len({t.config.seed for t in p.trainings.values()}) == 3  # the training config's seed differs


TWO_SEEDS = (
    "--duration", "2.0", "--set", "mppi.num_samples=64", "--set", "mppi.horizon=10",
    "--set", "residual.hidden=[16,16]", "--set", "training.epochs=2", "--set", "collection.rounds=0",
    "--set", "collection.rand_episodes=2", "--set", "collection.rand_duration=2.0",
    "--set", "study.plants=['kinematic']", "--set", "study.paths=['sine']",
    "--set", "study.controllers=['mppi','dob-mppi','icode-mppi']", "--set", "study.residuals=['icode']",
    "--set", "study.seeds=[0,1]", "--set", "study.training_seeds=[0,1]", "--set", "study.paper_seeds=[]",
    "--set", "study.paper_protocol=[]", "--set", "study.csv_paths=[]", "--set", "study.variants=[]",
    "--set", "study.videos=false", "--set", "study.decomposition=[0,1]",
)  # fmt: skip
RECORD_KEYS = ("plant", "scenario", "path", "controller", "evaluation", "condition", "training_seed", "lost",
               "rmse_position", "rmse_x", "rmse_y")  # fmt: skip


def _recompute(episodes: list[dict], c: dict) -> float | None:
    """The rule, from the records alone: the learned runs of the cell, each with the baseline's run
    at its condition; the mean of each side over the pairs where neither was lost, their ratio."""
    at = {(e["condition"], e["seed"]): e for e in episodes if e["controller"] == c["baseline"]
          and (e["plant"], e["scenario"], e["path"]) == (c["plant"], c["scenario"], c["path"])}  # fmt: skip
    pairs = [
        (e, at[(e["condition"], e["seed"])])
        for e in episodes
        if (e["plant"], e["scenario"], e["path"], e["evaluation"], e["controller"]) ==
        (c["plant"], c["scenario"], c["path"], c["evaluation"], c["controller"])
        and (e["condition"], e["seed"]) in at
    ]  # fmt: skip
    kept = [(a["rmse_position"], b["rmse_position"]) for a, b in pairs if not a["lost"] and not b["lost"]]
    return np.mean([a for a, _ in kept]) / np.mean([b for _, b in kept]) if kept else None


def test_a_study_of_two_training_seeds_records_its_episodes_and_its_ratios_recompute(cli, tmp_path):
    out = tmp_path / "study"
    code, _, err = cli("study", *TWO_SEEDS, "--workers", "2", "--out", out)
    assert code == 0, err
    episodes = {f.stem: json.loads(f.read_text()) for f in sorted((out / "episodes").glob("*.json"))}
    assert sorted(episodes) == sorted(
        [f"kinematic_sine_{c}_s{s}" for c in ("mppi", "dob-mppi", "icode-mppi") for s in (0, 1)]
        + [f"kinematic_sine_icode-mppi_t1_s{s}" for s in (0, 1)]
    )
    for name, e in episodes.items():
        assert all(k in e for k in RECORD_KEYS), name
        assert (e["plant"], e["scenario"], e["path"], e["evaluation"]) == ("kinematic", "paper", "sine", "unseen")
        assert e["training_seed"] == ((1 if "_t1_" in name else 0) if "icode" in name else None)
        assert isinstance(e["lost"], bool) and e["lost"] == lost(e, 5.0)
    assert episodes["kinematic_sine_mppi_s1"]["condition"] == episodes["kinematic_sine_icode-mppi_t1_s1"]["condition"]
    assert episodes["kinematic_sine_mppi_s0"]["condition"] != episodes["kinematic_sine_mppi_s1"]["condition"]
    summary = json.loads((out / "summary.json").read_text())
    compared = summary["comparisons"]
    assert [(c["controller"], c["baseline"]) for c in compared] == [("icode-mppi", "mppi"), ("icode-mppi", "dob-mppi")]
    for c in compared:
        assert c["training_seeds"] == [0, 1] and c["pairs"] == 4
        expected = _recompute(list(episodes.values()), c)
        assert (c["ratio"] is None) == (expected is None)
        if expected is not None:
            assert abs(c["ratio"] - expected) < 1e-6 and c["ci"][0] <= c["ratio"] <= c["ci"][1]
    _check_time_split(cli, out, episodes, compared)
    _check_floor(cli, out, episodes)
    _check_anatomy(cli, out, episodes)
    table2 = (out / "tables" / "table2.md").read_text()
    assert "2 training seeds × 2 seeds" in table2
    map_md = (out / "tables" / "map.md").read_text()
    assert "| icode-mppi |" in map_md and "| dob-mppi |" in map_md  # every method, no best-of
    models = sorted(p.name.rsplit("-", 1)[0] for p in (out / "models").iterdir() if p.is_dir())
    assert models == ["kinematic_sine_icode-transfer"] * 2


def _check_time_split(cli, out, episodes: dict, compared: list[dict]) -> None:
    """``time-split``: over the whole lap it gives the study's own comparisons; its two windows'
    mean squares make up the lap's, episode by episode."""
    from experiments.analysis.time_split import position_errors, split_comparisons, window_rmse

    entries = split_comparisons(out, 1.0, "dob-mppi")
    study = [c for c in compared if c["baseline"] == "dob-mppi"]
    assert [(e["controller"], e["pairs"], e["lost"]) for e in entries] == [
        (c["controller"], 4, c["lost"]) for c in study
    ]
    assert entries[0]["whole"]["ratio"] == pytest.approx(study[0]["ratio"], rel=1e-9)
    assert entries[0]["whole"]["ci"] == pytest.approx(study[0]["ci"], rel=1e-9)
    assert entries[0]["before"]["ratio"] != entries[0]["after"]["ratio"]
    for name, record in episodes.items():
        log = position_errors(out / "episodes" / f"{name}.npz")
        t = log[0]
        whole, before, after = (
            window_rmse(log, a, b) for a, b in ((-math.inf, math.inf), (-math.inf, 1.0), (1.0, math.inf))
        )
        assert whole == pytest.approx(record["rmse_position"], rel=1e-9), name
        n, first = len(t), int((t < 1.0).sum())
        assert 0 < first < n and first * before**2 + (n - first) * after**2 == pytest.approx(n * whole**2, rel=1e-9)
    code, text, err = cli("time-split", out, "--split", "1")
    assert code == 0, err
    assert (
        text.startswith("Written by `mjx-vehicle time-split ")
        and "| kinematic | paper | sine | unseen | icode-mppi | 4 (" in text
    )
    assert cli("time-split", out, "--split", "0")[0] == 2
    assert cli("time-split", out, "--baseline", "oracle-mppi")[0] == 2  # it compared nothing with that


def _check_floor(cli, out, episodes: dict) -> None:
    """The study's floor, and ``floor``: at each condition, nominal MPPI on a plant its model
    describes exactly (one-step error at round-off) from the same start, one run whichever
    controller's task it was read from; the ratio is of their means; the study's summary, first
    screen and floor table say it against each baseline; ``floor`` reuses the study's runs."""
    from experiments.analysis.floor import FLOOR, floor_comparisons
    from experiments.configuration.config import dumps
    from experiments.study.summarize import load_study
    from experiments.study.vocabulary import floor_config, floor_name

    floors = {f.stem: json.loads(f.read_text()) for f in sorted((out / "floor").glob("*.json"))}
    assert sorted(floors) == ["kinematic_sine_exact-model_s0", "kinematic_sine_exact-model_s1"]  # the study's own
    _, plan_, _, _ = load_study(out)
    for ep in (e for e in plan_.episodes.values() if not e.training):  # mppi's task and dob-mppi's: one floor
        assert dumps(floor_config(ep.config)) == dumps(plan_.floors[floor_name(ep)].config), ep.name
    stamp = (out / "floor" / "kinematic_sine_exact-model_s0.json").stat().st_mtime_ns
    (entry,) = floor_comparisons(out, "dob-mppi", 1.0)
    summary = json.loads((out / "summary.json").read_text())
    (line,) = summary["headline"]  # icode-mppi against mppi (it rides on no observer)
    mppi = next(c for c in summary["floor_comparisons"] if c["baseline"] == "mppi")
    assert line.endswith(
        f"The floor, MPPI's own error with nothing to mismatch and δ(t) off (no prediction model is expected"
        f" below it), is sine {mppi['ratio']:.2f}× mppi."
    )
    for name, f in floors.items():
        base = episodes[name.replace(FLOOR, "dob-mppi")]
        assert f["controller"] == FLOOR and (f["condition"], f["seed"]) == (base["condition"], base["seed"])
        assert max(f["one_step_rmse"]) < 1e-4 < max(base["one_step_rmse"])  # exact; δ(t) was the mismatch
        pair = (("floor", name), ("episodes", name.replace(FLOOR, "dob-mppi")))
        start = [np.load(out / d / f"{n}.npz")["state"][0] for d, n in pair]
        np.testing.assert_allclose(*start, atol=1e-9)  # the same drawn start offset
    for baseline in ("mppi", "dob-mppi"):
        expected = np.mean([f["rmse_position"] for f in floors.values()]) / np.mean(
            [episodes[n.replace(FLOOR, baseline)]["rmse_position"] for n in floors]
        )
        (study,) = [c for c in summary["floor_comparisons"] if c["baseline"] == baseline]
        assert study["pairs"] == 2 and study["ratio"] == pytest.approx(expected, rel=1e-9), baseline
        assert f"| {baseline} | 2 (0) | {study['ratio']:.2f} [" in (out / "tables" / "floor.md").read_text()
    assert "<h2>The floor: MPPI's own error, with nothing to mismatch</h2>" in (out / "report.html").read_text()
    assert entry["pairs"] == 2 and entry["whole"]["ratio"] == pytest.approx(study["ratio"], rel=1e-9)
    assert entry["whole"]["ratio"] < 1 and [c["controller"] for c in entry["learned"]] == ["icode-mppi"]
    code, text, err = cli("floor", out, "--split", "1")
    assert code == 0, err
    assert text.startswith("Written by `mjx-vehicle floor ") and "| kinematic | paper | sine | unseen | 2 (0) |" in text
    assert (out / "floor" / "kinematic_sine_exact-model_s0.json").stat().st_mtime_ns == stamp  # reused, not rerun
    assert cli("floor", out, "--baseline", "oracle-mppi")[0] == 2  # the study has no run of it
    _check_floor_variants(cli, out, episodes, entry)


def _check_anatomy(cli, out, episodes: dict) -> None:
    """``anatomy``: along- and cross-track parts that make up the position error past the split
    (Pythagoras, point by point), the lap's RMSE as its record has it, the early share as the two
    windows' squares give it; the floor's runs beside the study's; bad input exits 2."""
    from experiments.analysis.anatomy import anatomy, lap_anatomy
    from experiments.analysis.time_split import position_errors, window_rmse
    from experiments.study.summarize import load_study

    _, plan_, _, _ = load_study(out)
    for name, record in episodes.items():
        vehicle = plan_.episodes[name].config.vehicle
        lap = lap_anatomy(out / "episodes" / f"{name}.npz", vehicle.u_min, vehicle.u_max, 1.0)
        log = position_errors(out / "episodes" / f"{name}.npz")
        after, before = window_rmse(log, 1.0, math.inf), window_rmse(log, -math.inf, 1.0)
        assert lap["along"] ** 2 + lap["across"] ** 2 == pytest.approx(after**2, rel=1e-9), name
        assert (
            lap["rmse"] == pytest.approx(record["rmse_position"], rel=1e-9) and abs(lap["along_mean"]) <= lap["along"]
        )
        n, first = len(log[0]), int((log[0] < 1.0).sum())
        assert lap["early"] == pytest.approx(first * before**2 / (n * lap["rmse"] ** 2), rel=1e-9)
        assert 0 <= lap["bound_a"] <= 1 and 0 <= lap["bound_b"] <= 1
    entries = anatomy(out, 1.0)
    assert [(e["controller"], e["runs"]) for e in entries] == [
        ("mppi", 2), ("dob-mppi", 2), ("icode-mppi", 4), ("exact-model", 2)
    ]  # fmt: skip
    exact = entries[-1]
    assert exact["rmse"] == pytest.approx(np.mean([f["rmse_position"] for f in json.loads(
        (out / "summary.json").read_text())["floors"].values()]), rel=1e-9)  # fmt: skip
    code, text, err = cli("anatomy", out, "--split", "1", "--controllers", "dob-mppi,exact-model")
    assert code == 0, err
    assert (
        text.startswith("Written by `mjx-vehicle anatomy ")
        and "| kinematic | paper | sine | unseen | dob-mppi | 2 (0) |" in text
    )
    assert "icode-mppi" not in text.split("\n", 4)[-1]
    assert cli("anatomy", out, "--split", "-1")[0] == 2 and cli("anatomy", out, "--controllers", "nope")[0] == 2


def _check_floor_variants(cli, out, episodes: dict, entry: dict) -> None:
    """``floor --set / --seeds``: both sides driven again; a setting that changes nothing gives the
    study's baseline runs to the last digit and the same ratio; other seeds give other conditions."""
    from experiments.analysis.floor import floor_comparisons, variant_tag
    from experiments.study.summarize import load_study

    _, plan_, _, _ = load_study(out)
    same = f"mppi.num_samples={plan_.episodes['kinematic_sine_dob-mppi_s0'].config.mppi.num_samples}"
    (again,) = floor_comparisons(out, "dob-mppi", 1.0, settings=[same])
    folder = out / "floor" / variant_tag(None, [same])
    for name in ("kinematic_sine_dob-mppi_s0", "kinematic_sine_dob-mppi_s1"):
        rerun = json.loads((folder / f"{name}.baseline.json").read_text())
        assert rerun["rmse_position"] == episodes[name]["rmse_position"] and rerun["seed"] == episodes[name]["seed"]
    assert again["whole"]["ratio"] == pytest.approx(entry["whole"]["ratio"], rel=1e-12) and again["learned"] == []
    (other,) = floor_comparisons(out, "dob-mppi", 1.0, seeds=[5000001])
    (run,) = [json.loads(f.read_text()) for f in (out / "floor" / variant_tag([5000001], [])).glob("*.baseline.json")]
    assert run["seed"] == 5000001 and run["condition"] not in {e["condition"] for e in episodes.values()}
    assert other["pairs"] == 1 and other["whole"]["ratio"] != entry["whole"]["ratio"]
    code, text, err = cli("floor", out, "--seeds", "5000001", "--split", "1")
    assert code == 0 and "Both sides driven here" in text, err
    assert cli("floor", out, "--seeds", "1,x")[0] == 2 and cli("floor", out, "--set", "mppi.nope=1")[0] == 2


def test_the_floor_is_the_task_on_the_kinematic_bicycle_without_its_mismatch():
    from experiments.analysis.floor import floor_config
    from experiments.configuration.config import PlantConfig, load_config

    cfg = load_config("quick", flags={"plant": {"name": "mujoco-car"}, "scenario": "car"})
    cfg = dataclasses.replace(cfg, disturbance=dataclasses.replace(cfg.disturbance, enabled=True))
    exact = floor_config(with_controller(cfg, "icode-dob-mppi"))
    assert exact.plant == PlantConfig() and not exact.disturbance.enabled and exact.controller.name == "mppi"
    for section in ("path", "vehicle", "mppi", "cost", "condition", "episode"):
        assert getattr(exact, section) == getattr(cfg, section), section
    assert (exact.path.speed_scale, exact.seed, exact.duration) == (1.3, cfg.seed, cfg.duration)  # the car's task


def _entry(path, ratio, ci, controller="icode-mppi", baseline="mppi", lost=0, baseline_lost=0, trained_on=None):
    return {
        "plant": "mujoco-car", "scenario": "car", "path": path, "evaluation": "unseen" if trained_on is None
        else "other-path", "controller": controller, "baseline": baseline, "trained_on": trained_on or path,
        "model": "transfer", "n": 9, "pairs": 9, "conditions": 3, "lost": lost, "baseline_lost": baseline_lost,
        "ratio": ratio, "ci": ci, "training_seeds": [0, 1, 2],
    }  # fmt: skip


def test_the_first_screens_findings_say_better_or_worse_only_where_the_interval_excludes_one():
    from experiments.study.report.headline import headline

    entries = [
        _entry("ellipse", 0.8, [0.7, 0.9]),
        _entry("sine", 1.2, [1.1, 1.3], lost=1),
        _entry("figure8", 0.95, [0.85, 1.05]),
        _entry("lane_change", None, None, baseline_lost=2, trained_on="figure8"),
        _entry("ellipse", 0.9, [0.8, 0.95], baseline="dob-mppi"),  # icode-mppi rides on no observer: not said
        _entry("ellipse", 0.5, [0.4, 0.6], controller="icode-dob-mppi", baseline="dob-mppi"),
    ]
    lines = headline(entries, transfer_phases=True)
    assert len(lines) == 2
    first, second = lines
    assert first.startswith("mujoco-car@car, at unseen conditions: icode-mppi (transfer model) against mppi is ")
    assert "better on 1 of 4 paths (ellipse 0.80× [0.70, 0.90])" in first
    assert "worse on 1 (sine 1.20× [1.10, 1.30], lost 1/9)" in first  # its lost runs beside its ratio
    assert "not distinguishable on 1 (figure8 0.95× [0.85, 1.05])" in first
    assert "without a ratio on 1 (lane_change (held out; figure8's models) (baseline lost 2/3))" in first
    assert "lost 1 of 36 runs (mppi 2 of 12); 3 training seeds." in first
    assert "icode-dob-mppi (transfer model) against dob-mppi is better on 1 of 1 paths" in second
    # lost in more than half its runs: no verdict, whatever the ratio of the runs that survived
    (line,) = headline([_entry("figure8", 0.3, [0.2, 0.4], lost=5), _entry("sine", 0.3, [0.2, 0.4], lost=4)])
    said = "better on 1 of 2 paths (sine 0.30× [0.20, 0.40], lost 4/9), without a ratio on 1 (figure8 (lost 5/9))"
    assert said in line
    assert headline([]) == ["No learned controller or observer was compared with a baseline in this study."]
    many = [_entry("ellipse", 0.8, [0.7, 0.9], controller=f"kind{k}-mppi") for k in range(8)]
    lines = headline(many)  # at most 6 lines, the first 5 groups in their fixed order, then how many more
    assert len(lines) == 6 and lines[-1].startswith("3 more such findings") and "kind4-mppi" in lines[4]


def test_a_units_seconds_are_logged_apart_from_its_files(tmp_path):
    from experiments.study.store import SECONDS, TIMINGS, Store
    from experiments.study.units import timed

    store = Store(tmp_path, tmp_path / "models")
    (tmp_path / "decompositions").mkdir()
    files = timed(lambda: {"decomposition.json": b'{"state_share": 0.1, "clock_share": 0.9}'})
    assert float(files[SECONDS]) >= 0
    store.write("decomposition", "kinematic_sine", files)
    assert sorted(p.name for p in (tmp_path / "decompositions").iterdir()) == ["kinematic_sine.json"]
    store.write("decomposition", "kinematic_sine", {**files, SECONDS: b"2.5"})  # run again: the last one counts
    (tmp_path / TIMINGS).open("a").write("not json\n")
    assert store.seconds() == {("decomposition", "kinematic_sine"): 2.5}


def test_the_recommended_controller_is_the_lowest_acceptance_rmse_over_trainings_that_measured_both():
    """``summary.json`` ``recommended``: read from the trainings' acceptance reports alone (choice
    laps), transfer trainings only, the mean over those that drove both candidates; ties and no
    such training give the paper's ICODE-MPPI."""
    from types import SimpleNamespace

    from experiments.configuration.study import StudyConfig
    from experiments.study.report.recommend import recommendations

    def report(learned, observed=None, kind="icode"):
        acceptance = {"tries": [{"scale": 1.0, "rmse_position": 9.0}, {"scale": 0.5, "rmse_position": learned}]}
        if observed is not None:
            acceptance["observed"] = {"tries": [{"scale": 1.0, "rmse_position": observed}]}
        return {"kind": kind, "acceptance": acceptance}

    def choose(reports, protocol="transfer", controllers=("mppi", "dob-mppi", "icode-mppi", "icode-dob-mppi")):
        trainings = {
            f"t{i}": SimpleNamespace(plant="car", protocol=protocol, kind=r["kind"]) for i, r in enumerate(reports)
        }
        store = SimpleNamespace(training=lambda key: reports[int(key[1:])])
        study = StudyConfig(plants=("kinematic",), controllers=controllers, residuals=("icode",))
        return recommendations(study, SimpleNamespace(trainings=trainings), store)

    chosen, basis = choose([report(0.3, 0.2), report(0.3, 0.5), report(0.1)])  # the last measured one only
    assert chosen == {"car": "icode-mppi"} and basis["car"]["trainings"] == 2  # 0.3 against 0.35
    assert basis["car"]["mean_rmse_position"] == {"icode-mppi": 0.3, "icode-dob-mppi": 0.35}
    assert choose([report(0.3, 0.2), report(0.3, 0.3)])[0] == {"car": "icode-dob-mppi"}
    assert choose([report(0.3, 0.3)])[0] == {"car": "icode-mppi"}  # a tie: the paper's method
    assert choose([report(0.3, 0.1)], controllers=("mppi", "icode-mppi"))[0] == {"car": "icode-mppi"}
    assert choose([report(0.3, 0.1)], protocol="paper") == ({}, {})  # Table II's models choose nothing
    # two residual kinds, each over its own trainings (the same acceptance laps): the lower mean wins
    two = [report(0.3, 0.25), report(0.2, kind="node")]
    assert choose(two, controllers=("mppi", "dob-mppi", "icode-mppi", "icode-dob-mppi", "node-mppi"))[0] == {
        "car": "node-mppi"
    }
    assert choose(two)[0] == {"car": "icode-dob-mppi"}  # node-mppi not studied


def test_the_first_screen_compares_a_learned_model_with_the_observer_it_rides_on():
    from experiments.study.report.headline import _baseline_of

    assert _baseline_of("icode-dob-mppi") == ["mppi", "dob-mppi"]
    assert _baseline_of("icode-time-dob-mppi") == ["mppi", "dob-mppi"]
    assert _baseline_of("icode-hdob-mppi") == ["mppi", "hdob-mppi"]
    assert _baseline_of("icode-adapt-mppi") == _baseline_of("icode-mppi") == ["mppi"]


def test_the_floor_table_counts_the_baselines_lost_runs_beside_the_exact_models():
    from experiments.analysis.floor import table

    held, lost = _entry("sine", 0.34, [0.30, 0.38], baseline="dob-mppi"), _entry("figure8", None, None, baseline_lost=2)
    entries = [{**c, "whole": c, "after": c, "floor_m": 0.06, "baseline_m": 0.18, "learned": []} for c in (held, lost)]
    text = table(entries, 5.0, "dob-mppi", "mjx-vehicle floor runs/x")
    assert "| mujoco-car | car | sine | unseen | 9 (0) | 0.180 | 0.060 | 0.34 [0.30, 0.38] |" in text
    assert (
        "| mujoco-car | car | figure8 | unseen | 9 (0; dob-mppi lost 2) | 0.180 | 0.060 | baseline lost 2/3 |" in text
    )
