"""Line definitions (JSON / CSV), design geometry, sections and chainage placement of runs."""

import json
import math

import numpy as np
import pytest
from scipy import signal

from trackscope.ingest.placement import place_run
from trackscope.simulate.line_run import speed_profile
from trackscope.track.curving import quasi_static_curving
from trackscope.track.earth import local_to_latlon
from trackscope.track.line import (
    Curve,
    Line,
    LineError,
    Station,
    integrate_shape,
    lateral_sign,
    load_line,
    split_sections,
)


def make_line(length_m=10_000.0, heading0_rad=0.7):
    curves = [
        Curve(1200, 1900, 600, 80, 80, 70),
        Curve(3300, 4500, -450, 90, 100, 90),
        Curve(6000, 6600, 1000, 60, 60, 40),
        Curve(8000, 9000, -800, 70, 70, 55),
    ]
    line = Line("T", "Test", [Station("A", "A", 0.0), Station("B", "B", length_m / 2), Station("C", "C", length_m)],
                curves=curves, speed_limits=[(3200, 4600, 70.0)], max_speed_kmh=90)
    cg = np.arange(0, length_m + 1, 1.0)
    e, n, _ = integrate_shape(line.curvature_at(cg), 1.0, heading0_rad=heading0_rad)
    lat, lon = local_to_latlon(e, n, 35.0, 139.0)
    stations = [Station(s.code, s.name, s.chainage_m, float(lat[int(s.chainage_m)]), float(lon[int(s.chainage_m)]))
                for s in line.stations]
    return Line("T", "Test", stations, curves=curves, speed_limits=[(3200, 4600, 70.0)], max_speed_kmh=90)


def synthetic_run(line, direction, seed, outages=(), dist_scale=1.003, x_m=7.0):
    """Yaw rate (quasi-static curving + irregularity-like noise), biased distance, noisy GNSS."""
    rng = np.random.default_rng(seed)
    t, c, v = speed_profile(line, direction, fs_hz=100, seed=seed)
    qs = quasi_static_curving(t, c, v, line, direction, sensor_x_m=x_m, dynamic_roll=True)
    b, a = signal.butter(2, [0.3 / 50, 3 / 50], "band")
    yaw = qs["yaw_rate_rps"] + signal.lfilter(b, a, rng.normal(0, 0.004, len(t))) + rng.normal(0, 0.002, len(t)) + 5e-4
    vm = v * dist_scale
    dm = np.concatenate([[0], np.cumsum(0.5 * (vm[1:] + vm[:-1]) * np.diff(t))])
    lat = np.full(len(t), np.nan)
    lon = np.full(len(t), np.nan)
    fix = np.arange(0, len(t), 100)
    for t0, t1 in outages:
        fix = fix[(t[fix] < t0) | (t[fix] > t1)]
    la, lo = line.position_at(c[fix])
    ar = lambda n: 3 * signal.lfilter([math.sqrt(1 - math.exp(-2 / 30))], [1, -math.exp(-1 / 30)], rng.normal(0, 1, n))
    lat[fix] = la + (ar(len(fix)) + rng.normal(0, 1, len(fix))) / 6.371e6 * 180 / np.pi
    lon[fix] = lo + (ar(len(fix)) + rng.normal(0, 1, len(fix))) / (6.371e6 * np.cos(np.radians(35))) * 180 / np.pi
    return {"t": t, "c": c, "v": v, "yaw": yaw, "d": dm, "lat": lat, "lon": lon, "speed": vm}


def test_curvature_and_cant_follow_the_clothoid():
    cv = Curve(100, 500, -400, 50, 100, 80)
    line = Line("X", "X", [Station("A", "A", 0, 35, 139), Station("B", "B", 1000, 35.001, 139.01)], curves=[cv])
    c = np.array([50, 100, 125, 150, 300, 400, 450, 500, 600])
    k = line.curvature_at(c)
    np.testing.assert_allclose(k, [0, 0, -0.5 / 400, -1 / 400, -1 / 400, -1 / 400, -0.5 / 400, 0, 0], atol=1e-12)
    # cant has the curvature's sign (left-hand curve: right rail higher = negative) and ramps alike
    np.testing.assert_allclose(line.cant_at(c), np.sign(k) * np.abs(k) * 400 * 0.080, atol=1e-12)
    assert line.cant_angle_at([300])[0] == pytest.approx(-math.asin(0.080 / (1.067 + 0.065)))


