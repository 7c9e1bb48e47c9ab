"""The study pipeline: train → evaluate → report, the model cache, resume (also after kill -9),
recorded failures, and the Ray executor (same tables as the local one)."""

from __future__ import annotations

import csv
import html
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mjx_vehicle.errors import UsageError

REPO = Path(__file__).resolve().parents[1]

# A study small enough for the default suite: kinematic plant, two paths, 2 s episodes, K = 64,
# a tiny residual trained on two short D_rand episodes and one aggregation round.
TINY = (
    "--duration", "2.0",
    "--set", "mppi.num_samples=64", "--set", "mppi.horizon=10",
    "--set", "residual.hidden=[16,16]",
    "--set", "training.epochs=3", "--set", "collection.rounds=1",
    "--set", "collection.rand_episodes=2", "--set", "collection.rand_duration=2.0",
    "--set", "study.plants=['kinematic']", "--set", "study.paths=['ellipse','sine']",
    "--set", "study.controllers=['mppi','dob-mppi','icode-mppi','icode-dob-mppi']",
    "--set", "study.residuals=['icode']", "--set", "study.seeds=[0,1]", "--set", "study.paper_seeds=[0]",
    "--set", "study.training_seeds=[0]",  # one training seed here; several: test_study_statistics.py
    "--set", "study.csv_paths=['paths/lane_change.csv']", "--set", "study.variants=[]",
    "--set", "study.videos=false",  # videos: tests/test_video.py and the slow browser test
    "--set", "study.decomposition=[2,1,2]",
)  # fmt: skip
NO_LEARNING = (
    "--duration", "1.0", "--set", "mppi.num_samples=64", "--set", "mppi.horizon=10",
    "--set", "study.paths=['ellipse','sine']", "--set", "study.seeds=[0,1]", "--set", "study.plants=['kinematic']",
    "--set", "study.controllers=['mppi','oracle-mppi']", "--set", "study.residuals=[]",
    "--set", "study.paper_seeds=[]", "--set", "study.csv_paths=[]",
)  # fmt: skip
TABLES = ("table2", "full", "transfer", "training", "map")


def tables(out: Path) -> dict[str, str]:
    return {f.name: f.read_text() for f in sorted((out / "tables").iterdir())}


def summary_rows(out):
    return json.loads((out / "summary.json").read_text())["table"]


