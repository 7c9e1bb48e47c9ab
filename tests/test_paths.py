"""Reference paths: geometry against finite differences, feasibility at the paper's limits,
nearest-point projection, and CSV loading with its errors."""

import json
import math
from pathlib import Path as FilePath

import numpy as np
import pytest

from mjx_vehicle.conventions import VehicleParams, wrap_angle
from mjx_vehicle.errors import UsageError
from mjx_vehicle.paths import PATHS, load_csv_path

P = VehicleParams()
T = np.linspace(0.0, 30.0, 6001)


@pytest.mark.parametrize("name", PATHS.names())
def test_heading_and_speed_match_finite_differences(name):
    path = PATHS.get(name)()
    ref = path.sample(T)
    assert ref.shape == (len(T), 4)
    d = np.gradient(path.position(T), T, axis=0)
    np.testing.assert_allclose(ref[1:-1, 3], np.hypot(d[1:-1, 0], d[1:-1, 1]), rtol=1e-3)
    np.testing.assert_allclose(wrap_angle(ref[1:-1, 2] - np.arctan2(d[1:-1, 1], d[1:-1, 0])), 0.0, atol=1e-3)


@pytest.mark.parametrize("name", PATHS.names())
def test_builtin_paths_are_feasible_at_the_papers_limits(name):
    path = PATHS.get(name)()
    ref = path.sample(T)
    tangential_accel = np.gradient(ref[:, 3], T)
    steer = np.arctan(P.wheelbase * path.curvature(T))
    assert np.abs(tangential_accel).max() < 0.4 * P.a_max
    assert np.abs(steer).max() < 0.5  # far inside δ_max, gentle for tyres
    assert 2.0 < ref[:, 3].min() and ref[:, 3].max() < 5.0
    # curvature agrees with the heading's rate of change: κ = θ̇ / v
    yaw_rate = np.gradient(np.unwrap(ref[:, 2]), T)
    np.testing.assert_allclose(path.curvature(T)[5:-5], (yaw_rate / ref[:, 3])[5:-5], atol=2e-3)


@pytest.mark.parametrize("name", PATHS.names())
def test_initial_state_starts_on_the_path_with_matching_steering(name):
    path = PATHS.get(name)()
    x0 = path.initial_state(P.wheelbase)
    ref = path.sample([0.0])[0]
    np.testing.assert_allclose(x0[:4], ref)
    assert x0[4] == pytest.approx(math.atan(P.wheelbase * path.curvature([0.0])[0]))


def test_cross_track_distance_along_the_normal():
    path = PATHS.get("ellipse")()
    t = np.linspace(0.0, 19.0, 50)
    ref = path.sample(t)
    normal = np.column_stack((-np.sin(ref[:, 2]), np.cos(ref[:, 2])))
    for offset in (0.0, 0.1, -0.3):
        dist = path.cross_track(ref[:, :2] + offset * normal, 0.0, 20.0)
        np.testing.assert_allclose(dist, abs(offset), atol=2e-3)


def test_cross_track_of_a_far_point_on_the_sine():
    path = PATHS.get("sine")()
    # the sine's centre line y=0 at x=15 is on the path (sin(2π·15/30)=0): the distance from (15, 2) is < 2
    assert path.cross_track(np.array([[15.0, 2.0]]), 0.0, 20.0)[0] < 2.0
    assert path.cross_track(np.array([[15.0, 0.0]]), 0.0, 20.0)[0] == pytest.approx(0.0, abs=1e-6)


def every_segment(line, points):
    """The distance to the nearest segment of ``line``, taking every segment (the tree's cross-check)."""
    a, ab = line[:-1], np.diff(line, axis=0)
    ab2 = np.maximum((ab**2).sum(-1), 1e-18)
    p = points[:, None, :]
    s = np.clip(((p - a) * ab).sum(-1) / ab2, 0.0, 1.0)
    return np.sqrt(((p - a - s[..., None] * ab) ** 2).sum(-1)).min(-1)


@pytest.mark.parametrize("name", PATHS.names())
def test_the_tree_projection_is_every_segments_to_the_bit(name):
    path = PATHS.get(name)()
    line = path.polyline(0.0, 31.0)
    rng = np.random.default_rng(3)
    near = line[rng.integers(0, len(line), 400)]
    points = near + rng.normal(0.0, 1.0, (400, 2)) * rng.choice([0.0, 1e-3, 0.1, 1.0, 10.0, 100.0], (400, 1))
    points = np.vstack((points, line[:3], line[-3:], [[1e4, -1e4]]))  # on the ends, and far off
    distance = path.projector(0.0, 31.0)
    np.testing.assert_array_equal(distance(points), every_segment(line, points))
    np.testing.assert_array_equal(np.concatenate([distance(p) for p in points[:20]]), every_segment(line, points[:20]))
    assert np.isnan(distance(np.array([[np.nan, 0.0]])))[0] and distance(np.empty((0, 2))).shape == (0,)