def test_json_and_csv_round_trip_and_sections():
    line = make_line()
    d = line.to_dict()
    again = load_line(json.dumps(d))
    assert [s.code for s in again.stations] == ["A", "B", "C"]
    assert again.sections() == line.sections()
    assert again.sections()[0].code == "A-B"
    np.testing.assert_allclose(again.curvature_at(np.arange(0, 10000, 7.0)), line.curvature_at(np.arange(0, 10000, 7.0)))
    rows = ["# code: T", "# name: Test", "# gauge_m: 1.067",
            "record,code,name,chainage_m,lat_deg,lon_deg,start_m,end_m,radius_m,transition_in_m,transition_out_m,cant_mm,kmh"]
    for s in line.stations:
        rows.append(f"station,{s.code},{s.name},{s.chainage_m},{s.lat_deg},{s.lon_deg},,,,,,,")
    for c in line.curves:
        rows.append(f"curve,,,,,,{c.start_m},{c.end_m},{c.radius_m},{c.transition_in_m},{c.transition_out_m},{c.cant_mm},")
    rows.append("speed,,,,,,3200,4600,,,,,70")
    from_csv = load_line("\n".join(rows))
    assert from_csv.to_dict()["curves"] == d["curves"]
    assert from_csv.speed_limit_at([3000, 4000])[1] == 70
    assert from_csv.speed_limit_at([3000])[0] == from_csv.max_speed_kmh


@pytest.mark.parametrize("bad, message", [
    ({"code": "X", "stations": [{"code": "A", "chainage_m": 0}]}, "two stations"),
    ({"code": "X", "stations": [{"code": "A", "chainage_m": 10}, {"code": "B", "chainage_m": 10}]}, "increasing"),
    ({"code": "X", "stations": [{"code": "A", "chainage_m": 0}, {"code": "B", "chainage_m": 900}],
      "curves": [{"start_m": 100, "end_m": 200, "radius_m": 300, "transition_in_m": 80, "transition_out_m": 80}]},
     "transitions"),
    ({"code": "X", "stations": [{"code": "A"}, {"code": "B", "chainage_m": 1}]}, "invalid"),
])
def test_invalid_lines_raise_line_error(bad, message):
    with pytest.raises(LineError, match=message):
        load_line(bad)


def test_derived_polyline_passes_through_the_stations_and_bends_with_the_curves():
    line = make_line()
    lat, lon = line.position_at([s.chainage_m for s in line.stations])
    np.testing.assert_allclose(lat, [s.lat_deg for s in line.stations], atol=1e-8)
    np.testing.assert_allclose(lon, [s.lon_deg for s in line.stations], atol=1e-8)
    # heading change across the first (right-hand) curve = integral of the curvature
    h = line.heading_at([1100.0, 2000.0])
    expected = (1900 - 1200 - 80) / 600  # full part + two half transitions
    assert h[1] - h[0] == pytest.approx(expected, rel=0.01)


def test_split_sections_masks():
    line = make_line()
    c = np.array([0.0, 100.0, 4999.0, 5000.0, 10000.0, np.nan])
    spans = split_sections(c, line)
    assert [s.code for s in spans] == ["A-B", "B-C"]
    assert spans[0].mask.tolist() == [True, True, True, False, False, False]
    assert spans[1].mask.tolist() == [False, False, False, True, True, False]


def test_lateral_sign():
    assert lateral_sign("up") == 1.0 and lateral_sign("down") == -1.0
    with pytest.raises(ValueError):
        lateral_sign("sideways")


# measured 2026-12-17: max |error| between the first and last transition, over the whole moving
# run, and the placement residual (m); the bounds add 0.2 / 0.3 / 0.1 m (the product target is 1 m)
@pytest.mark.parametrize("direction, seed, anchored_m, moving_m, residual_m", [
    ("up", 0, 0.59, 1.05, 0.087), ("down", 1, 0.64, 1.73, 0.212), ("up", 2, 0.37, 0.41, 0.093),
    ("down", 3, 0.78, 0.84, 0.204)])