def test_a_study_trains_evaluates_transfers_and_reports(cli, tmp_path):
    out = tmp_path / "study"
    code, _, err = cli("study", *TINY, "--workers", "2", "--out", out)
    assert code == 0, err
    models = sorted(p.name for p in (out / "models").iterdir() if p.is_dir())
    assert [m.rsplit("-", 1)[0] for m in models] == [  # the transfer model, and the paper's on this plant
        "kinematic_ellipse_icode-paper",
        "kinematic_ellipse_icode-transfer",
        "kinematic_sine_icode-paper",
        "kinematic_sine_icode-transfer",
    ]
    assert all(
        (out / "models" / m / "model.pt").is_file() and (out / "models" / m / "training.json").is_file() for m in models
    )
    names = {p.stem for p in (out / "episodes").glob("*.json")}
    assert "kinematic_sine_icode-mppi_s1" in names  # (b) an unseen phase
    assert "kinematic_sine_icode-mppi_paper-model_s1" in names  # (b′) the paper's model there
    assert "kinematic_sine_icode-dob-mppi_paper_s0" in names  # (a) the trained realisation
    assert "kinematic_sine_icode-mppi_paper_from-ellipse_s0" in names  # (c) another path
    assert "kinematic_lane_change_icode-mppi_paper_from-sine_s0" in names  # (c) a CSV path
    assert "kinematic_lane_change_dob-mppi_paper_s0" in names  # its baselines
    # 2 paths × (4 controllers × 2 seeds + the paper's model: 2 learned × 2 seeds + 4 at the paper's
    # phase) + 2 learned × 2 other-path runs per built-in path + the CSV path (2 baselines + 2 learned × 2 models)
    assert len(names) == 2 * (8 + 4 + 4) + 2 * 2 + (2 + 4)

    t = tables(out)
    for name in TABLES:
        assert f"{name}.md" in t and f"{name}.csv" in t
    assert "| kinematic | Ellipse | ICODE-MPPI (paper) | 0.448 | 0.171 | 0.244 | published |" in t["table2.md"]
    assert "ICODE-MPPI, unseen conditions" in t["table2.md"] and "MPPI, paper's realisation" in t["table2.md"]
    transfer = t["transfer.md"]
    kinds = ("(a) trained and tested at the paper's realisation", "(b) unseen conditions", "(b′) the paper's model")
    for evaluation in (*kinds, "(c) path not trained on"):
        assert evaluation in transfer
    assert "÷ dob-mppi" in transfer and "lane_change" in transfer
    # the decomposition of each plant and path, beside every learned row (none on the CSV path)
    assert "State / clock share" in transfer and "decomposition.md" in t
    decompositions = json.loads((out / "summary.json").read_text())["decompositions"]
    assert sorted(decompositions) == ["kinematic_ellipse", "kinematic_sine"]
    for d in decompositions.values():
        assert d["windows"] > 0 and abs(d["clock_share"] - 1.0) < 0.05  # the kinematic plant: δ(t) is all of it
        assert f"{d['state_share']:.2f} / {d['clock_share']:.2f}" in transfer
        assert d["seeds"] == 2 and len(d["state_share_per_seed"]) == 2 and d["state_share_seed_std"] >= 0
    assert t["decomposition.md"].count("× 2 seeds") == 2 and t["decomposition.md"].count("(seeds ± ") == 4
    assert "better than nominal MPPI in" in t["where_icode_loses.md"]
    with open(out / "tables" / "map.csv") as f:  # the map: every learned method and observer, no best-of
        lines = list(csv.DictReader(f))
    assert [(m["Plant"], m["Trajectory"], m["Method"]) for m in lines] == [
        ("kinematic", p, c) for p in ("ellipse", "sine") for c in ("icode-mppi", "icode-dob-mppi", "dob-mppi")
    ]
    rows = {(r["path"], r["controller"], r["evaluation"], r["model"]): r for r in summary_rows(out)}
    assert all(r["failed"] <= r["lost"] <= r["runs"] for r in rows.values())  # lost: failed, or far behind
    compared = json.loads((out / "summary.json").read_text())["comparisons"]
    from experiments.study.report.comparisons import ratio_text

    for m in lines:
        model = "transfer" if m["Method"].startswith("icode") else ""
        r = rows[(m["Trajectory"], m["Method"], "phases", model)]
        assert m["Lost"] == f"{r['lost']}/{r['runs']}"
        if model:  # its paired ratios, as summary.json has them
            c = next(c for c in compared if (c["path"], c["controller"], c["evaluation"], c["model"], c["baseline"])
                     == (m["Trajectory"], m["Method"], "unseen", "transfer", "dob-mppi"))  # fmt: skip
            assert m["÷ observer [95% CI]"] == f"dob-mppi {ratio_text(c)}"
        assert (
            m["State / clock share"] == f"{decompositions['kinematic_' + m['Trajectory']]['state_share']:.2f} / "
            f"{decompositions['kinematic_' + m['Trajectory']]['clock_share']:.2f}"
        )
    assert (out / "figures" / "map.png").stat().st_size > 5000 and "The map: who wins where" in (
        out / "report.html"
    ).read_text()
    for stem in ("trajectories_kinematic_ellipse", "error_kinematic_sine", "boxplot_kinematic", "kde_kinematic"):
        assert (out / "figures" / f"{stem}.png").stat().st_size > 5000
    page = (out / "report.html").read_text()
    # the map's figure twice: on the first screen, after the findings and before Table II, and among the figures
    assert page.count("data:image/png;base64,") == len(list((out / "figures").glob("*.png"))) + 1
    assert page.index("<h2>Findings</h2>") < page.index('alt="map"') < page.index("<h2>Table II")
    assert page.index("<h1>") < page.index("<h2>Findings</h2>") == page.index("<h2>")  # the first section
    headline = json.loads((out / "summary.json").read_text())["headline"]
    assert headline and all(f"<li>{html.escape(h)}</li>" in page for h in headline)
    assert "icode-mppi (transfer model) against mppi" in " ".join(headline)
    assert "Where ICODE-MPPI loses" in page and "Transfer" in page
    summary = json.loads((out / "summary.json").read_text())
    assert summary["errors"] == {} and len(summary["episodes"]) == len(names)
    # no training tested icode-dob-mppi (collection.accept_observed is off here): no candidate but the paper's method
    basis = summary["recommendation"]["kinematic"]
    assert summary["recommended"] == {"kinematic": "icode-mppi"} and set(basis["mean_rmse_position"]) == {"icode-mppi"}
    assert basis["trainings"] > 0
    # written once the trainings were done, before any evaluation episode ran, and what the summary recomputes
    record = summary["recommendation_record"]
    assert record == {"written": True, "before_evaluation": True, "episodes_done": 0, "same": True}
    from experiments.study.summarize import held_out, summarize

    text = summarize(out)  # the one aggregator, from the study directory
    assert t["table2.md"] in text and t["transfer.md"] in text
    assert "| kinematic | ellipse | icode |" in held_out(out / "models")

    # the same study again: everything is done, nothing reruns, the tables come out the same
    stamp = (out / "episodes" / "kinematic_sine_mppi_s0.npz").stat().st_mtime_ns
    code, _, err = cli("study", *TINY, "--workers", "2", "--out", out)
    assert code == 0 and "resuming:" in err
    assert (out / "episodes" / "kinematic_sine_mppi_s0.npz").stat().st_mtime_ns == stamp
    assert tables(out) == t