def write_csv(tmp_path, text, name="p.csv"):
    f = tmp_path / name
    f.write_text(text)
    return f


def test_csv_circle_derives_heading_and_speed(tmp_path):
    t = np.linspace(0.0, 10.0, 101)
    r, w = 10.0, 0.3
    rows = "\n".join(f"{a},{r * math.cos(w * a)},{r * math.sin(w * a)}" for a in t)
    path = load_csv_path(write_csv(tmp_path, "t,x,y\n" + rows + "\n"))
    q = np.linspace(1.0, 9.0, 50)
    ref = path.sample(q)
    np.testing.assert_allclose(ref[:, 3], r * w, rtol=2e-3)
    np.testing.assert_allclose(wrap_angle(ref[:, 2] - (w * q + math.pi / 2)), 0.0, atol=2e-3)
    np.testing.assert_allclose(path.curvature(q), 1.0 / r, rtol=2e-2)
    # past the last row the path holds its end point at zero speed
    end = path.sample([50.0])[0]
    np.testing.assert_allclose(end[:2], [r * math.cos(3.0), r * math.sin(3.0)], atol=1e-3)
    assert end[3] == 0.0


def test_a_lap_ends_where_a_finite_path_does(cli, tmp_path):
    """A CSV path driven 3× faster ends at 10 s: its lap stops there, not 20 s later at a standstill
    reference that no car can stop at; a path without an end keeps the lap's duration."""
    lane = FilePath(__file__).parent.parent / "experiments" / "paths" / "lane_change.csv"
    assert load_csv_path(lane).faster(3.0).lap_time(30.0) == pytest.approx(10.0)
    assert load_csv_path(lane).lap_time(20.0) == 20.0 and PATHS.get("sine")().lap_time(30.0) == 30.0
    fast = ("--set", "mppi.num_samples=32", "--set", "mppi.horizon=8", "--plant", "kinematic", "--duration", "30")
    code, _, err = cli("run", *fast, "--path-file", lane, "--set", "path.speed_scale=3", "--out", tmp_path / "csv")
    assert code == 0, err
    metrics = json.loads((tmp_path / "csv" / "metrics.json").read_text())
    assert metrics["sim_time"] == pytest.approx(10.0, abs=0.051) and metrics["steps"] == 200
    code, _, err = cli("run", *fast, "--path-file", lane, "--set", "path.speed_scale=1e4", "--out", tmp_path / "no")
    assert code == 2 and "before the first control step" in err and not (tmp_path / "no").exists()


def test_csv_with_four_rows_and_extra_columns_loads(tmp_path):
    path = load_csv_path(write_csv(tmp_path, "x,t,y,note\n0,0,0,1\n1,1,0,1\n2,2,0,1\n3,3,0,1\n"))
    np.testing.assert_allclose(path.sample([1.5])[0], [1.5, 0.0, 0.0, 1.0], atol=1e-9)


def test_a_csv_saved_with_a_byte_order_mark_reads_as_without_one(tmp_path):
    """A spreadsheet's "CSV UTF-8" starts with U+FEFF; it once read as a column "\ufefft" ("missing t")."""
    text = "t,x,y\n0,0,0\n1,1,0\n2,2,0\n3,3,0\n4,4,0\n"
    plain = load_csv_path(write_csv(tmp_path, text))
    (tmp_path / "bom.csv").write_bytes(b"\xef\xbb\xbf" + text.encode())
    marked = load_csv_path(tmp_path / "bom.csv")
    q = np.linspace(0.0, 4.0, 9)
    np.testing.assert_array_equal(marked.sample(q), plain.sample(q))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("t,x\n0,0\n1,1\n2,2\n3,3\n", "missing y"),
        ("t,x,y\n0,0,0\n1,1,0\n2,2,0\n", "at least 4 rows"),
        ("t,x,y\n0,0,0\n1,1,0\n1,2,0\n3,3,0\n", "increase strictly"),
        ("t,x,y\n0,0,0\n1,nan,0\n2,2,0\n3,3,0\n", "NaN"),
        ("t,x,y\n0,0,0\n1,a,0\n2,2,0\n3,3,0\n", "numeric"),
        ("", "missing t,x,y"),
    ],
)
def test_malformed_csv_is_refused_with_a_reason(tmp_path, text, message):
    with pytest.raises(UsageError, match=message):
        load_csv_path(write_csv(tmp_path, text))


def test_missing_csv_file(tmp_path):
    with pytest.raises(UsageError, match="not found"):
        load_csv_path(tmp_path / "nope.csv")


def test_unknown_path_lists_known_ones():
    with pytest.raises(UsageError, match="known: ellipse, figure8, sine"):
        PATHS.get("circle")
