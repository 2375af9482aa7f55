"""Tolerance tables, presets, exceedances and the hunting wavelength."""

import json

import numpy as np
import pytest

from trackscope.track import tolerances as tol
from trackscope.track.hunting import hunting_frequency_hz, hunting_wavelength_m
from trackscope.track.stats import segment_sd


def test_us_presets_match_published_inches():
    c4 = tol.PRESETS["us-49cfr213-class4"]
    prof = [lv for lv in c4.levels_for("vertical", "mco_62ft")]
    assert len(prof) == 1 and prof[0].limit_mm == pytest.approx(2.0 * 25.4)
    c5 = tol.PRESETS["us-49cfr213-class5"]
    lat = {(lv.kind, lv.applies_to): lv.limit_mm for lv in c5.levels if lv.channel == "lateral"}
    assert lat[("mco_62ft", "tangent")] == pytest.approx(0.75 * 25.4)
    assert lat[("mco_62ft", "curve")] == pytest.approx(0.625 * 25.4)
    assert lat[("mco_31ft", "curve")] == pytest.approx(0.5 * 25.4)
    # no 31 ft curve limit published for classes 1-2
    assert not tol.PRESETS["us-49cfr213-class1"].levels_for("lateral", "mco_31ft")
    assert all(not t.illustrative for t in tol.PRESETS.values())
    assert all(t.illustrative for t in tol.ILLUSTRATIVE.values())
    assert not set(tol.PRESETS) & set(tol.ILLUSTRATIVE)


def test_en_preset_speed_bands_only_confirmed():
    en = tol.PRESETS["en13848-6-longitudinal-level-sd"]
    bands = {lv.speed_band_kmh for lv in en.levels}
    assert bands == {(80.0, 120.0), (120.0, 160.0)}
    lims = sorted(lv.limit_mm for lv in en.levels if lv.speed_band_kmh == (120.0, 160.0))
    assert lims == [0.65, 0.85, 1.4, 1.85]


def test_roundtrip_json_and_validation(tmp_path):
    for t in list(tol.PRESETS.values()) + list(tol.ILLUSTRATIVE.values()):
        t2 = tol.ToleranceTable.from_json(t.to_json())
        assert t2.to_dict() == t.to_dict()
    p = tmp_path / "line.json"
    p.write_text(json.dumps(tol.ILLUSTRATIVE["demo-illustrative-10m-versine"].to_dict()))
    assert tol.get_table(str(p)).illustrative
    with pytest.raises(tol.ToleranceError):
        tol.ToleranceTable.from_dict({"name": "x", "levels": [{"name": "a", "limit_mm": -1,
                                                               "kind": "versine_10m", "channel": "vertical"}]})
    with pytest.raises(tol.ToleranceError):
        tol.ToleranceTable.from_dict({"name": "x", "levels": [{"name": "a", "kind": "k", "channel": "up"}]})
    with pytest.raises(tol.ToleranceError):
        tol.get_table("no-such-table")


def _demo_signal():
    d = np.arange(0, 200, 0.25)
    v = np.zeros_like(d)
    v[(d >= 20) & (d < 30)] = 8.0  # over target only
    v[(d >= 50) & (d < 60)] = -11.0  # over maintenance
    v[(d >= 54) & (d < 56)] = -16.0  # urgent in the middle
    v[(d >= 100) & (d < 104)] = 7.0
    v[102 * 4] = np.nan  # NaN breaks the stretch
    return d, v


def test_find_exceedances_highest_mode():
    d, v = _demo_signal()
    t = tol.ILLUSTRATIVE["demo-illustrative-10m-versine"]
    ex = tol.find_exceedances(d, v, t, "vertical", "versine_10m")
    assert [e.level for e in ex] == ["target", "urgent", "target", "target"]
    e = ex[1]
    assert (e.start_m, e.end_m) == (50.0, 59.75)
    assert e.peak_mm == -16.0 and 54.0 <= e.peak_m < 56.0
    assert e.threshold_mm == 15.0 and e.length_m == pytest.approx(9.75)
    assert ex[2].end_m == 101.75 and ex[3].start_m == 102.25
    assert tol.find_exceedances(d, v, t, "vertical", "mco_62ft") == []


def test_find_exceedances_each_mode_nested():
    d, v = _demo_signal()
    t = tol.ILLUSTRATIVE["demo-illustrative-10m-versine"]
    ex = tol.find_exceedances(d, v, t, "lateral", "versine_10m", mode="each")
    around_55 = [e for e in ex if 50 <= e.start_m < 60]
    assert sorted(e.level for e in around_55) == ["maintenance", "target", "urgent"]
    urgent = [e for e in around_55 if e.level == "urgent"][0]
    assert (urgent.start_m, urgent.end_m) == (54.0, 55.75)


def test_speed_banded_and_curve_rows():
    en = tol.PRESETS["en13848-6-longitudinal-level-sd"]
    segs = [{"start_m": 0.0, "end_m": 200.0, "sd": 1.0}, {"start_m": 200.0, "end_m": 400.0, "sd": 1.0},
            {"start_m": 400.0, "end_m": 600.0, "sd": 3.0}]
    ex = tol.find_sd_exceedances(segs, en, "vertical", speed_kmh=[100.0, 150.0, 60.0])
    # 1.0 mm at 100 km/h: over A (0.75) -> "B"; at 150 km/h: over 0.85 -> "C"; 60 km/h: no limits
    assert [(e.start_m, e.level) for e in ex] == [(0.0, "B"), (200.0, "C")]
    assert tol.find_sd_exceedances(segs, en, "vertical") == []  # no speed: banded rows skipped
    c5 = tol.PRESETS["us-49cfr213-class5"]
    d = np.arange(0, 100, 0.25)
    v = np.full(d.size, 17.0)  # 17 mm: over the 0.625 in (15.9 mm) curve limit, under 0.75 in tangent
    assert tol.find_exceedances(d, v, c5, "lateral", "mco_62ft") == []
    ex = tol.find_exceedances(d, v, c5, "lateral", "mco_62ft", in_curve=d > 50)
    assert len(ex) == 1 and ex[0].start_m == 50.25


def test_segment_sd_feeds_sd_exceedances():
    d = np.arange(0, 400, 0.25)
    rng = np.random.default_rng(0)
    v = np.where(d < 200, 0.5, 2.0) * rng.normal(size=d.size)
    ex = tol.find_sd_exceedances(segment_sd(d, v), tol.PRESETS["en13848-6-longitudinal-level-sd"],
                                 speed_kmh=100.0)
    assert [e.level for e in ex] == ["D"]  # SD ~2.0: over C bound 1.8, under D bound 2.5


def test_hunting_wavelength_dissertation_value():
    assert hunting_wavelength_m() == pytest.approx(43.1, abs=0.1)  # dissertation: 43 m
    assert hunting_frequency_hz(25.0) == pytest.approx(25.0 / 43.1, abs=0.002)  # v / L_h at 90 km/h
    # larger conicity -> shorter wavelength
    assert hunting_wavelength_m(conicity=0.1) < hunting_wavelength_m(conicity=0.05)