@pytest.mark.slow  # the suite's time on CI; `.ci/run` runs it after
def test_trained_models_are_cached_by_the_config_that_made_them(cli, tmp_path):
    cache = tmp_path / "models"
    first = ("--set", "study.paths=['sine','ellipse']", "--set", "study.seeds=[0]")
    assert cli("study", *TINY, *first, "--models", cache, "--out", tmp_path / "a")[0] == 0
    made = {p.name: p.stat().st_mtime_ns for p in cache.iterdir()}
    # another study (other seeds, other controllers) reuses both models: no training runs
    code, _, err = cli("study", *TINY, "--set", "study.seeds=[1]", "--models", cache, "--out", tmp_path / "b")
    assert code == 0, err
    assert "train " not in err and {p.name: p.stat().st_mtime_ns for p in cache.iterdir()} == made
    # a change to what the model depends on trains new ones beside them
    code, _, err = cli("study", *TINY, "--set", "training.lr=1e-3", "--models", cache, "--out", tmp_path / "c")
    assert code == 0 and err.count("train kinematic_") == 4  # 2 paths × the transfer and the paper protocol
    assert len([p for p in cache.iterdir() if p.is_dir()]) == 8


def test_a_failed_unit_is_recorded_and_what_needs_it_fails_without_running(tmp_path):
    from experiments.study.executors import InlineExecutor
    from experiments.study.scheduler import Unit, execute
    from experiments.study.store import Store
    from experiments.study.units import episode_unit, train_unit

    store = Store(tmp_path, tmp_path / "models")
    for sub in ("episodes", "videos", "models"):
        (tmp_path / sub).mkdir()
    units = [
        Unit("train", "broken", (), lambda: (train_unit, ("duration = -1\n",))),
        Unit("episode", "needs_it", (("train", "broken"),), lambda: (episode_unit, ("",))),
        Unit("episode", "bad_config", (), lambda: (episode_unit, ("[nope]\nx = 1\n",))),
    ]
    execute(units, store, InlineExecutor())
    assert "duration must be > 0" in store.error("train", "broken")
    assert store.error("episode", "needs_it") == "needs train broken, which failed"
    assert "unknown config key nope" in store.error("episode", "bad_config")
    assert all(store.done(u.kind, u.name) for u in units)  # recorded: a resumed study does not retry them


def test_episodes_wait_until_the_trainings_are_done_and_the_recommendation_is_written(tmp_path):
    """The scheduler calls ``before_episodes`` once, when no training is left, and starts no episode
    before it: an episode that needs nothing and is listed first still runs after the training."""
    from experiments.study.executors import InlineExecutor
    from experiments.study.scheduler import Unit, execute
    from experiments.study.store import Store
    from experiments.study.units import episode_unit, train_unit

    store = Store(tmp_path, tmp_path / "models")
    for sub in ("episodes", "videos", "models"):
        (tmp_path / sub).mkdir()
    units = [
        Unit("episode", "first", (), lambda: (episode_unit, ("[nope]\nx = 1\n",))),
        Unit("train", "t", (), lambda: (train_unit, ("duration = -1\n",))),
    ]
    seen = []
    state = ("train", "t"), ("episode", "first")
    execute(units, store, InlineExecutor(), lambda: seen.append(tuple(store.done(*k) for k in state)))
    assert seen == [(True, False)] and store.done("episode", "first")
    execute(units, store, InlineExecutor(), lambda: seen.append("again"))  # resumed, all done: called at once
    assert seen == [(True, False), "again"]


