"""Tests of ms_speed_planner.road: geometry, projection, file formats and bad input."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import pickle
import warnings
from pathlib import Path

import numpy as np
import pytest

from ms_speed_planner.errors import RoadError
from ms_speed_planner.core.road import Road, RoadSamples, latlon_to_local
from ms_speed_planner.io.road_files import load_road
from conftest import DATA, ROUTES

pytestmark = pytest.mark.unit

FIXTURES = DATA / "roads"
BUNDLED = ("a1_s_firenze_arezzo_chiusi", "a16_e_baiano_avellino", "alps_furka_pass_west")


def read_columns(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {name: np.array([float(r[name]) for r in rows]) for name in rows[0]}


@pytest.fixture(scope="module")
def bundled() -> dict[str, tuple[Road, dict[str, np.ndarray]]]:
    """Each bundled road loaded from its CSV, with the CSV's columns."""
    return {name: (load_road(ROUTES / f"{name}.csv"), read_columns(ROUTES / f"{name}.csv")) for name in BUNDLED}


def arc(radius_m: float, step_m: float, fraction: float, *, left: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Waypoints every ``step_m`` on a circle, starting at the origin heading East."""
    angle = np.arange(0.0, fraction * 2.0 * math.pi * radius_m + 1e-9, step_m) / radius_m
    side = 1.0 if left else -1.0
    return radius_m * np.sin(angle), side * radius_m * (1.0 - np.cos(angle))


def middle(road: Road, n: int = 400) -> np.ndarray:
    """Arc lengths between 10 % and 90 % of the road."""
    return np.linspace(0.1 * road.length_m, 0.9 * road.length_m, n)


# ------------------------------------------------------------------------------------------------
# curvature of known shapes


@pytest.mark.parametrize("radius_m, step_m, fraction", [(200.0, 20.0, 0.75), (200.0, 5.0, 1.0),
                                                       (50.0, 5.0, 0.75), (50.0, 10.0, 1.0)])
def test_sampled_circle_has_curvature_one_over_radius(radius_m, step_m, fraction):
    road = Road.from_points(*arc(radius_m, step_m, fraction))
    rho = road.curvature(middle(road))
    assert np.all(np.abs(rho * radius_m - 1.0) < 0.01), (rho.min() * radius_m, rho.max() * radius_m)
    assert road.length_m == pytest.approx(fraction * 2.0 * math.pi * radius_m, abs=step_m)


def test_right_hand_circle_has_negative_curvature():
    road = Road.from_points(*arc(100.0, 10.0, 0.5, left=False))
    assert np.all(np.abs(road.curvature(middle(road)) * 100.0 + 1.0) < 0.01)


def test_sparse_circle_is_not_shrunk_by_corner_rounding():
    # 36 deg between waypoints: rounding alone (arcs inside the vertices) would give R cos(18 deg)
    road = Road.from_points(*arc(100.0, 2 * math.pi * 100.0 / 10.0, 1.0))
    rho = road.curvature(np.linspace(0.3 * road.length_m, 0.7 * road.length_m, 200))
    assert np.all(np.abs(rho * 100.0 - 1.0) < 0.02)


def test_straight_has_zero_curvature():
    x = np.array([0.0, 37.0, 500.0, 510.0, 4000.0])
    road = Road.from_points(x * math.cos(0.3), x * math.sin(0.3))
    s = np.linspace(0.0, road.length_m, 1000)
    assert np.max(np.abs(road.curvature(s))) < 1e-9
    assert road.length_m == pytest.approx(4000.0)
    assert np.allclose(road.heading(s), 0.3)


def turn(radius_m: float, step_m: float, sign: float) -> tuple[np.ndarray, np.ndarray]:
    """300 m East, a 90 deg arc to the left (sign 1) or right (-1), 300 m on; a waypoint every step_m."""
    a = np.linspace(0.0, 0.5 * math.pi, int(math.ceil(0.5 * math.pi * radius_m / step_m)) + 1)
    before = np.arange(-300.0, 0.0, step_m)
    after = np.arange(step_m, 300.0 + 1e-9, step_m)
    x = np.concatenate([before, radius_m * np.sin(a), np.full(len(after), radius_m * np.sin(a[-1]))])
    y = np.concatenate([0.0 * before, radius_m * (1.0 - np.cos(a)), radius_m * (1.0 - np.cos(a[-1])) + after])
    return x, sign * y


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_turn_has_the_sign_of_its_direction(sign):
    road = Road.from_points(*turn(100.0, 20.0, sign))
    s = np.arange(0.0, road.length_m, 0.5)
    rho = sign * road.curvature(s)
    straight = (s < 200.0) | (s > road.length_m - 200.0)
    assert np.all(np.abs(rho[straight]) < 1e-4)      # radius > 10 km
    # the curvature ramps up over a clothoid about as long as the smoothing window (~90 m here)
    in_arc = (s > 350.0) & (s < 300.0 + 50.0 * math.pi - 50.0)
    assert np.all(np.abs(rho[in_arc] * 100.0 - 1.0) < 0.05)
    assert np.sum(rho) * 0.5 == pytest.approx(math.pi / 2.0, abs=0.01)
    # fitting the arcs through the waypoints overshoots a little where a straight meets a curve
    assert rho.min() > -0.1 * rho.max()
    assert road.heading(road.length_m) == pytest.approx(sign * math.pi / 2.0, abs=2e-3)


def test_sharp_polyline_corner_is_rounded_not_kinked():
    # an L of waypoints 50 m apart: a 90 deg corner at one waypoint
    leg = np.arange(0.0, 301.0, 50.0)
    road = Road.from_points(np.concatenate([leg, np.full(6, 300.0)]), np.concatenate([np.zeros(7), leg[1:]]))
    rho = road.curvature(np.arange(0.0, road.length_m, 0.5))
    assert 20.0 < 1.0 / rho.max() < 60.0
    # passing (nearly) through the corner waypoint costs a small reverse curve before and after it
    assert rho.min() > -0.15 * rho.max()
    assert np.sum(rho) * 0.5 == pytest.approx(math.pi / 2.0, abs=0.01)


def test_neighbouring_corners_share_their_segment_by_turn():
    # 500 m, 10 deg left, 71 m, 23 deg left, 400 m (as at waypoints 37-38 of the A16): halving the
    # 71 m segment would give the sharper corner a 35 m tangent (R 175 m); sharing it in proportion
    # to the turns gives both corners about 2 * 71 m / 33 deg = 246 m before the fit through the
    # waypoints and the smoothing
    heading = np.radians([0.0, 10.0, 33.0])
    steps = np.array([500.0, 71.0, 400.0])
    x = np.concatenate([[0.0], np.cumsum(steps * np.cos(heading))])
    y = np.concatenate([[0.0], np.cumsum(steps * np.sin(heading))])
    road = Road.from_points(x, y)
    rho = road.curvature(np.arange(0.0, road.length_m, 0.5))
    assert 1.0 / rho.max() > 185.0
    # the end segments turn a little as the corners are fitted through their waypoints
    assert np.sum(rho) * 0.5 == pytest.approx(math.radians(33.0), abs=0.02)


def test_two_points_make_a_straight_road():
    road = Road.from_points([0.0, 30.0], [0.0, 40.0])
    assert road.length_m == pytest.approx(50.0)
    assert road.curvature(25.0) == pytest.approx(0.0, abs=1e-12)
    assert road.position(25.0) == pytest.approx((15.0, 20.0))


# ------------------------------------------------------------------------------------------------
# the bundled roads


def test_projection_reproduces_bundled_xy(bundled):
    for name, (_, col) in bundled.items():
        x, y = latlon_to_local(col["lat"], col["lon"], lat0_deg=col["lat"][0], lon0_deg=col["lon"][0])
        error = np.hypot(x - col["x_m"], y - col["y_m"])
        assert error.max() < 0.5, name
        assert error.max() < 0.02, name     # rounding of the 5-decimal lat/lon only


def test_projection_is_transverse_mercator_not_equirectangular():
    # 1 deg of longitude at 60 N, 1 deg north of the centre: tmerc bends the meridian
    x, y = latlon_to_local(60.0, 1.0, lat0_deg=59.0, lon0_deg=0.0)
    assert float(x) == pytest.approx(55_800.0, rel=2e-3)
    assert float(y) == pytest.approx(111_400.0 + 55_800.0**2 * math.tan(math.radians(60.0)) / (2 * 6.39e6),
                                     rel=1e-3)


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_road_length_matches_polyline(bundled, name):
    road, col = bundled[name]
    polyline = float(np.sum(np.hypot(np.diff(col["x_m"]), np.diff(col["y_m"]))))
    assert road.length_m == pytest.approx(polyline, rel=0.005)
    assert road.length_m == pytest.approx(col["s_m"][-1], rel=0.005)


@pytest.mark.parametrize("name, min_radius_m", [("a1_s_firenze_arezzo_chiusi", 250.0),
                                                ("a16_e_baiano_avellino", 150.0),
                                                ("alps_furka_pass_west", 5.0)])
def test_bundled_curvature_is_continuous_and_free_of_spikes(bundled, name, min_radius_m):
    road, _ = bundled[name]
    s = np.arange(0.0, road.length_m, 1.0)
    rho = road.curvature(s)
    assert np.all(np.isfinite(rho))
    peak = np.max(np.abs(rho))
    assert 1.0 / peak >= min_radius_m
    # no step: from 0 to the largest curvature takes at least 10 m (the transitions are clothoids
    # of 2 m or more, on the Furka about 10-30 m, on motorways 100-300 m)
    assert np.max(np.abs(np.diff(rho))) <= 0.1 * peak


def test_a1_has_no_tight_curves(bundled):
    road, _ = bundled["a1_s_firenze_arezzo_chiusi"]
    rho = road.curvature(np.arange(0.0, road.length_m, 1.0))
    assert np.count_nonzero(np.abs(rho) > 1.0 / 250.0) == 0
    # a motorway curve of radius >= 250 m builds up over >= 40 m
    assert np.max(np.abs(np.diff(rho))) < 1e-4
    # the straights stay straight: most of the road is nearly so
    assert np.mean(np.abs(rho) < 1.0 / 5000.0) > 0.5


def test_furka_hairpins_are_tight(bundled):
    road, _ = bundled["alps_furka_pass_west"]
    rho = road.curvature(np.arange(0.0, road.length_m, 1.0))
    assert 1.0 / np.max(np.abs(rho)) < 15.0              # the hairpins are kept
    assert np.count_nonzero(np.abs(rho) > 1.0 / 20.0) > 50


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_road_passes_near_its_waypoints(bundled, name):
    road, col = bundled[name]
    x0, y0 = road.position(0.0)
    x1, y1 = road.position(road.length_m)
    assert math.hypot(x0 - col["x_m"][0], y0 - col["y_m"][0]) < 0.1
    assert math.hypot(x1 - col["x_m"][-1], y1 - col["y_m"][-1]) < 0.1
    offsets = [road.project(x, y, s_guess_m=s, window_m=200.0)[1]
               for x, y, s in zip(col["x_m"], col["y_m"], road.waypoint_s_m)]
    assert np.max(np.abs(offsets)) < 3.0                 # smoothing_m = 2 m
    assert len(road.waypoint_s_m) == len(col["x_m"])
    assert np.all(np.diff(road.waypoint_s_m) > 0.0)


@pytest.mark.parametrize("name", ["a16_e_baiano_avellino", "alps_furka_pass_west"])
def test_rebuilding_a_resampled_road_keeps_it(bundled, name):
    # the node builds its road from a Path of samples of the planner's road
    road, _ = bundled[name]
    samples = road.resample(2.0)
    again = Road.from_points(samples.x_m, samples.y_m, source="<Path message>")
    assert again.length_m == pytest.approx(road.length_m, rel=2e-4)
    s = np.arange(10.0, road.length_m - 10.0, 25.0)
    x, y = road.position(s)
    found = np.array([again.project(a, b, s_guess_m=t)[0] for a, b, t in zip(x, y, s)])
    rho = road.curvature(s)
    assert np.max(np.abs(again.curvature(found) - rho)) < 0.05 * np.max(np.abs(rho))
    offsets = [again.project(a, b, s_guess_m=t)[1] for a, b, t in zip(x, y, s)]
    assert np.max(np.abs(offsets)) < 0.5


# ------------------------------------------------------------------------------------------------
# file formats agree


def write_gpx(path: Path, lat: np.ndarray, lon: np.ndarray, *, kind: str) -> None:
    points = "\n".join(f'      <{kind} lat="{a:.7f}" lon="{b:.7f}"><ele>100</ele></{kind}>' for a, b in zip(lat, lon))
    if kind == "trkpt":
        body = f"  <trk><name>t</name><trkseg>\n{points}\n  </trkseg></trk>"
    else:
        body = f"  <rte><name>r</name>\n{points}\n  </rte>"
    path.write_text('<?xml version="1.0" encoding="UTF-8"?>\n'
                    '<gpx version="1.1" creator="test" xmlns="http://www.topografix.com/GPX/1/1">\n'
                    f'  <wpt lat="0" lon="0"><name>not part of the road</name></wpt>\n{body}\n</gpx>\n')


def assert_same_road(a: Road, b: Road, tol_m: float) -> None:
    assert a.length_m == pytest.approx(b.length_m, abs=tol_m)
    s = np.linspace(0.0, min(a.length_m, b.length_m), 500)
    xa, ya = a.position(s)
    xb, yb = b.position(s)
    assert np.max(np.hypot(xa - xb, ya - yb)) < tol_m
    assert np.max(np.abs(a.curvature(s) - b.curvature(s))) < 1e-4


@pytest.fixture(scope="module")
def a16(bundled):
    return bundled["a16_e_baiano_avellino"]


def test_csv_latlon_columns_give_the_same_road(a16, tmp_path):
    road, col = a16
    path = tmp_path / "latlon.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["name", "lon", "lat"])          # other order, an ignored column
        for k, (a, b) in enumerate(zip(col["lat"], col["lon"])):
            w.writerow([f"p{k}", b, a])
    assert_same_road(load_road(path), road, 0.5)


@pytest.mark.parametrize("kind", ["trkpt", "rtept"])
def test_gpx_gives_the_same_road(a16, tmp_path, kind):
    road, col = a16
    path = tmp_path / "road.gpx"
    write_gpx(path, col["lat"], col["lon"], kind=kind)
    loaded = load_road(path)
    assert loaded.source == str(path)
    assert_same_road(loaded, road, 0.5)


@pytest.mark.parametrize("wrap", ["geometry", "feature", "collection"])
def test_geojson_gives_the_same_road(a16, tmp_path, wrap):
    road, col = a16
    line = {"type": "LineString", "coordinates": [[b, a, 500.0] for a, b in zip(col["lat"], col["lon"])]}
    doc = {"geometry": line,
           "feature": {"type": "Feature", "properties": {"name": "A16"}, "geometry": line},
           "collection": {"type": "FeatureCollection", "features": [
               {"type": "Feature", "properties": {}, "geometry": {"type": "Point", "coordinates": [14.5, 40.9]}},
               {"type": "Feature", "properties": {}, "geometry": line}]}}[wrap]
    path = tmp_path / ("road.geojson" if wrap != "feature" else "road.json")
    path.write_text(json.dumps(doc))
    assert_same_road(load_road(path), road, 0.5)


def test_from_latlon_equals_from_points(a16):
    road, col = a16
    assert_same_road(Road.from_latlon(col["lat"], col["lon"]), road, 0.05)


# ------------------------------------------------------------------------------------------------
# queries


@pytest.mark.parametrize("name, offset_m", [("alps_furka_pass_west", 3.0), ("a1_s_firenze_arezzo_chiusi", 10.0)])
def test_project_recovers_arc_length_and_signed_offset(bundled, name, offset_m):
    road, _ = bundled[name]
    rng = np.random.default_rng(1)
    for s in rng.uniform(0.02 * road.length_m, 0.98 * road.length_m, 25):
        x, y = road.position(s)
        h = road.heading(s)
        for side in (1.0, -1.0):     # left of the direction of travel is positive
            px, py = x - side * offset_m * math.sin(h), y + side * offset_m * math.cos(h)
            for guess in (None, s + 30.0):
                s_found, lateral = road.project(px, py, s_guess_m=guess)
                assert s_found == pytest.approx(s, abs=0.05)
                assert lateral == pytest.approx(side * offset_m, abs=0.01)


def test_project_with_guess_keeps_to_the_guessed_branch():
    # a hairpin: the two legs are 20 m apart; a point 16 m left of the outbound leg is 4 m left
    # of the return leg
    leg = np.arange(0.0, 201.0, 20.0)
    road = Road.from_points(np.concatenate([leg, leg[::-1]]), np.concatenate([np.zeros(11), np.full(11, 20.0)]))

    def check(s, lateral):
        # the returned point is the foot of the perpendicular
        x, y = road.position(s)
        h = road.heading(s)
        assert math.hypot(100.0 - x, 16.0 - y) == pytest.approx(abs(lateral), abs=1e-3)
        assert (100.0 - x) * math.cos(h) + (16.0 - y) * math.sin(h) == pytest.approx(0.0, abs=1e-2)

    s_out, lateral = road.project(100.0, 16.0, s_guess_m=90.0, window_m=50.0)
    assert s_out == pytest.approx(100.0, abs=0.5)
    assert lateral == pytest.approx(16.0, abs=2.0)        # the road is within smoothing_m of the legs
    check(s_out, lateral)
    s_global, lateral = road.project(100.0, 16.0)
    assert s_global > 200.0 and lateral == pytest.approx(4.0, abs=2.0)    # left of the westbound leg
    check(s_global, lateral)
    s_back, _ = road.project(100.0, 16.0, s_guess_m=s_global + 20.0)
    assert s_back == pytest.approx(s_global, abs=0.01)


def test_queries_are_vectorised_and_clip_arc_length():
    road = Road.from_points(*arc(100.0, 10.0, 0.5))
    s = np.array([[-5.0, 0.0], [50.0, road.length_m + 7.0]])
    x, y = road.position(s)
    assert x.shape == y.shape == road.heading(s).shape == road.curvature(s).shape == road.speed_limit(s).shape == (2, 2)
    assert (x[0, 0], y[0, 0]) == pytest.approx((x[0, 1], y[0, 1]))
    assert np.ndim(road.curvature(50.0)) == 0
    assert isinstance(float(road.position(3.0)[0]), float)


def test_resample_spacing_and_ends():
    road = Road.from_points(*arc(100.0, 10.0, 0.5), speed_limit_mps=20.0)
    samples = road.resample(7.0)
    assert isinstance(samples, RoadSamples)
    n = len(samples.s_m)
    assert all(len(getattr(samples, f.name)) == n for f in dataclasses.fields(samples))
    assert samples.s_m[0] == 0.0 and samples.s_m[-1] == road.length_m
    assert np.allclose(np.diff(samples.s_m)[:-1], 7.0)
    assert 0.0 < samples.s_m[-1] - samples.s_m[-2] <= 7.0
    assert np.all((samples.heading_rad >= -math.pi) & (samples.heading_rad < math.pi))
    assert np.all(samples.speed_limit_mps == 20.0)
    x, y = road.position(samples.s_m)
    assert np.array_equal(x, samples.x_m) and np.array_equal(y, samples.y_m)
    exact = Road.from_points([0.0, 100.0], [0.0, 0.0]).resample(25.0)
    assert np.allclose(exact.s_m, [0.0, 25.0, 50.0, 75.0, 100.0])
    assert np.all(np.isinf(exact.speed_limit_mps))
    with pytest.raises(RoadError, match="ds_m"):
        road.resample(0.0)


def test_speed_limit_is_piecewise_constant_from_each_waypoint():
    x = np.array([0.0, 100.0, 200.0, 300.0, 400.0, 500.0])
    limits = [30.0, 30.0, 20.0, np.inf, 10.0, 10.0]
    road = Road.from_points(x, np.zeros_like(x), speed_limit_mps=limits)
    assert np.allclose(road.waypoint_s_m, x)
    s = np.array([0.0, 150.0, 199.9, 200.0, 250.0, 300.0, 399.0, 400.0, 450.0, 500.0])
    assert np.array_equal(road.speed_limit(s), [30, 30, 30, 20, 20, np.inf, np.inf, 10, 10, 10])
    assert np.all(np.isinf(Road.from_points(x, np.zeros_like(x)).speed_limit(s)))


def test_duplicate_waypoints_are_dropped_with_a_warning_and_keep_the_later_limit():
    with pytest.warns(UserWarning, match=r"dropped 2 consecutive duplicate"):
        road = Road.from_points([0.0, 100.0, 100.0, 100.0, 200.0], [0.0, 0.0, 0.0, 0.0, 0.0],
                                speed_limit_mps=[30.0, 25.0, 20.0, 15.0, 10.0], source="dups")
    assert len(road.waypoint_s_m) == 3
    assert road.speed_limit(150.0) == 15.0


def test_slice_restarts_arc_length_and_keeps_geometry():
    x, y = arc(200.0, 20.0, 0.75)
    limits = np.where(np.arange(len(x)) < 20, 25.0, 15.0)
    road = Road.from_points(x, y, speed_limit_mps=limits, source="circle")
    part = road.slice(100.0, 600.0)
    assert part.length_m == pytest.approx(500.0)
    assert "circle" in part.source
    s = np.linspace(0.0, 500.0, 101)
    assert np.allclose(np.column_stack(part.position(s)), np.column_stack(road.position(s + 100.0)))
    assert np.allclose(part.curvature(s), road.curvature(s + 100.0))
    assert np.allclose(np.cos(part.heading(s) - road.heading(s + 100.0)), 1.0)
    assert np.array_equal(part.speed_limit(s), road.speed_limit(s + 100.0))
    assert part.speed_limit(0.0) == 25.0
    with pytest.raises(RoadError, match="circle"):
        road.slice(600.0, 100.0)
    with pytest.raises(RoadError, match="slice"):
        road.slice(0.0, road.length_m + 10.0)


def test_road_is_immutable_and_picklable():
    road = Road.from_points(*arc(100.0, 10.0, 0.5))
    with pytest.raises(dataclasses.FrozenInstanceError):
        road.source = "other"
    with pytest.raises(ValueError):
        road.waypoint_s_m[0] = 1.0
    copy = pickle.loads(pickle.dumps(road))
    assert copy.length_m == road.length_m
    assert copy.curvature(55.0) == road.curvature(55.0)


def test_queries_are_fast(bundled):
    import time

    road, _ = bundled["a1_s_firenze_arezzo_chiusi"]
    s = np.sort(np.random.default_rng(2).uniform(0.0, road.length_m, 100))
    x, y = road.position(60_000.0)

    def best_of(f, repeat=200):
        times = []
        for _ in range(repeat):
            t = time.perf_counter()
            f()
            times.append(time.perf_counter() - t)
        return min(times)

    assert best_of(lambda: road.curvature(s)) < 1e-4
    assert best_of(lambda: road.position(s)) < 1e-4
    assert best_of(lambda: road.speed_limit(s)) < 1e-4
    assert best_of(lambda: road.project(x + 2.0, y, s_guess_m=60_010.0)) < 2e-4


# ------------------------------------------------------------------------------------------------
# bad input


def expect_error(path: Path, *fragments: str, **options) -> str:
    with pytest.raises(RoadError) as info:
        load_road(path, **options)
    message = str(info.value)
    assert path.name in message
    for fragment in fragments:
        assert fragment in message, message
    return message


def write(tmp_path: Path, name: str, text: str | bytes) -> Path:
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


def test_missing_file(tmp_path):
    expect_error(tmp_path / "nowhere.csv", "no such")


def test_empty_file(tmp_path):
    expect_error(write(tmp_path, "empty.csv", ""), "empty")
    expect_error(write(tmp_path, "blank.gpx", "\n  \n"), "empty")


def test_unreadable_encoding(tmp_path):
    expect_error(FIXTURES / "utf16.csv", "UTF-8")
    expect_error(write(tmp_path, "latin1.csv", "x_m,y_m,név\n0,0,é\n".encode("latin-1")), "UTF-8")


def test_wrong_columns_name_what_exists_and_what_is_needed(tmp_path):
    message = expect_error(FIXTURES / "wrong_columns.csv", "'east'", "'north'", "'name'", "x_m", "lat")
    assert "y_m" in message and "lon" in message
    expect_error(write(tmp_path, "only_x.csv", "x_m,lat\n0,1\n2,3\n"), "'x_m'", "'lat'")
    expect_error(write(tmp_path, "headerless.csv", "0,0\n100,0\n"), "header")


def test_non_numeric_cell_names_the_line(tmp_path):
    expect_error(FIXTURES / "non_numeric.csv", "line 4", "'abc'", "y_m")
    expect_error(write(tmp_path, "short_row.csv", "x_m,y_m\n0,0\n100\n"), "line 3", "y_m")


def test_fewer_than_two_distinct_points(tmp_path):
    expect_error(write(tmp_path, "one.csv", "x_m,y_m\n5,5\n"), "two points")
    expect_error(write(tmp_path, "header_only.csv", "x_m,y_m\n"), "two points")
    with pytest.warns(UserWarning, match="duplicate"):
        expect_error(write(tmp_path, "same.csv", "x_m,y_m\n5,5\n5,5\n5,5\n"), "two distinct")


def test_nan_and_inf(tmp_path):
    expect_error(write(tmp_path, "nan.csv", "x_m,y_m\n0,0\n100,nan\n200,0\n"), "line 3", "NaN")
    expect_error(write(tmp_path, "inf.csv", "lat,lon\n46,8\n46.1,inf\n"), "line 3", "NaN or infinite")
    with pytest.raises(RoadError, match="<arrays>.*point 1"):
        Road.from_points([0.0, np.nan, 2.0], [0.0, 1.0, 2.0])


def test_latitude_and_longitude_out_of_range(tmp_path):
    expect_error(FIXTURES / "bad_latitude.csv", "line 3", "latitude 95", "[-90, 90]")
    expect_error(write(tmp_path, "lon.csv", "lat,lon\n46,8\n46,-181\n"), "line 3", "longitude -181", "[-180, 180]")
    path = tmp_path / "bad.gpx"
    write_gpx(path, np.array([46.0, 46.001, 100.0]), np.array([8.0, 8.0, 8.0]), kind="trkpt")
    expect_error(path, "trkpt 2", "latitude 100")


def test_consecutive_duplicates_warn_and_load(tmp_path):
    path = write(tmp_path, "dups.csv", "x_m,y_m\n0,0\n100,0\n100,0\n200,10\n200,10\n300,10\n")
    with pytest.warns(UserWarning, match=r"dups\.csv: dropped 2 consecutive duplicate point\(s\), the first at line 4"):
        road = load_road(path)
    assert len(road.waypoint_s_m) == 4


def test_jump_larger_than_max_gap(tmp_path):
    path = write(tmp_path, "gap.csv", "x_m,y_m\n0,0\n100,0\n20100,0\n")
    expect_error(path, "line 3", "line 4", "20000.0 m", "max_gap_m")
    assert load_road(path, max_gap_m=30000.0).length_m == pytest.approx(20100.0)
    with pytest.raises(RoadError, match="point 1 and point 2"):
        Road.from_points([0.0, 10.0, 60.0], [0.0, 0.0, 0.0], max_gap_m=20.0)


def test_bad_speed_limit(tmp_path):
    expect_error(write(tmp_path, "neg.csv", "x_m,y_m,speed_limit_mps\n0,0,20\n100,0,-5\n200,0,20\n"),
                 "line 3", "speed limit -5")
    expect_error(write(tmp_path, "nanlim.csv", "x_m,y_m,speed_limit_mps\n0,0,20\n100,0,nan\n"),
                 "line 3", "speed limit nan")
    expect_error(write(tmp_path, "textlim.csv", "x_m,y_m,speed_limit_mps\n0,0,fast\n100,0,20\n"),
                 "line 2", "'fast'")
    road = load_road(write(tmp_path, "nolimit.csv", "x_m,y_m,speed_limit_mps\n0,0,\n100,0,20\n200,0,inf\n"))
    assert road.speed_limit(50.0) == np.inf and road.speed_limit(150.0) == 20.0
    with pytest.raises(RoadError, match="speed limit"):
        Road.from_points([0.0, 1.0], [0.0, 0.0], speed_limit_mps=[10.0, -1.0])
    with pytest.raises(RoadError, match="shape \\(3,\\) for 2 waypoints"):
        Road.from_points([0.0, 1.0], [0.0, 0.0], speed_limit_mps=[10.0, 1.0, 2.0])


def test_unknown_suffix(tmp_path):
    expect_error(write(tmp_path, "road.txt", "x_m,y_m\n0,0\n1,1\n"), "'.txt'", ".csv", ".gpx", ".geojson")


def test_gpx_without_points(tmp_path):
    expect_error(FIXTURES / "no_points.gpx", "trkpt", "rtept")
    expect_error(write(tmp_path, "broken.gpx", "<gpx><trk>"), "XML")
    expect_error(write(tmp_path, "kml.gpx", "<kml><trkpt lat='1' lon='2'/></kml>"), "<kml>")
    expect_error(write(tmp_path, "nolat.gpx", "<gpx><rte><rtept lon='2'/><rtept lat='1' lon='2'/></rte></gpx>"),
                 "rtept 0", "'lat'")


def test_geojson_without_linestring(tmp_path):
    expect_error(FIXTURES / "point.geojson", "Point", "LineString")
    line = {"type": "LineString", "coordinates": [[8.0, 46.0], [8.001, 46.0]]}
    two = {"type": "FeatureCollection", "features": [{"type": "Feature", "geometry": line}] * 2}
    expect_error(write(tmp_path, "two.geojson", json.dumps(two)), "2 LineString")
    expect_error(write(tmp_path, "multi.json", json.dumps({"type": "MultiLineString", "coordinates": []})),
                 "'MultiLineString'", "LineString")
    expect_error(write(tmp_path, "list.geojson", "[1, 2]"), "LineString")
    expect_error(write(tmp_path, "broken.geojson", "{\"type\": "), "JSON")
    bad = {"type": "LineString", "coordinates": [[8.0, 46.0], ["8.1", 46.0]]}
    expect_error(write(tmp_path, "strings.geojson", json.dumps(bad)), "coordinate 1")


def test_path_that_doubles_back(tmp_path):
    expect_error(write(tmp_path, "back.csv", "x_m,y_m\n0,0\n100,0\n0,0.5\n"), "doubles back", "line 3")


def test_bad_arrays_and_options():
    with pytest.raises(RoadError, match="3 x values but 2 y values"):
        Road.from_points([0.0, 1.0, 2.0], [0.0, 1.0])
    with pytest.raises(RoadError, match="<Path message>.*numbers"):
        Road.from_points(["a", "b"], [0.0, 1.0], source="<Path message>")
    with pytest.raises(RoadError, match="smoothing_m"):
        Road.from_points([0.0, 1.0], [0.0, 0.0], smoothing_m=-1.0)
    with pytest.raises(RoadError, match="max_gap_m"):
        Road.from_points([0.0, 1.0], [0.0, 0.0], max_gap_m=0.0)
    road = Road.from_points([0.0, 100.0], [0.0, 0.0])
    with pytest.raises(RoadError, match="x_m"):
        road.project(float("nan"), 0.0)


def test_no_warning_for_clean_bundled_input():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_road(ROUTES / "a16_e_baiano_avellino.csv")
