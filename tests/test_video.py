"""Headless videos: each GL backend in its own process (MUJOCO_GL is read once at import)."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

W, H = 160, 120


def test_ffmpeg_is_installed():
    assert shutil.which("ffmpeg") and shutil.which("ffprobe"), "make setup installs ffmpeg; videos need it"


def cli(*args, env_extra=None):
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    env.update(env_extra or {})
    return subprocess.run(
        [sys.executable, "-m", "experiments.cli", *map(str, args)], env=env, capture_output=True, text=True, timeout=300
    )


def decode(file, width=W, height=H):
    raw = subprocess.run(
        ["ffmpeg", "-v", "error", "-i", str(file), "-f", "rawvideo", "-pix_fmt", "rgb24", "-"],
        capture_output=True,
        check=True,
    ).stdout
    return np.frombuffer(raw, dtype=np.uint8).reshape(-1, height, width, 3)


def probe_duration(file):
    out = subprocess.run(
        ["ffprobe", "-v", "error", "-show_entries", "format=duration", "-of", "json", str(file)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return float(json.loads(out)["format"]["duration"])


SMALL = (
    "--set",
    f"render.width={W}",
    "--set",
    f"render.height={H}",
    "--set",
    "mppi.num_samples=64",
    "--duration",
    "1.5",
)


@pytest.mark.parametrize("gl", ["egl", "osmesa"])
def test_run_video_with_each_backend_then_rerender(tmp_path, gl):
    out = tmp_path / "run"
    proc = cli(
        "run",
        "--plant",
        "mujoco-car",
        "--path",
        "figure8",
        "--controller",
        "mppi",
        "--video",
        "--gl",
        gl,
        *SMALL,
        "--out",
        out,
    )
    assert proc.returncode == 0, proc.stderr
    frames = decode(out / "video.mp4")
    assert frames.shape == (30, H, W, 3)  # 1.5 s at 20 fps: real time
    assert probe_duration(out / "video.mp4") == pytest.approx(1.5, abs=0.06)
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 1.0  # the scene moves
    assert frames.mean() > 20  # not a black frame
    log = np.load(out / "episode.npz")
    assert log["extra_qpos"].shape[0] == 31 and log["extra_horizon"].shape == (30, 21, 5)

    (out / "video.mp4").unlink()
    proc = cli("render", out, "--gl", gl, "--camera", "top")
    assert proc.returncode == 0, proc.stderr
    assert decode(out / "video.mp4").shape == (30, H, W, 3)


def test_a_kinematic_run_gets_a_video_of_the_car_posed_at_its_states_and_render_says_it_replaces(tmp_path):
    """``run --video`` and ``render`` on the kinematic plant draw it as the study does: the MuJoCo
    car posed at each logged state; the saved episode stays as it ran (no car poses in it)."""
    out = tmp_path / "kin"
    proc = cli("run", "--path", "sine", *SMALL, "--duration", "0.5", "--video", "--gl", "egl", "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert decode(out / "video.mp4").shape == (10, H, W, 3)
    assert "extra_qpos" not in np.load(out / "episode.npz").files
    proc = cli("render", out, "--gl", "egl")
    assert proc.returncode == 0, proc.stderr
    assert f"replacing the existing {out / 'video.mp4'}" in proc.stderr  # said, not silent
    assert decode(out / "video.mp4").shape == (10, H, W, 3)


def test_render_reports_a_missing_gl_context(tmp_path):
    car = tmp_path / "car"
    assert cli("run", "--plant", "mujoco-car", "--path", "sine", *SMALL, "--out", car).returncode == 0
    proc = cli("render", car, env_extra={"MUJOCO_GL": "glfw"})  # no display here: no context
    assert proc.returncode == 1
    assert "cannot create an offscreen OpenGL context" in proc.stderr and "apt-get install" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not (car / "video.mp4").exists()


def test_the_overlay_writes_its_text_where_it_says_and_nothing_else():
    """On a raw frame: the label, the time and the legend change only the boxes the overlay
    reports; inside them the text is white on a darkened box, each legend swatch is its colour,
    and another label or time changes the text."""
    from mjx_vehicle.overlay import Overlay, text_mask
    from mjx_vehicle.render import HORIZON_RGBA, PATH_RGBA

    rng = np.random.default_rng(0)
    frame = rng.integers(60, 200, size=(240, 320, 3), dtype=np.uint8)
    overlay = Overlay("icode-mppi", [(PATH_RGBA[:3], "reference path"), (HORIZON_RGBA[:3], "MPPI horizon")], 12)
    drawn = frame.copy()
    boxes = overlay.apply(drawn, 3.25)
    assert len(boxes) == 4
    inside = np.zeros(frame.shape[:2], dtype=bool)
    for b in boxes:
        inside[b.slices()] = True
    assert (drawn[~inside] == frame[~inside]).all()  # nothing outside the boxes
    label, clock = boxes[0], boxes[1]
    assert label.top < 10 and label.left < 10 and clock.left + clock.width > 310  # top left, top right
    pad = 12 // 6
    mask = text_mask("icode-mppi", 12)
    region = drawn[label.slices()][pad : pad + mask.shape[0], pad : pad + mask.shape[1]]
    assert (region[mask > 0.99] == 255).all()  # the glyphs' cores are white
    background = region[mask < 0.01].astype(float)
    assert background.mean() < 0.5 * frame.astype(float).mean()  # on a darkened box
    for (colour, _), box in zip(overlay.legend, boxes[2:], strict=True):
        swatch = drawn[box.top + box.height // 4, box.left + 3]
        np.testing.assert_array_equal(swatch, np.rint(255 * np.asarray(colour)).astype(np.uint8))
    other = frame.copy()
    Overlay("mppi", overlay.legend, 12).apply(other, 7.5)
    assert (other[label.slices()] != drawn[label.slices()]).any()
    assert (other[clock.slices()] != drawn[clock.slices()]).any()


def test_a_video_frame_carries_the_label_and_the_time(tmp_path):
    """The encoded video's frames have the overlay's dark box with white text at the top left and
    top right, and the time box changes from the first frame to the last."""
    out = tmp_path / "car"
    proc = cli("run", "--plant", "mujoco-car", "--path", "sine", *SMALL, "--video", "--gl", "egl", "--out", out)
    assert proc.returncode == 0, proc.stderr
    frames = decode(out / "video.mp4").astype(float)
    from mjx_vehicle.overlay import Overlay

    boxes = Overlay("mppi", [], max(8, H // 22)).apply(np.zeros((H, W, 3), dtype=np.uint8), 0.0)
    for box in boxes:
        region = frames[0][box.slices()].max(-1)
        assert region.max() > 200 and np.median(region) < 110  # white text on a dark box
    clock = boxes[1]
    assert np.abs(frames[0][clock.slices()] - frames[-1][clock.slices()]).max() > 100  # the time moved


def test_the_magic_formula_cars_log_carries_the_forces_a_video_draws():
    import mujoco

    from mjx_vehicle.conventions import VehicleParams
    from mjx_vehicle.disturbance import Disturbance
    from mjx_vehicle.plants.mujoco_car import MujocoCarOptions, MujocoCarPlant
    from mjx_vehicle.render import add_forces, slip_colour

    plant = MujocoCarPlant(VehicleParams(), Disturbance(mode="road"), MujocoCarOptions(tyres="magic-formula"))
    plant.reset(0, np.array([0.0, 0.0, 0.0, 4.0, 0.1]))
    records = [plant.record()] + [(plant.step(np.array([0.5, 0.0])), plant.record())[1] for _ in range(5)]
    extras = {k: np.array([r[k] for r in records]) for k in records[0]}
    assert {"qpos", "tyre_force", "tyre_contact", "tyre_slip", "road"} <= set(extras)
    total = extras["tyre_force"][-1].sum(0)
    assert total[0] > 0.4 * plant.mass  # the tyres push the accelerating car forward (≈ m·a)
    scene = mujoco.MjvScene(plant.model, maxgeom=100)
    add_forces(scene, extras, 5, np.zeros(3))
    assert scene.ngeom == 4 + 1  # an arrow per tyre and one for the road
    assert slip_colour(0.0)[1] == 1.0 and slip_colour(1.0)[0] == 1.0  # green at no slip, red past the peak


def side_by_side(runs: dict, video) -> None:
    """``experiments.study.video_unit`` on the runs' episodes (config from the first run), in a
    process of its own with OSMesa, written to ``video``."""
    script = (
        "import sys; from pathlib import Path; from experiments.study.units import video_unit; "
        "*dirs, out = map(Path, sys.argv[1:]); "
        "logs = {d.name: (d / 'episode.npz').read_bytes() for d in dirs}; "
        "files = video_unit((dirs[0] / 'config.toml').read_text(), logs); "
        "out.write_bytes(files['video.mp4']) if 'video.mp4' in files else sys.exit(files['error.json'].decode())"
    )  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY",)}
    env.update(MUJOCO_GL="osmesa", PYOPENGL_PLATFORM="osmesa")
    proc = subprocess.run([sys.executable, "-c", script, *runs.values(), video], env=env,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr


def test_side_by_side_video_plays_both_episodes_in_step_and_holds_the_shorter_one(tmp_path):
    runs = {}
    for name, duration in (("a", "1.5"), ("b", "1.0")):
        runs[name] = tmp_path / name
        proc = cli(
            "run", "--plant", "mujoco-car", "--path", "sine", *SMALL, "--duration", duration, "--out", runs[name]
        )
        assert proc.returncode == 0, proc.stderr
    video = tmp_path / "both.mp4"
    side_by_side(runs, video)
    frames = decode(video, width=W, height=H).astype(int)  # two halves of W/2 each
    assert frames.shape[0] == 30  # the longer episode's length
    left, right = frames[:, :, : W // 2], frames[:, :, W // 2 :]
    assert np.abs(left[-1] - left[20]).mean() > 0.5  # a still plays
    assert np.abs(right[-1] - right[20]).mean() < 2.0  # b ended at 1.0 s: its last frame is held (codec noise)
    assert np.abs(right[5] - right[15]).mean() > 0.5  # b moved while it ran


def test_a_plant_without_a_scene_is_drawn_with_the_car_posed_at_its_states(tmp_path):
    runs = {}
    for name in ("a", "b"):
        runs[name] = tmp_path / name
        proc = cli("run", "--plant", "kinematic", "--path", "sine", *SMALL, "--seed", "1" if name == "b" else "0",
                   "--set", "disturbance.random_phase=true", "--out", runs[name])  # fmt: skip
        assert proc.returncode == 0, proc.stderr
    video = tmp_path / "both.mp4"
    side_by_side(runs, video)
    frames = decode(video, width=W, height=H).astype(int)
    assert frames.shape[0] == 30 and frames.mean() > 20
    assert np.abs(frames[0] - frames[-1]).mean() > 1.0  # the car moves along the path


TERRAIN_PICTURE = """
import mujoco, numpy as np
from mjx_vehicle.conventions import VehicleParams
from mjx_vehicle.disturbance import Disturbance
from mjx_vehicle.plants.mujoco_car import MujocoCarOptions, MujocoCarPlant
for slope in ((0.0, 0.05), (0.05, 0.0)):
    car = MujocoCarPlant(VehicleParams(), Disturbance(enabled=False),
                         MujocoCarOptions(terrain="plane", terrain_slope=slope, terrain_size=30.0))
    car.reset(0, np.zeros(5))
    model, data = car.renderable
    renderer = mujoco.Renderer(model, 120, 160)
    renderer.update_scene(data, camera="top")
    img = renderer.render().astype(float).mean(-1)
    renderer.update_scene(data, camera="chase")
    near = renderer.render().astype(float).mean(-1)[-20:].mean()  # the ground just behind the car
    renderer.close()
    print(img[:20].mean(), img[-20:].mean(), img[:, :20].mean(), img[:, -20:].mean(), near)
"""


def test_the_terrain_is_drawn_tinted_by_height_the_right_way_up():
    """The top camera looks down with +y up the picture: the ground's tint (green low, tan high)
    must brighten towards +y on a plane rising along y, and towards +x on one rising along x; and
    the whole ground is drawn (the camera's clipping planes follow the car's scale, not the
    terrain's)."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYOPENGL_PLATFORM", "DISPLAY")}
    env["MUJOCO_GL"] = "egl"
    proc = subprocess.run([sys.executable, "-c", TERRAIN_PICTURE], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    (top, bottom, left, right, near), (top2, bottom2, left2, right2, near2) = (
        [float(v) for v in line.split()] for line in proc.stdout.strip().splitlines()
    )
    assert top > bottom + 20 and abs(left - right) < 5
    assert right2 > left2 + 20 and abs(top2 - bottom2) < 5
    assert min(near, near2) > 40  # drawn, not clipped to black