def test_a_study_refuses_another_config_and_force_starts_over(cli, tmp_path):
    out = tmp_path / "study"
    assert cli("study", *NO_LEARNING, "--out", out)[0] == 0
    code, _, err = cli("study", *NO_LEARNING, "--seed", "5", "--out", out)
    assert code == 2 and "different config" in err and "--force" in err
    code, _, err = cli("study", *NO_LEARNING, "--seed", "5", "--force", "--out", out)
    assert code == 0, err
    assert "seed = 5" in (out / "config.toml").read_text()
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    code, _, err = cli("study", *NO_LEARNING, "--force", "--out", tmp_path / "other")
    assert code == 2 and "holds no study" in err and (tmp_path / "other" / "notes.txt").exists()


def test_a_study_trains_no_residual_that_no_selected_controller_uses():
    from experiments.configuration.config import load_config
    from experiments.study.plan import plan

    def trainings(controllers: str) -> list[str]:
        cfg = load_config("quick", overrides=[f"study.controllers={controllers}", "study.plants=['kinematic']"])
        return sorted(t.kind for t in plan(cfg, {"kinematic": cfg}).trainings.values())

    assert trainings("['mppi','dob-mppi']") == []  # study.residuals still names icode
    # 3 paths × the transfer and the paper protocol × the quick preset's 3 training seeds
    assert trainings("['mppi','icode-dob-mppi']") == ["icode"] * 18


def test_a_training_s_key_changes_with_the_training_code_s_revision(tmp_path):
    """A resumed study or a shared model cache must not reuse a model that today's training code
    would not make: the key hashes the training code's revision with the config; a study records
    its revision, and one that records none (written before) is read at revision 1."""
    import json

    from experiments.configuration.config import load_config
    from experiments.study.plan import TRAINING_REVISION, plan, written_revision

    cfg = load_config("quick", overrides=["study.controllers=['icode-mppi']", "study.plants=['kinematic']"])
    now = plan(cfg, {"kinematic": cfg})
    keys = sorted(now.trainings)
    assert now.training_revision == TRAINING_REVISION and keys == sorted(plan(cfg, {"kinematic": cfg}).trainings)
    for revision in (1, TRAINING_REVISION + 1):
        moved = sorted(plan(cfg, {"kinematic": cfg}, revision).trainings)
        assert len(moved) == len(keys) == 18 and not set(moved) & set(keys)
        assert [k.rsplit("-", 1)[0] for k in moved] == [k.rsplit("-", 1)[0] for k in keys]  # names kept
    assert written_revision(tmp_path) == TRAINING_REVISION  # no summary yet: today's
    (tmp_path / "summary.json").write_text(json.dumps({"episodes": {}}))
    assert written_revision(tmp_path) == 1
    (tmp_path / "summary.json").write_text(json.dumps({"training_revision": 7}))
    assert written_revision(tmp_path) == 7


def test_video_plants_picks_the_plants_that_get_side_by_side_videos():
    from experiments.configuration.config import load_config
    from experiments.study.plan import plan
    from mjx_vehicle.errors import UsageError

    def videos(*overrides: str) -> list[str]:
        cfg = load_config("quick", overrides=["study.residuals=['icode']", "study.controllers=['mppi','icode-mppi']",
                                              *overrides])  # fmt: skip
        plants = {p: load_config("quick", plant=p) for p in cfg.study.plants}
        return sorted(v.plant for v in plan(cfg, plants).videos.values())

    assert videos() == ["kinematic"] * 3 + ["mujoco-car"] * 3  # every plant by default, one per path
    assert videos("study.video_plants=['mujoco-car']") == ["mujoco-car"] * 3
    assert videos("study.videos=false") == []
    with pytest.raises(UsageError, match="video_plants"):
        videos("study.video_plants=['mujoco-carr']")


def test_each_video_is_queued_right_after_the_episodes_it_needs():
    """Units start in list order: a video listed after every episode ran alone at the end of a
    study while the other worker idled."""
    from experiments.configuration.config import load_config
    from experiments.study.plan import plan
    from experiments.study.scheduler import make_units

    cfg = load_config("quick", overrides=["study.residuals=['icode']", "study.controllers=['mppi','icode-mppi']"])
    plants = {p: load_config("quick", plant=p) for p in cfg.study.plants}
    plan_ = plan(cfg, plants)
    units = make_units(plan_, None, plants)
    assert sorted((u.kind, u.name) for u in units) == sorted(
        [("train", k) for k in plan_.trainings] + [("episode", k) for k in plan_.episodes]
        + [("video", k) for k in plan_.videos] + [("decomposition", k) for k in plan_.decompositions]
        + [("floor", k) for k in plan_.floors]
    )  # fmt: skip
    index = {(u.kind, u.name): i for i, u in enumerate(units)}
    videos = [u for u in units if u.kind == "video"]
    assert len(videos) == 6
    for video in videos:
        last_need = max(index[n] for n in video.needs)
        between = units[last_need + 1 : index[video.kind, video.name]]
        assert all(u.kind == "video" for u in between)  # nothing but other videos queued before it
    first = next(i for i, u in enumerate(units) if u.kind == "floor")  # the floor last, as it matters least
    assert all(u.kind == "floor" for u in units[first:]) and units[first - 1].kind == "episode"