def test_placement_after_curvature_alignment_is_within_a_metre(direction, seed, anchored_m, moving_m, residual_m):
    line = make_line()
    run = synthetic_run(line, direction, seed, outages=[(200, 320)])
    p = place_run(run["t"], run["d"], run["lat"], run["lon"], run["yaw"], run["speed"], line, None,
                  sensor_x_m=7.0, half_base_m=6.95)
    assert p.direction == direction
    assert p.method == "gnss+curvature"
    assert p.details["n_anchors"] == 8
    moving = run["v"] > 1
    err = p.chainage_m - run["c"]
    anchored = moving & (run["c"] > 1200) & (run["c"] < 9000)  # between the first and last transition
    assert np.abs(err[anchored]).max() < min(anchored_m + 0.2, 1.0)
    assert np.abs(err[moving]).max() < moving_m + 0.3
    assert p.residual_m < residual_m + 0.1
    assert p.matched_stations == (["A", "B", "C"] if direction == "up" else ["C", "B", "A"])
    # GNSS alone is clearly worse: the curvature alignment is what brings it under a metre
    g = place_run(run["t"], run["d"], run["lat"], run["lon"], np.zeros_like(run["yaw"]), run["speed"], line, direction)
    assert g.method == "gnss"
    assert np.abs(g.chainage_m - run["c"])[anchored].max() > np.abs(err[anchored]).max()


def test_placement_without_gnss_from_the_start_station_and_curvature():
    line = make_line()
    run = synthetic_run(line, "up", 5, dist_scale=1.004)
    p = place_run(run["t"], run["d"], None, None, run["yaw"], run["speed"], line, "up", from_station="A",
                  sensor_x_m=7.0, half_base_m=6.95)
    assert p.method == "curvature"
    anchored = (run["v"] > 1) & (run["c"] > 1200) & (run["c"] < 9000)
    assert np.abs(p.chainage_m - run["c"])[anchored].max() < 0.6  # measured 0.38 m


def test_unplaceable_run_says_so():
    line = make_line()
    t = np.arange(0, 10, 0.01)
    p = place_run(t, t * 10, None, None, np.zeros_like(t), np.full_like(t, 10.0), line, None)
    assert p.method == "none" and np.isnan(p.chainage_m).all() and p.warnings


def test_placement_with_a_recording_car_curvature_instead_of_the_design():
    line = make_line()
    run = synthetic_run(line, "down", 7)
    g = np.arange(-500.0, 10_500.0, 0.25)
    rng = np.random.default_rng(0)
    measured = line.curvature_at(g) + rng.normal(0, 2e-5, len(g))  # a TRV's curvature channel
    p = place_run(run["t"], run["d"], run["lat"], run["lon"], run["yaw"], run["speed"], line, "down",
                  reference_curvature=(g, measured), sensor_x_m=7.0, half_base_m=6.95)
    assert p.method == "gnss+curvature" and p.details["n_anchors"] >= 6
    anchored = (run["v"] > 1) & (run["c"] > 1200) & (run["c"] < 9000)
    assert np.abs(p.chainage_m - run["c"])[anchored].max() < 0.6  # measured 0.40 m


def test_straight_line_gnss_only_and_stations_only():
    line = Line("S", "Straight", [Station("A", "A", 0.0, 35.0, 139.0), Station("B", "B", 4000.0, 35.0, 139.0439)])
    t = np.arange(0, 200, 0.01)
    v = np.full_like(t, 20.0)
    c = 20.0 * t
    lat, lon = line.position_at(c)
    rng = np.random.default_rng(2)
    lat = np.where(np.arange(len(t)) % 100 == 0, lat + rng.normal(0, 2, len(t)) / 111_000, np.nan)
    lon = np.where(np.isfinite(lat), lon, np.nan)
    p = place_run(t, c, lat, lon, np.zeros_like(t), v, line, None)
    assert p.method == "gnss" and p.direction == "up" and p.details.get("n_anchors", 0) == 0
    # measured 0.000 m: on a straight line the distance scaled to the fixes is the chainage
    assert np.abs(p.chainage_m - c).max() < 0.1
    assert any("GNSS only" in w for w in p.warnings)
    s = place_run(t, c, None, None, np.zeros_like(t), v, line, None, from_station="B", to_station="A")
    assert s.method == "stations" and s.direction == "down"
    np.testing.assert_allclose(s.chainage_m, 4000.0 - c, atol=0.5)  # scaled to the station span
