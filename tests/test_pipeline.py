"""End to end: simulate a run log, analyse it with the one pipeline function, score against the truth.

Setting: 1500 m constant-speed run (FRA class 4, 90 km/h, 5 % noise, tilted car-body phone above
the front bogie, seed 11), scored over the run less 50 m at each end against the simulator's truth
under the sensor, band-limited with the spec's 6-60 m filter, uncorrected.  The accuracy bounds
are regression bounds (docs/verification.md): the value this run reached, with the margins of
``tests/accuracy.py`` (RMSD + 2 points, CC - 0.003, gain - 0.02).  The targets of issue 2 (RMSD <=
20 %, CC >= 0.97 for vertical from car-body sensors) are far looser; the bounds are what tells a
regression.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from accuracy import check_accuracy, record
from trackscope.ingest.metadata import read_sidecar
from trackscope.pipeline import analyze_run
from trackscope.results import PROFILE_COLUMNS, format_fixed3_rows, profile_to_csv
from trackscope.simulate.run import simulate_run

#: Measured 2026-12-17 on seed 11 (RMSD %, CC, gain).  Seeds 12 and 13 of the same setting:
#: see docs/verification.md.
MEASURED = {"vertical": (6.03, 0.9986, 0.9674), "lateral": (7.17, 0.9981, 0.9595)}


def _join_truth(result, truth_path):
    truth = pd.read_csv(truth_path, comment="#")
    est = result.profile.assign(k=np.round(result.profile["distance_m"] / 0.25).astype(int))
    tru = truth.assign(k=np.round(truth["distance_m"] / 0.25).astype(int))
    joined = est.merge(tru, on="k", suffixes=("", "_true"))
    span = joined["distance_m"]
    return joined[(span >= 50.0) & (span <= span.max() - 50.0)]


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    out = tmp_path_factory.mktemp("pipe") / "run.csv.gz"
    simulate_run(out, length_m=1500.0, speed_kmh=90.0, fra_class=4, noise_pct=5.0, seed=11, tilt_deg=(2.0, -1.5))
    return out


@pytest.fixture(scope="module")
def analysed(simulated):
    return analyze_run(simulated, read_sidecar(simulated))


def test_profile_matches_truth(simulated, analysed):
    result = analysed
    assert list(result.profile.columns) == list(PROFILE_COLUMNS)
    grid = np.diff(result.profile["distance_m"].to_numpy())
    assert np.allclose(grid, 0.25)
    joined = _join_truth(result, str(simulated).replace(".csv.gz", ".truth.csv"))
    assert len(joined) > 5500  # 1400 m scored at 0.25 m
    for ch in ("vertical", "lateral"):
        rmsd, c, g = MEASURED[ch]
        check_accuracy(f"pipeline seed 11 {ch}", joined[f"{ch}_bandpassed_mm"].to_numpy(), joined[f"{ch}_mm"].to_numpy(),
                       rmsd_max_pct=rmsd + 2.0, cc_min=c - 0.003, gain_min=g - 0.02, min_pairs=5500)
    assert set(result.timings_s) >= {"parse", "orient", "distance", "filter", "sections"}
    assert all(v >= 0.0 for v in result.timings_s.values())


def _printf_rows(values):
    return "".join(",".join("%.3f" % v if v == v else "" for v in row) + "\n" for row in values.tolist())


def test_fixed3_formatting_is_printf_exactly():
    # The array formatter must write what "%.3f" writes, character for character: half-way cases
    # (whose rounding follows the exact binary value), small negatives ("-0.000"), -0.0, carries
    # (999.9996 -> 1000.000), wide and huge values, infinities and NaN.
    rng = np.random.default_rng(5)
    tricky = np.array([[0.0005, -0.0005, 1.0005, 2.5e-4, -0.0, 0.0, 999.9995, -999.9996, 1e11 + 0.0005,
                        123456.789, 2.675, -1.0015, 0.0015, 4.9999999]])
    cases = [tricky, rng.normal(0.0, 10.0, (20000, 6)), rng.normal(0.0, 1e-3, (5000, 3)),
             np.round(rng.normal(0.0, 100.0, (20000, 4)), 3) + 0.0005 * rng.choice([-1.0, 1.0], (20000, 4)),
             rng.uniform(-1e6, 1e6, (5000, 5)), np.arange(0.0, 5000.0, 0.25).reshape(-1, 4),
             np.array([[np.inf, 1.0], [-np.inf, np.nan]]), np.array([[1e13, -2.5]])]
    for k, values in enumerate(cases):
        values = values.copy()
        if values.size > 100:
            values[rng.random(values.shape) < 0.1] = np.nan
        assert format_fixed3_rows(values) == _printf_rows(values), k
    assert format_fixed3_rows(np.empty((0, 3))) == ""


def test_profile_csv_empty_cells_not_zero(analysed):
    profile = analysed.profile
    text = profile_to_csv(profile)
    lines = text.splitlines()
    assert lines[0] == ",".join(PROFILE_COLUMNS)
    assert len(lines) == len(profile) + 1
    # The ends of the run cannot be band-limited: they are empty, never zero, and every NaN of the
    # frame is an empty cell of the text (and nothing else is).
    first = lines[1].split(",")
    for col in ("vertical_mm", "lateral_mm", "vertical_versine_mm", "lateral_versine_mm"):
        i = PROFILE_COLUMNS.index(col)
        assert np.isnan(profile[col].iloc[0]) and first[i] == "", col
        cells = [row.split(",")[i] for row in lines[1:]]
        assert [c == "" for c in cells] == list(profile[col].isna()), col
        assert "nan" not in {c.lower() for c in cells}
    assert profile["vertical_mm"].notna().sum() > 5000


def test_sign_flip_of_track_flips_estimate(tmp_path):
    """A physically mirrored track (all irregularities negated) must give the negated estimate."""
    from trackscope.track.generator import generate_profile

    x, v = generate_profile(1400.0, 0.25, fra_class=4, kind="vertical", seed=5)
    _, l = generate_profile(1400.0, 0.25, fra_class=4, kind="lateral", seed=6)
    outs = []
    for sign in (1.0, -1.0):
        path = tmp_path / f"s{int(sign)}.csv"
        simulate_run(path, length_m=1000.0, speed_kmh=70.0, noise_pct=0.0, seed=2,
                     vertical_profile=(x, sign * v), lateral_profile=(x, sign * l))
        outs.append(analyze_run(path, read_sidecar(path)).profile)
    a, b = outs
    assert np.array_equal(a["distance_m"], b["distance_m"])
    for ch in ("vertical_mm", "lateral_mm"):
        ok = np.isfinite(a[ch]) & np.isfinite(b[ch])
        assert ok.sum() > 3500
        assert np.array_equal(np.isfinite(a[ch]), np.isfinite(b[ch]))
        # no noise, same GNSS draws: the analysis is linear in the motion, so the mirrored track
        # gives the negated estimate up to the nonlinear steps (tilt from gravity, curve checks)
        rel = float(np.sqrt(np.mean((a[ch][ok] + b[ch][ok]) ** 2) / np.mean(a[ch][ok] ** 2)))
        record(f"sign flip {ch}", {"relative_difference": rel}, {"max": 0.008})
        assert rel < 0.008, (ch, rel)  # measured 0.0040 (vertical), 0.0042 (lateral)


def test_too_slow_run_warns_and_leaves_cells_empty(tmp_path):
    """Creeping at 8 km/h (below the estimator's minimum speed) gives an empty profile and says why."""
    path = tmp_path / "slow.csv"
    simulate_run(path, length_m=150.0, speed_kmh=8.0, noise_pct=5.0, seed=4)
    result = analyze_run(path, read_sidecar(path))
    assert not np.isfinite(result.profile["vertical_mm"].to_numpy()).any()
    assert any("nothing analysed" in w for w in result.warnings)


def test_trim_edges_blanks_both_ends_of_every_stretch():
    from trackscope.pipeline import trim_edges

    values = np.r_[np.ones(100), np.nan, np.ones(10), np.nan, np.ones(50)]
    out = trim_edges(values, 0.25, 2.0)  # 8 samples each end
    assert np.isnan(out[:8]).all() and np.isfinite(out[8:92]).all() and np.isnan(out[92:100]).all()
    assert np.isnan(out[101:111]).all()  # a stretch shorter than two edges disappears
    assert np.isnan(out[112:120]).all() and np.isfinite(out[120:154]).all() and np.isnan(out[154:]).all()
    assert np.isfinite(values).sum() == 160  # the input is not modified


def test_run_that_cannot_be_placed_falls_back_to_travelled_distance(simulated, analysed):
    """A line without station positions or alignment cannot be map-matched: the run is analysed on
    travelled distance, without sections, and the warnings say so (no crash, no invented chainage)."""
    from trackscope.track.line import load_line

    line = load_line({"code": "X", "name": "no positions",
                      "stations": [{"code": "A", "name": "A", "chainage_m": 0.0},
                                   {"code": "B", "name": "B", "chainage_m": 1500.0}]})
    result = analyze_run(simulated, read_sidecar(simulated), line=line)
    assert not result.referenced and result.sections == []
    assert any("could not be placed" in w for w in result.warnings)
    # the same analysis as without the line, on travelled distance
    pd.testing.assert_frame_equal(result.profile, analysed.profile)