def test_table_ii_seeds_run_the_paper_models_and_other_seeds_every_other_cell_at_the_paper_s_phase():
    from experiments.configuration.config import load_config
    from experiments.study.plan import plan
    from experiments.study.vocabulary import PAPER

    cfg = load_config("quick", overrides=["study.paper_seeds=[0,1,2]", "study.other_seeds=[4]"])
    plants = {p: load_config("quick", plant=p) for p in cfg.study.plants}
    seeds: dict[tuple, set] = {}
    for ep in plan(cfg, plants).episodes.values():
        if ep.evaluation != "phases":
            own = ep.evaluation == PAPER and ep.trained_on in ("", ep.path) and ep.path in cfg.study.paths
            cell = (ep.plant, own)
            seeds.setdefault(cell, set()).add(ep.seed)
    assert seeds[("kinematic", True)] == {0, 1, 2}  # Table II: the paper model at its phase
    assert seeds[("kinematic", False)] == {4}  # other paths, the CSV path
    assert seeds[("mujoco-car", True)] == seeds[("mujoco-car", False)] == {4}  # no paper model: (a′), variants
    bare = load_config("quick", overrides=["study.paper_seeds=[]"])
    assert all(ep.evaluation == "phases" for ep in plan(bare, plants).episodes.values())


def test_transfer_cells_at_the_unseen_phases_from_the_chosen_models_to_the_chosen_paths():
    from experiments.configuration.config import load_config
    from experiments.study.plan import plan

    settings = [
        "study.plants=['kinematic']", "study.paper_protocol=[]", "study.paper_seeds=[]", "study.seeds=[0,1]",
        "study.controllers=['mppi','oracle-mppi','icode-mppi']", "study.reduced=['oracle-mppi']",
        "study.csv_paths=['paths/lane_change.csv']", "study.transfer_phases=true",
        "study.transfer_from=['figure8']", "study.transfer_to=['lane_change']",
    ]  # fmt: skip
    cfg = load_config("quick", overrides=settings)
    cells = {
        (ep.path, ep.controller, ep.trained_on, ep.seed)
        for ep in plan(cfg, {"kinematic": cfg}).episodes.values()
        if ep.path == "lane_change"
    }
    assert all(ep.evaluation == "phases" for ep in plan(cfg, {"kinematic": cfg}).episodes.values())
    assert cells == {
        ("lane_change", "mppi", "", 0), ("lane_change", "mppi", "", 1), ("lane_change", "oracle-mppi", "", 0),
        ("lane_change", "icode-mppi", "figure8", 0), ("lane_change", "icode-mppi", "figure8", 1),
    }  # fmt: skip
    everywhere = load_config("quick", overrides=[*settings[:-2], "study.transfer_phases=true"])
    others = {(ep.path, ep.trained_on) for ep in plan(everywhere, {"kinematic": everywhere}).episodes.values()
              if ep.trained_on not in ("", ep.path)}  # fmt: skip
    assert len(others) == 3 * 3  # every path's model on the two other paths and the CSV path
    for setting, message in (
        ("study.transfer_from=['lane_change']", "study.transfer_from names paths of study.paths"),
        ("study.transfer_to=['nowhere']", "neither a study path nor a CSV path"),
    ):
        with pytest.raises(UsageError, match=message):
            bad = load_config("quick", overrides=[*settings[:-2], setting])
            plan(bad, {"kinematic": bad})


def test_a_study_validates_before_writing(cli, tmp_path):
    for setting, message in (
        ("study.controllers=['mppi','nope']", "unknown controller 'nope'"),
        ("study.residuals=[]", "needs study.residuals to include 'icode'"),
        ("study.variants=['nope:plant.friction=1']", "names no registered plant"),
        ("study.variants=['mujoco-car:plant.drag=1']", "unknown config key plant.drag"),
        ("study.csv_paths=['missing.csv']", "path file not found"),
        ("study.decomposition=[2,1,0]", "or [fit laps, test laps, seeds 1 … 20], got [2, 1, 0]"),
        ("study.decomposition=[2]", "study.decomposition is [fit laps ≥ 0, test laps ≥ 1]"),
    ):
        code, _, err = cli("study", "--set", setting, "--out", tmp_path / "s")
        assert code == 2 and message in err, (setting, err)
        assert not (tmp_path / "s").exists()
    code, _, err = cli("study", "--executor", "local", "--ray-address", "x:1", "--out", tmp_path / "s")
    assert code == 2 and "--ray-address needs --executor ray" in err


