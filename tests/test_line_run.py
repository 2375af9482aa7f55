"""The whole-line run simulator: speed profile, GNSS outages, down runs, truth files."""

import gzip
import json

import numpy as np
import pandas as pd
import pytest

from trackscope.track.line import Curve, Line, Station
from trackscope.simulate.defects import Defect
from trackscope.simulate.line_run import simulate_line_run, speed_profile, true_track


@pytest.fixture(scope="module")
def line():
    return Line("L", "L", [Station("A", "A", 0.0, 35.0, 139.0), Station("B", "B", 1500.0, 35.0, 139.0165),
                           Station("C", "C", 3000.0, 35.0, 139.033)],
                curves=[Curve(600, 1100, 600, 60, 60, 60)], speed_limits=[(500, 1200, 50.0)], max_speed_kmh=80)


def test_speed_profile_respects_limits_and_stops(line):
    t, c, v = speed_profile(line, "down", fs_hz=50, dwell_s=20, seed=1)
    assert c[0] == 3000.0 and c[-1] == pytest.approx(0.0, abs=0.01)
    assert np.all(np.diff(c) <= 1e-9)  # down: decreasing chainage
    assert v.max() <= 80 / 3.6 + 0.05
    assert v[(c > 550) & (c < 1150)].max() <= 50 / 3.6 + 0.05
    at_b = np.abs(c - 1500) < 0.01
    assert at_b.sum() / 50 >= 19  # standing ~20 s at the intermediate station
    acc = np.gradient(v, t)
    assert acc.max() < 0.7 and acc.min() > -0.8


def test_true_track_is_fixed_and_defects_grow(line):
    d = [Defect("dip", 2000, 2006, -8.0, growth_per_day=0.01), Defect("degradation", 200, 500, growth_per_day=0.02)]
    a = true_track(line, day=0, defects=d, seed=5)
    b = true_track(line, day=50, defects=d, seed=5)
    c = a["chainage_m"]
    far = (c > 1000) & (c < 1900)
    np.testing.assert_array_equal(a["vertical_m"][far], b["vertical_m"][far])  # same track elsewhere
    i = np.argmin(np.abs(c - 2003))
    base = true_track(line, day=0, seed=5)["vertical_m"][i]
    assert a["vertical_m"][i] - base == pytest.approx(-0.008, abs=1e-4)
    assert b["vertical_m"][i] - base == pytest.approx(-0.012, abs=1e-4)
    mid = (c > 320) & (c < 380)
    np.testing.assert_allclose(b["lateral_m"][mid], 2.0 * a["lateral_m"][mid])


def test_simulated_down_run_files(line, tmp_path):
    out = simulate_line_run(tmp_path / "r.csv.gz", line, direction="down", seed=3, gnss_outages=[(30.0, 60.0)],
                            acc_convention="android", dwell_s=5, metadata={"started_at": "2026-12-01T08:00:00+09:00"})
    meta = json.loads(out["metadata"].read_text())
    assert meta["direction"] == "down" and meta["from_station"] == "C" and meta["to_station"] == "A"
    assert meta["sensor"]["acc_convention"] == "android" and meta["started_at"].startswith("2026-12-01")
    log = pd.read_csv(out["log"], comment="#")
    fixes = log["lat_deg"].notna()
    in_gap = (log["time_s"] >= 30) & (log["time_s"] <= 60)
    assert fixes.sum() > 100 and not (fixes & in_gap).any()
    assert log.loc[in_gap, "speed_mps"].isna().all()
    assert log["acc_z_g"].median() == pytest.approx(1.0, abs=0.02)  # android: + specific force
    truth = pd.read_csv(out["truth"])
    assert truth["chainage_m"].iloc[0] == pytest.approx(3000, abs=0.5)
    assert truth["chainage_m"].iloc[-1] == pytest.approx(0, abs=0.5)
    # a down run through a right-hand (up) curve turns left: negative running-frame curvature
    in_curve = (truth["chainage_m"] > 700) & (truth["chainage_m"] < 1000)
    assert (truth.loc[in_curve, "curvature_1pm"] < 0).all()
    prof = pd.read_csv(out["profile"])
    assert prof["chainage_m"].is_monotonic_increasing
    with gzip.open(out["log"], "rt") as fh:
        assert fh.readline().startswith("#")
