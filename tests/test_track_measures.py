"""EN 13848 / 49 CFR 213 measure sets, their resolution statement, and model-free ride quality."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trackscope.track.en13848 import (
    band_profile,
    isolated_defect_template,
    measure_resolution,
    resolved_band,
)
from trackscope.track.measures import MEASURE_SETS, compute_measures, infer_measure_set, validate_measures_spec
from trackscope.track.ride import (
    DEFAULT_RIDE_THRESHOLDS,
    RideThresholds,
    find_ride_exceedances,
    ride_filter,
    ride_thresholds,
)
from trackscope.track.tolerances import INCH_MM, PRESETS, ToleranceError, ToleranceTable

GRID_M = 0.25


def _sine(length_m, wavelength_m, amplitude_mm):
    x = np.arange(0.0, length_m, GRID_M)
    return x, amplitude_mm * np.sin(2 * math.pi * x / wavelength_m)


def _interior(x, values, margin_m=150.0):
    m = (x > x[0] + margin_m) & (x < x[-1] - margin_m)
    return values[m]


def test_band_profile_separates_d1_and_d2():
    x, q15 = _sine(2000, 15.0, 2.0)
    _, q40 = _sine(2000, 40.0, 2.0)
    d1_of_15 = np.max(np.abs(_interior(x, band_profile(q15, GRID_M, "D1"))))
    d2_of_15 = np.max(np.abs(_interior(x, band_profile(q15, GRID_M, "D2"))))
    d1_of_40 = np.max(np.abs(_interior(x, band_profile(q40, GRID_M, "D1"))))
    d2_of_40 = np.max(np.abs(_interior(x, band_profile(q40, GRID_M, "D2"))))
    assert d1_of_15 == pytest.approx(2.0, rel=0.05)
    assert d2_of_40 == pytest.approx(2.0, rel=0.08)
    assert d2_of_15 < 0.4 and d1_of_40 < 0.6


def test_band_profile_never_invents_wavelengths_outside_the_estimate():
    # A 4 m wave is in D1 (3-25 m) but outside the estimate's 6-60 m band: the D1 channel of a
    # 6-60 m estimate must not carry it as if measured.
    x, q4 = _sine(1000, 4.0, 2.0)
    d1 = _interior(x, band_profile(q4, GRID_M, "D1", analysed_band_m=(6.0, 60.0)))
    assert np.max(np.abs(d1)) < 0.5
    d1_full = _interior(x, band_profile(q4, GRID_M, "D1", analysed_band_m=(3.0, 60.0)))
    assert np.max(np.abs(d1_full)) > 1.5


def test_resolved_band_follows_speed_and_sensor_band():
    assert resolved_band((6.0, 60.0), None) == (6.0, 60.0)
    assert resolved_band((6.0, 60.0), 85.0) == (6.0, 60.0)
    lo, hi = resolved_band((6.0, 60.0), 250.0, sensor_band_hz=(0.1, 8.0))
    assert lo == pytest.approx(250 / 3.6 / 8.0) and hi == 60.0
    lo, hi = resolved_band((6.0, 60.0), 18.0, sensor_band_hz=(0.1, 8.0))
    assert hi == pytest.approx(18 / 3.6 / 0.1)
    assert resolved_band((6.0, 60.0), 0.0) is None


def test_resolution_marks_reduced_confidence_where_the_band_is_not_covered():
    d1 = measure_resolution("D1", (6.0, 60.0), 85.0)
    assert d1.confidence == "reduced" and d1.resolved_m == (6.0, 25.0)
    assert "shorter than 6.0 m" in d1.note
    d1_wide = measure_resolution("D1", (3.0, 60.0), 85.0)
    assert d1_wide.confidence == "measured" and d1_wide.rms_share > d1.rms_share
    d2 = measure_resolution("D2", (6.0, 60.0), 85.0)
    assert d2.confidence == "reduced" and d2.resolved_m == (25.0, 60.0)
    # the 10 m versine is carried by 6-60 m at line speed, not at 250 km/h (8 Hz body limit -> 8.7 m)
    assert measure_resolution("versine_10m", (6.0, 60.0), 85.0).confidence == "measured"
    fast = measure_resolution("versine_10m", (6.0, 60.0), 250.0)
    assert fast.confidence == "reduced" and fast.resolved_m[0] == pytest.approx(8.68, abs=0.01)
    assert measure_resolution("D1", (6.0, 60.0), 0.0).confidence == "not resolved"


def test_fra_set_mid_chord_offsets_against_class_limits():
    # Wavelength = chord: the mid-chord offset is twice the amplitude (H = 1 - cos(pi) = 2).
    chord_m = 62 * 0.3048
    x, q = _sine(1000, chord_m, 20.0)
    m = compute_measures(x, q, np.zeros_like(q), np.full_like(q, 60.0), measure_set="fra",
                         table=PRESETS["us-49cfr213-class5"])
    mco = _interior(x, m.channels["vertical_mco_62ft_mm"])
    assert np.max(np.abs(mco)) == pytest.approx(40.0, rel=0.01)
    vert = [e for e in m.exceedances if e.channel == "vertical" and e.kind == "mco_62ft"]
    assert vert and all(e.threshold_mm == pytest.approx(1.25 * INCH_MM) for e in vert)
    assert not [e for e in m.exceedances if e.channel == "lateral"]
    # Class 1 allows 3 in = 76.2 mm: nothing.
    m1 = compute_measures(x, q, np.zeros_like(q), None, measure_set="fra", table=PRESETS["us-49cfr213-class1"])
    assert m1.exceedances == []


def _operator_en_table():
    t = isolated_defect_template(speed_bands_kmh=((0, 80), (80, 120)))
    limits = {"alert": 3.0, "intervention": 5.0, "immediate_action": 8.0}
    for row in t["levels"]:
        row["limit_mm"] = limits[row["name"]] * (1.5 if row["kind"] == "d2_peak" else 1.0)
    return ToleranceTable.from_dict(t)


def test_en13848_template_refuses_empty_limits():
    with pytest.raises(ToleranceError):
        ToleranceTable.from_dict(isolated_defect_template())


def test_en13848_isolated_defects_use_line_speed_and_d1_band():
    x, q = _sine(2000, 12.0, 4.0)  # D1, mean-to-peak 4 mm: over alert (3), under intervention (5)
    table = _operator_en_table()
    running = np.full_like(q, 130.0)  # the rows only cover up to 120 km/h
    line_speed = np.full_like(q, 100.0)
    m = compute_measures(x, q, np.zeros_like(q), running, measure_set="en13848", table=table,
                         line_speed_kmh=line_speed)
    d1 = [e for e in m.exceedances if e.kind == "d1_peak" and e.channel == "vertical"]
    assert d1 and {e.level for e in d1} == {"alert"}
    inner = [e for e in d1 if 200 < e.peak_m < 1800]  # away from the band-pass's run-end transients
    assert inner and max(abs(e.peak_mm) for e in inner) == pytest.approx(4.0, rel=0.05)
    assert not [e for e in m.exceedances if e.kind == "d2_peak"]
    # Judged by running speed instead, no row applies.
    m_run = compute_measures(x, q, np.zeros_like(q), running, measure_set="en13848", table=table)
    assert m_run.exceedances == []


def test_en13848_sd_per_200m_against_the_confirmed_class_limits():
    x, q = _sine(2000, 15.0, 2.0)  # D1 SD = 2 / sqrt 2 = 1.41 mm: class C at 100 km/h (1.1 < SD <= 1.8)
    m = compute_measures(x, q, np.zeros_like(q), np.full_like(q, 100.0), measure_set="en13848",
                         table=PRESETS["en13848-6-longitudinal-level-sd"], sd_start_m=0.0)
    inner = [s for s in m.sd_200m if 200 <= s["start_m"] < 1600]
    assert inner and all(s["vertical_d1_sd_mm"] == pytest.approx(math.sqrt(2), rel=0.03) for s in inner)
    sd_ex = [e for e in m.exceedances if e.kind == "sd_200m" and 200 <= e.start_m < 1600]
    assert len(sd_ex) == len(inner) and {e.level for e in sd_ex} == {"C"}


def test_rows_outside_the_measure_set_are_reported_not_used():
    x, q = _sine(1000, 10.0, 20.0)
    table = ToleranceTable.from_dict({"name": "mixed", "levels": [
        {"name": "urgent", "limit_mm": 5.0, "kind": "versine_10m", "channel": "vertical"},
        {"name": "urgent", "limit_mm": 5.0, "kind": "mco_62ft", "channel": "vertical"}]})
    m = compute_measures(x, q, np.zeros_like(q), None, measure_set="jp-versine", table=table)
    assert {e.kind for e in m.exceedances} == {"versine_10m"}
    assert any("mco_62ft" in n for n in m.notes)


def test_infer_and_validate_measure_set():
    assert infer_measure_set(PRESETS["us-49cfr213-class4"]) == "fra"
    assert infer_measure_set(PRESETS["en13848-6-longitudinal-level-sd"]) == "en13848"
    assert infer_measure_set(None) == "jp-versine"
    assert set(MEASURE_SETS) == {"jp-versine", "en13848", "fra"}
    assert validate_measures_spec({"set": "fra"}) == {"set": "fra"}
    for bad in ({"set": "uic"}, {"sett": "fra"}, "fra",
                {"ride_thresholds": {"levels": [{"name": "a", "channel": "vertical", "limit_mps2": -1}]}}):
        with pytest.raises(ValueError):
            validate_measures_spec(bad)


def test_ride_filter_passes_the_band_and_removes_the_rest():
    fs = 100.0
    t = np.arange(0, 120, 1 / fs)

    def gain(f_hz):
        y = ride_filter(np.sin(2 * math.pi * f_hz * t), fs)
        mid = (t > 20) & (t < 100)
        return np.sqrt(2) * np.std(y[mid])

    assert gain(2.0) == pytest.approx(1.0, abs=0.02)
    assert gain(0.05) < 0.01 and gain(30.0) < 0.02
    assert gain(0.4) == pytest.approx(0.5, abs=0.02)  # Butterworth filtfilt: -3 dB twice = -6 dB at the corner
    with pytest.raises(ValueError):
        ride_filter(np.zeros(100), 15.0)


def test_ride_exceedances_with_default_unconfirmed_thresholds():
    x = np.arange(0, 500, GRID_M)
    a = np.zeros_like(x)
    a[(x > 100) & (x < 102)] = 2.2  # over level 1 (2.0) vertical
    a[(x > 300) & (x < 301)] = -3.4  # over level 3 (3.0)
    found = find_ride_exceedances(x, a, DEFAULT_RIDE_THRESHOLDS, "vertical")
    assert [(e.level, round(e.peak_mps2, 1)) for e in found] == [("level 1", 2.2), ("level 3", -3.4)]
    assert found[1].threshold_mps2 == 3.0
    lat = find_ride_exceedances(x, a, DEFAULT_RIDE_THRESHOLDS, "lateral")
    assert [e.level for e in lat] == ["level 2", "level 3"]  # lateral limits 1.5 / 2.0 / 2.5
    assert DEFAULT_RIDE_THRESHOLDS.confirmed is False and "UNCONFIRMED" in DEFAULT_RIDE_THRESHOLDS.name
    own = ride_thresholds({"name": "op", "confirmed": True,
                           "levels": [{"name": "high", "channel": "vertical", "limit_mps2": 3.0}]})
    assert isinstance(own, RideThresholds)
    assert [e.level for e in find_ride_exceedances(x, a, own, "vertical")] == ["high"]