def test_a_study_runs_each_controller_where_it_applies_and_each_plant_in_its_scenario(cli, tmp_path):
    out = tmp_path / "study"
    code, _, err = cli(
        "study", *NO_LEARNING, "--duration", "0.5", "--set", "mppi.num_samples=32", "--set", "mppi.horizon=8",
        "--set", "study.plants=['kinematic','mujoco-car']", "--set", "study.paths=['sine']",
        "--set", "study.controllers=['mppi','oracle-mppi','mujoco-mppi']", "--set", "study.seeds=[0,1]",
        "--set", "controller.name='mujoco-mppi'", "--set", "controller.samples=8", "--out", out,
    )  # fmt: skip
    assert code == 0, err
    names = sorted(p.stem for p in (out / "episodes").glob("*.json"))
    assert names == [
        "kinematic_sine_mppi_s0",
        "kinematic_sine_mppi_s1",
        "kinematic_sine_oracle-mppi_s0",
        "kinematic_sine_oracle-mppi_s1",
        "mujoco-car_sine_mppi_s0",
        "mujoco-car_sine_mppi_s1",
        "mujoco-car_sine_mujoco-mppi_s0",
    ]  # fmt: skip  (oracle on the bicycle only, mujoco-mppi on the car only and on the reduced seeds)
    from experiments.configuration.config import loads

    car = loads((out / "configs" / "mujoco-car.toml").read_text())
    assert car.disturbance.mode == "road" and car.path.speed_scale == 1.6  # the car's default scenario
    assert loads((out / "configs" / "kinematic.toml").read_text()).disturbance.mode == "velocity"
    rows = json.loads((out / "summary.json").read_text())["table"]
    assert {(r["plant"], r["controller"], r["seeds"]) for r in rows} == {
        ("kinematic", "mppi", 2),
        ("kinematic", "oracle-mppi", 2),
        ("mujoco-car", "mppi", 2),
        ("mujoco-car", "mujoco-mppi", 1),
    }
    # the unseen phases differ from seed to seed (each seed draws its own δ(t) phase)
    logs = [np.load(out / "episodes" / f"kinematic_sine_mppi_s{s}.npz") for s in (0, 1)]
    assert not np.allclose(logs[0]["state"][-1], logs[1]["state"][-1])


def _study_cmd(out: Path, *extra: str) -> list[str]:
    paper = ("--set", "study.paper_protocol=[]")  # one model per path: the transfer model
    return [sys.executable, "-m", "experiments.cli", "study", *TINY, *paper, "--out", str(out), *extra]


def finished_units(out: Path) -> dict[str, tuple[int, int]]:
    """Every finished unit of the study in ``out``, read from the folder (a unit's last file marks it
    done): its marker file → (inode, mtime_ns), which change if the unit is ever computed again."""
    markers = list((out / "models").glob("*/model.pt")) if (out / "models").is_dir() else []
    markers += [f for f in (out / "episodes").glob("*.json") if not f.name.endswith(".error.json")]
    markers += list((out / "videos").glob("*.mp4"))
    markers += [f for f in (out / "floor").glob("*.json") if not f.name.endswith(".error.json")]
    markers += [f for f in (out / "decompositions").glob("*.json") if not f.name.endswith(".error.json")]
    found = {}
    for f in markers:
        try:
            st = f.stat()
        except FileNotFoundError:  # replaced while we looked
            continue
        found[f.relative_to(out).as_posix()] = (st.st_ino, st.st_mtime_ns)
    return found


def _kill_when(cmd: list[str], out: Path, env: dict, ready) -> dict[str, tuple[int, int]]:
    """Start ``cmd``, watch ``out`` and kill -9 the driver and its workers as soon as
    ``ready(finished_units(out))`` holds; returns the finished units after the kill."""
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.PIPE}
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, start_new_session=True, **quiet)
    try:
        while proc.poll() is None and not ready(finished_units(out)):
            time.sleep(0.02)
        assert proc.poll() is None, f"the study finished before the kill: {proc.stderr.read().decode()[-1500:]}"
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its workers, mid-write or not
    finally:
        proc.wait()
        proc.stderr.close()
    return finished_units(out)


def test_a_study_runs_a_plant_in_each_of_its_scenarios(cli, tmp_path):
    from experiments.configuration.config import StudyConfig, loads

    study = StudyConfig(plants=("kinematic", "mujoco-car"), scenarios=("car", "both"))
    assert study.keys == ("kinematic", "mujoco-car@car", "mujoco-car@both")  # the kinematic plant has none
    assert StudyConfig(plants=("kinematic", "mujoco-car")).keys == ("kinematic", "mujoco-car")
    with pytest.raises(UsageError, match="no plant of the study has the scenario 'moon'"):
        _ = StudyConfig(scenarios=("car", "moon")).keys
    with pytest.raises(UsageError, match="study.plants are plant names"):
        StudyConfig(plants=("mujoco-car@car",))
    out = tmp_path / "study"
    code, _, err = cli(
        "study", *NO_LEARNING, "--duration", "0.5", "--set", "mppi.num_samples=32", "--set", "mppi.horizon=8",
        "--set", "study.plants=['mujoco-car']", "--set", "study.scenarios=['clock','car']",
        "--set", "study.paths=['sine']", "--set", "study.controllers=['mppi']", "--set", "study.seeds=[0]",
        "--out", out,
    )  # fmt: skip
    assert code == 0, err
    names = sorted(p.stem for p in (out / "episodes").glob("*.json"))
    assert names == ["mujoco-car@car_sine_mppi_s0", "mujoco-car@clock_sine_mppi_s0"]
    car = loads((out / "configs" / "mujoco-car@car.toml").read_text())
    clock = loads((out / "configs" / "mujoco-car@clock.toml").read_text())
    assert (car.scenario, car.disturbance.enabled, car.plant.options.terrain) == ("car", False, "hills")
    assert (clock.scenario, clock.disturbance.mode, clock.plant.options.terrain) == ("clock", "road", "")
    rows = json.loads((out / "summary.json").read_text())["table"]
    assert {r["plant"] for r in rows} == {"mujoco-car@car", "mujoco-car@clock"}


def test_kill_9_after_finished_units_then_resume_reuses_them_and_gives_the_same_tables(tmp_path):
    """Killed three times, each after a number of finished units read from the folder: while a
    training runs (one worker: the second training is the unit running when the first is done),
    while episodes run, and between the two videos (each is queued right after the episodes it
    needs, so the second is waiting or rendering). Each resume starts from the units on disk, never
    computes a finished unit again (its marker file keeps its inode and mtime), and the tables come
    out byte-identical to an uninterrupted run."""
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    videos = ("--set", "study.videos=true", "--set", "render.width=96", "--set", "render.height=72")
    reference = tmp_path / "reference"
    subprocess.run(_study_cmd(reference, *videos), cwd=REPO, env=env, check=True, capture_output=True, timeout=600)
    expected = finished_units(reference)
    models = sum(k.startswith("models/") for k in expected)
    episodes = sum(k.startswith("episodes/") for k in expected)
    assert models == 2 and episodes > 8 and sum(k.startswith("videos/") for k in expected) == 2

    def count(units, kind):
        return sum(k.startswith(kind) for k in units)

    out = tmp_path / "killed"
    stages = (
        (("--workers", "1"), lambda u: count(u, "models/") == 1),  # the other training is running
        (("--workers", "2"), lambda u: count(u, "models/") == 2 and 3 <= count(u, "episodes/") < episodes),
        (("--workers", "2"), lambda u: count(u, "videos/") == 1),
    )
    kept: dict[str, tuple[int, int]] = {}
    for workers, ready in stages:
        before = finished_units(out) if out.exists() else {}
        after = _kill_when(_study_cmd(out, *videos, *workers), out, env, ready)
        assert all(after[k] == v for k, v in before.items()), "a finished unit was computed again"
        kept = after
    assert count(kept, "models/") == 2 and count(kept, "episodes/") <= episodes and count(kept, "videos/") == 1
    done = subprocess.run(
        _study_cmd(out, *videos, "--workers", "2"), cwd=REPO, env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr
    assert f"resuming: {len(kept)}/{len(expected)} units already done" in done.stderr
    final = finished_units(out)
    assert set(final) == set(expected)
    assert all(final[k] == v for k, v in kept.items()), "a finished unit was computed again"
    assert tables(out) == tables(reference)
    assert json.loads((out / "summary.json").read_text())["errors"] == {}


@pytest.mark.slow  # the suite's time on CI; `.ci/run` runs it after
def test_the_ray_executor_writes_the_same_tables_as_the_local_one(tmp_path):
    import ray  # noqa: F401  (the ray extra: scripts/setup.sh installs it)

    env = {**os.environ, "PYTHONHASHSEED": "0"}
    env.pop("RAY_ADDRESS", None)
    local, remote = tmp_path / "local", tmp_path / "ray"
    for out, extra in ((local, ("--workers", "2")), (remote, ("--executor", "ray", "--workers", "2"))):
        done = subprocess.run(_study_cmd(out, *extra), cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-2000:]
    assert tables(remote) == tables(local)
    local_files = sorted(p.relative_to(local).as_posix() for p in local.rglob("*") if p.is_file())
    ray_files = sorted(p.relative_to(remote).as_posix() for p in remote.rglob("*") if p.is_file())
    assert ray_files == local_files


@pytest.mark.slow
def test_the_report_loads_in_a_headless_browser_with_every_image_and_video(tmp_path):
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    assert chromium, "Chromium from Debian's packages (scripts/setup.sh installs it)"
    out = tmp_path / "study"
    extra = (
        "--set", "study.videos=true", "--set", "study.plants=['kinematic','mujoco-car']",
        "--set", "study.paths=['sine']",
        "--set", "study.seeds=[0]", "--set", "study.csv_paths=[]", "--set", "render.width=320",
        "--set", "render.height=240", "--gl", "osmesa",
    )  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    done = subprocess.run(_study_cmd(out, *extra), cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    for plant in ("mujoco-car", "kinematic"):  # the kinematic plant drawn with the car posed at its states
        assert (out / "videos" / f"{plant}_sine.mp4").stat().st_size > 10_000  # nominal MPPI beside icode-mppi
    page = out / "report.html"
    assert "videos/mujoco-car_sine.mp4" in page.read_text()
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=10000"]
    dom = subprocess.run(
        [chromium, *flags, "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120
    ).stdout  # fmt: skip
    images = int(re.search(r'data-images="(\d+)"', dom).group(1))
    on_top = 'alt="map"' in page.read_text()  # the map's figure twice: on the first screen and among the figures
    assert images == len(list((out / "figures").glob("*.png"))) + on_top >= 4
    first = subprocess.run(
        [chromium, *flags, "--window-size=1280,800", "--dump-dom", page.as_uri()], capture_output=True, text=True,
        timeout=120,
    ).stdout  # fmt: skip
    bottom, height = (int(re.search(rf'data-{k}="(\d+)"', first).group(1)) for k in ("first-screen", "viewport"))
    assert 0 < bottom <= height  # the findings and the map above the fold at 1280 × 800
    assert 'data-broken-images="0"' in dom  # every inline image decoded
    shot = tmp_path / "report.png"
    subprocess.run(
        [chromium, *flags, f"--screenshot={shot}", "--window-size=1400,2400", page.as_uri()],
        capture_output=True, timeout=120, check=True,
    )  # fmt: skip
    assert shot.stat().st_size > 50_000


@pytest.mark.parametrize(
    "file", sorted((REPO / "experiments" / "configs" / "study").glob("*.toml")), ids=lambda f: f.stem
)
def test_every_named_study_resolves_and_plans(file):
    """Each named study's config loads, and its plan expands (every controller's model, scenario and
    path exists) — the header's command would start."""
    from experiments.configuration.config import load_config, plant_of
    from experiments.study.plan import plan

    cfg = load_config("quick", [str(file)])
    plants = {}
    for key in cfg.study.keys:
        plant, scenario = plant_of(key)
        plants[key] = load_config("quick", [str(file)], flags={"scenario": scenario} if scenario else {}, plant=plant)
    p = plan(cfg, plants)
    assert p.episodes and f"--config experiments/configs/study/{file.name}" in file.read_text()  # its command
    if file.stem == "where-learning-pays":  # the sizes its header states (3 training seeds per learned cell)
        assert set(cfg.study.keys) == {"mujoco-car@clock", "mujoco-car@car", "mujoco-car@both"}
        assert len(p.trainings) == 27 and len(p.episodes) == 792
        assert {e.trained_on for e in p.episodes.values() if e.path == "lane_change"} == {"", "figure8"}
    if file.stem == "where-learning-pays-kinematic":
        assert set(cfg.study.keys) == {"kinematic@steer", "kinematic@steer-clock"}
        assert len(p.trainings) == 18 and len(p.episodes) == 640
