"""Multi-run fusion (issue 9), on synthetic arrays: variance, registration, robustness, incremental
updates, maintenance splits, change detection, trend and forecast.

Bounds are measured values plus a margin (measured figures in the comments); docs/fusion.md has
the method.  The simulated end-to-end check is tests/test_fusion_cli.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from trackscope.fusion.changes import confirm_changes, detect_changes, find_step_change, km_m, step_change
from trackscope.fusion.condition import FUSED_COLUMNS, fused_arrays, fused_table, repeatability, section_series
from trackscope.fusion.core import (
    FusionOptions,
    FusionState,
    LineGrid,
    RunEstimate,
    add_run,
    check_run,
    fuse_runs,
    plain_mean,
)
from trackscope.fusion.error_model import distance_to_end_m, run_sd
from trackscope.fusion.registration import Warp, apply_warp, register
from trackscope.fusion.trend import fit_trend, forecast_crossing
from trackscope.track.filters import bandpass_distance
from trackscope.track.generator import generate_profile

G = 0.25


def _unit_noise(rng, n):
    pad = 800
    x = bandpass_distance(rng.normal(0.0, 1.0, n + 2 * pad), G)[pad:pad + n]
    return x / np.std(x)


@pytest.fixture(scope="module")
def track():
    """A 6 km band-limited true track (vertical, lateral), mm, on the 0.25 m grid."""
    n = int(6000 / G) + 1
    out = np.empty((2, n))
    for i, kind in enumerate(("vertical", "lateral")):
        _, p = generate_profile(6200.0, grid_m=G, fra_class=5, kind=kind, seed=11 + i)
        out[i] = bandpass_distance(p[:n] * 1e3, G)
    return out


def _run(track, k, *, sd_rel=0.08, shift=None, seed=0, lo=0, hi=None, scale=1.0, time_days=0.0, truth=None,
         sd_scale=1.0):
    """A run: the track seen through a placement warp (``shift``: Warp of the run as placed), with
    band-limited errors of known σ (``sd_rel`` of the track's RMS) times ``sd_scale``."""
    tr = track if truth is None else truth
    n = tr.shape[1]
    hi = n if hi is None else hi
    rng = np.random.default_rng([seed, k])
    seen = tr[:, lo:hi].copy()
    if shift is not None:
        seen = apply_warp(seen, lo * G, G, shift)
    sd = np.empty_like(seen)
    for c in range(2):
        s = sd_rel * np.sqrt(np.mean(tr[c] ** 2))
        sd[c] = s
        seen[c] = scale * seen[c] + sd_scale * s * _unit_noise(rng, hi - lo)
    ok = np.all(np.isfinite(seen), axis=0)
    seen[:, ~ok] = np.nan
    return RunEstimate(f"r{k:03d}", lo, seen, sd, np.full(hi - lo, 80.0), time_days=time_days)


def _grid(track):
    return LineGrid(0.0, track.shape[1], G)


# the synthetic errors are independent between runs: no common part
INDEP = {"vertical": 0.0, "lateral": 0.0}
NOREG = FusionOptions(register=False, common_fraction=INDEP, iterations=1)
REG = FusionOptions(common_fraction=INDEP)


# ----------------------------------------------------------------------------------------------
def test_variance_falls_as_one_over_n(track):
    """Known independent errors, no registration: empirical and reported variance ~ sigma^2 / N."""
    grid = _grid(track)
    s2 = (0.08 ** 2) * np.mean(track[0] ** 2)
    inner = slice(400, grid.n - 400)
    ratios, reported = [], []
    for n_runs in (1, 2, 4, 8, 16):
        runs = [_run(track, k, seed=n_runs) for k in range(n_runs)]
        st = fuse_runs(runs, grid, NOREG)
        mean, sd, cnt, _ = st.consensus("vertical")
        err = mean[inner] - track[0][inner]
        ratios.append(np.mean(err**2) * n_runs / s2)
        reported.append(np.median(sd[inner] ** 2) * n_runs / s2)
        assert np.all(cnt[inner] == n_runs)
    # measured: empirical 0.98-1.04 x sigma^2/N; reported 1.000-1.0001 (Birge ratio only inflates)
    assert all(0.85 < r < 1.15 for r in ratios), ratios
    assert all(0.97 < r < 1.15 for r in reported), reported


def test_unequal_sigmas_weight_inverse_variance(track):
    grid = _grid(track)
    runs = [_run(track, k, seed=3, sd_rel=rel) for k, rel in enumerate((0.04, 0.08, 0.16, 0.16))]
    st = fuse_runs(runs, grid, NOREG)
    mean, sd, _, _ = st.consensus("vertical")
    inner = slice(400, grid.n - 400)
    s = np.array([0.04, 0.08, 0.16, 0.16]) * np.sqrt(np.mean(track[0] ** 2))
    expect = 1.0 / np.sum(1.0 / s**2)
    err = mean[inner] - track[0][inner]
    assert 0.8 < np.mean(err**2) / expect < 1.2
    # equal weights would give sum(s^2)/16 = 2.3x the inverse-variance optimum
    assert np.mean(err**2) < 0.6 * np.sum(s**2) / 16


def test_common_error_does_not_average_out(track):
    """A shared error component is carried into the fused sigma (common_fraction)."""
    grid = _grid(track)
    rng = np.random.default_rng(5)
    common = np.vstack([_unit_noise(rng, grid.n), _unit_noise(rng, grid.n)])
    rho = 0.5
    runs = []
    for k in range(8):
        r = _run(track, k, seed=5, sd_rel=0.0 + 1e-9)
        s = 0.08 * np.sqrt(np.mean(track**2, axis=1))[:, None]
        noise = np.vstack([_unit_noise(np.random.default_rng([9, k, c]), grid.n) for c in range(2)])
        r.values_mm = track + s * (math.sqrt(1 - rho) * noise + math.sqrt(rho) * common)
        r.sd_mm = np.broadcast_to(s, r.values_mm.shape).copy()
        runs.append(r)
    opts = FusionOptions(register=False, common_fraction={"vertical": rho, "lateral": rho}, iterations=1)
    st = fuse_runs(runs, grid, opts)
    mean, sd, _, _ = st.consensus("vertical")
    inner = slice(400, grid.n - 400)
    err = mean[inner] - track[0][inner]
    emp = np.mean(err**2)
    rep = np.mean(sd[inner] ** 2)
    # expected (0.5 + 0.5/8) s^2 = 0.5625 s^2; measured: empirical 0.58 s^2, reported/empirical 0.974
    assert 0.85 < rep / emp < 1.2
    assert emp > 0.45 * s[0, 0] ** 2


def test_registration_recovers_shift_and_slow_stretch(track):
    """Known constant shifts and a slow, non-linear drift over 6 km: recovered to < 0.1 m."""
    n = track.shape[1]
    c = np.arange(n) * G
    cases = {
        "constant 1.3 m": np.full(n, 1.3),
        "stretch 0.5 m/km": 0.5e-3 * (c - 3000.0),
        "drift": 0.7 + 0.3e-3 * (c - 3000) + 0.4 * np.sin(2 * np.pi * c / 3000.0),
        "-2.5 m + stretch": -2.5 + 0.2e-3 * (c - 3000),
    }
    worst = {}
    for name, w_true in cases.items():
        # the run as placed: the feature at true chainage c lies at c + w(c)
        place = Warp(c + w_true, -w_true, np.full(n, np.nan))  # inverse mapping, sampled densely
        run = _run(track, 1, shift=place, seed=21, sd_rel=0.10)
        w = register(run.values_mm, track, 0.0, G)
        inner = (c > 300) & (c < 5700)
        worst[name] = float(np.max(np.abs(w.at(c[inner]) - w_true[inner])))
    # measured (bend_sigma 0.02 m, 10 % noise, 3 seeds): worst 0.059-0.064 m
    assert all(v < 0.1 for v in worst.values()), worst


def test_apply_warp_is_accurate_between_grid_points(track):
    """Half a grid step of shift: the cubic kernel keeps a 6 m wavelength (linear loses 0.9 %)."""
    x = np.sin(2 * np.pi * np.arange(4000) * G / 6.0)
    out = apply_warp(x, 0.0, G, Warp.constant(0.125))
    truth = np.sin(2 * np.pi * (np.arange(4000) * G + 0.125) / 6.0)
    assert np.nanmax(np.abs(out[10:-10] - truth[10:-10])) < 2e-3


def _good_runs(track, n=6, seed=30):
    n_pts = track.shape[1]
    c = np.arange(n_pts) * G
    out = []
    for k in range(n):
        rng = np.random.default_rng([seed, k])
        w = rng.normal(0, 0.6) + rng.normal(0, 0.2) * (c - 3000) / 3000
        out.append(_run(track, k, shift=Warp(c + w, -w, np.full(n_pts, np.nan)), seed=seed))
    return out


def test_bad_runs_are_flagged_with_the_reason(track):
    grid = _grid(track)
    good = _good_runs(track)
    reversed_run = _run(track, 90, seed=1)
    reversed_run.values_mm = reversed_run.values_mm[:, ::-1].copy()
    reversed_run.values_mm[1] *= -1.0  # a wrong direction also flips the lateral sign
    reversed_run.run_id = "reversed"
    lat_flip = _run(track, 91, seed=1)
    lat_flip.values_mm[1] *= -1.0
    lat_flip.run_id = "lateral-sign"
    loose = _run(track, 92, seed=1, sd_scale=5.0)  # errors 5x what its sigma says
    loose.run_id = "loose"
    gain = _run(track, 93, seed=1, scale=0.45)
    gain.run_id = "wrong-vehicle"
    st = fuse_runs(good + [reversed_run, lat_flip, loose, gain], grid, REG)
    rec = st.records
    assert rec["reversed"].excluded and "reversed in chainage" in " ".join(rec["reversed"].reasons)
    assert not rec["lateral-sign"].included["lateral"] and rec["lateral-sign"].included["vertical"]
    assert "anti-correlated" in " ".join(rec["lateral-sign"].reasons)
    assert rec["loose"].excluded and "stated uncertainty" in " ".join(rec["loose"].reasons)
    assert not rec["wrong-vehicle"].included["vertical"] and "gain" in " ".join(rec["wrong-vehicle"].reasons)
    for r in good:
        assert not rec[r.run_id].excluded and all(v < 1.6 for v in rec[r.run_id].inflation.values())
    # the fused result equals the fusion of the good runs alone (bad ones contribute nothing,
    # except the lateral-sign run's vertical channel)
    st_good = fuse_runs(good, grid, REG)
    inner = slice(600, grid.n - 600)
    a = st.consensus("lateral")[0][inner]
    b = st_good.consensus("lateral")[0][inner]
    assert np.sqrt(np.nanmean((a - b) ** 2)) < 0.02 * np.sqrt(np.nanmean(b**2))


def test_incremental_output_is_in_the_mean_placement_frame(track):
    """Runs added one by one register to the consensus, whose frame is the first runs' placement; the
    output is moved to the runs' mean placement (a batch fusion re-centres the warps instead)."""
    grid = _grid(track)
    n_pts = track.shape[1]
    c = np.arange(n_pts) * G
    offsets = [0.9, -0.2, 0.1, -0.3, 0.25, -0.15, 0.05, -0.35, 0.2, -0.1]  # mean 0.04 m
    runs = [_run(track, k, shift=Warp(c + o, np.full(n_pts, -o), np.full(n_pts, np.nan)), seed=35)
            for k, o in enumerate(offsets)]
    st = FusionState(grid, REG)
    for r in runs:
        add_run(st, r)
    raw = np.vstack([st.consensus(ch)[0] for ch in ("vertical", "lateral")])
    out = fused_arrays(st)
    moved = np.vstack([out["vertical_mm"], out["lateral_mm"]])
    lag_raw = register(raw, track, 0.0, G).offset_m
    lag_out = register(moved, track, 0.0, G).offset_m
    # the consensus sits at the first run's placement (0.9 m); the output at the mean (0.04 m); measured
    # 0.890 m, 0.041 m, batch 0.041 m
    assert abs(lag_raw - 0.9) < 0.05
    assert abs(lag_out - np.mean(offsets)) < 0.05
    batch = fuse_runs(runs, grid, REG)
    assert abs(register(np.vstack([batch.consensus(ch)[0] for ch in ("vertical", "lateral")]), track, 0.0, G).offset_m
               - np.mean(offsets)) < 0.05


def test_plain_mean_suffers_from_a_bad_run_the_fusion_does_not(track):
    grid = _grid(track)
    good = _good_runs(track, seed=31)
    loose = _run(track, 92, seed=2, sd_scale=5.0)
    inner = slice(800, grid.n - 800)

    def err(est):
        return float(np.sqrt(np.nanmean((est[0][inner] - track[0][inner]) ** 2)))

    pm_good, _ = plain_mean(good, grid)
    pm_bad, _ = plain_mean(good + [loose], grid)
    st_bad = fuse_runs(good + [loose], grid, REG)
    fused_bad = np.vstack([st_bad.consensus(ch)[0] for ch in ("vertical", "lateral")])
    assert err(pm_bad) > 1.5 * err(pm_good)
    assert err(fused_bad) < err(pm_good)


def test_incremental_equals_batch(track):
    grid = _grid(track)
    runs = _good_runs(track, n=5, seed=40)
    batch = fuse_runs(runs, grid, REG)
    # the same decisions, one run at a time (any order)
    inc = FusionState(grid, batch.options)
    for r in reversed(runs):
        add_run(inc, r, record=batch.records[r.run_id])
    for ch in ("vertical", "lateral"):
        for k in batch.acc[ch]:
            np.testing.assert_allclose(inc.acc[ch][k], batch.acc[ch][k], rtol=1e-9, atol=1e-12)
        a, b = inc.consensus(ch), batch.consensus(ch)
        np.testing.assert_allclose(a[0], b[0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(a[1], b[1], rtol=1e-10, atol=1e-12)
        np.testing.assert_array_equal(a[2], b[2])
    # a new run added to the batch state == batch state of all runs with the same decisions
    new = _good_runs(track, n=6, seed=40)[5]
    rec = add_run(inc, new)
    both = FusionState(grid, batch.options)
    for r in runs + [new]:
        both.add(r, inc.records[r.run_id])
    np.testing.assert_allclose(inc.consensus("vertical")[0], both.consensus("vertical")[0], rtol=1e-10, atol=1e-12)
    assert rec.checked and not rec.excluded
    # removing it again restores the batch state
    inc.remove(new)
    np.testing.assert_allclose(inc.consensus("vertical")[0], batch.consensus("vertical")[0], rtol=1e-9,
                               atol=1e-9)


def test_incremental_with_forgetting_equals_batch(track):
    grid = _grid(track)
    runs = [_run(track, k, seed=41, time_days=10.0 * k) for k in range(4)]
    opts = FusionOptions(register=False, forgetting_days=30.0, iterations=1)
    batch = fuse_runs(runs, grid, opts)
    inc = FusionState(grid, opts)
    for r in runs:  # in time order, the state's weights decay as time advances
        add_run(inc, r, record=batch.records[r.run_id])
    np.testing.assert_allclose(inc.consensus("vertical")[0], batch.consensus("vertical")[0], rtol=1e-9)
    np.testing.assert_allclose(inc.consensus("vertical")[1], batch.consensus("vertical")[1], rtol=1e-9)
    # the newest run weighs exp(10 d / 30 d) times the one 10 days older (same sigma)
    w = [batch.contribution(r, batch.records[r.run_id])["vertical"][2][5000]
         * batch.records[r.run_id].inflation["vertical"] for r in runs]  # the checks' inflation aside
    assert w[3] / w[2] == pytest.approx(math.exp(10.0 / 30.0), rel=1e-9)
    assert w[3] / w[0] == pytest.approx(math.exp(1.0), rel=1e-9)


def test_maintenance_event_splits_the_series(track):
    """Runs before a tamping describe another track in the section: they must not be fused there."""
    grid = _grid(track)
    renewed = track.copy()
    sec = slice(int(2000 / G), int(3500 / G))
    rng = np.random.default_rng(3)
    renewed[:, sec] = 0.4 * np.vstack([_unit_noise(rng, sec.stop - sec.start)] * 2) * np.std(track)
    before = [_run(track, k, seed=50, time_days=float(k)) for k in range(4)]
    after = [_run(track, k, seed=51, time_days=20.0 + k, truth=renewed) for k in range(4, 8)]
    event = {"start_m": 2000.0, "end_m": 3500.0, "time_days": 10.0}
    st = fuse_runs(before + after, grid, NOREG, events=[event])
    mean, _sd, cnt, _ = st.consensus("vertical")
    inside = slice(sec.start + 200, sec.stop - 200)
    outside = slice(400, int(1800 / G))
    assert np.all(cnt[inside] == 4) and np.all(cnt[outside] == 8)
    err_in = np.sqrt(np.mean((mean[inside] - renewed[0][inside]) ** 2))
    assert err_in < 0.06 * np.sqrt(np.mean(track[0] ** 2))
    # incremental: the same state from an event entered after the runs
    inc2 = FusionState(grid, NOREG)
    for r in before + after:
        inc2.add(r, st.records[r.run_id])
    assert np.all(inc2.consensus("vertical")[2][inside] == 8)
    inc2.reset_range(2000.0, 3500.0, 10.0, runs=before + after)
    np.testing.assert_allclose(inc2.consensus("vertical")[0], mean, rtol=1e-9, atol=1e-9)
    # without the event: an unrecorded step change, found between day 3 and day 24
    st_none = fuse_runs(before + after, grid, NOREG)
    step = find_step_change(st_none, before + after, 2000.0, 3500.0)
    assert step is not None and step.significant and step.index == 4
    assert step.before_days == 3.0 and step.after_days == 24.0
    # no step where nothing changed
    step_out = find_step_change(st_none, before + after, 4000.0, 5500.0)
    assert step_out is not None and not step_out.significant


def test_change_detection_flags_a_new_dip_only(track):
    grid = _grid(track)
    runs = _good_runs(track, n=6, seed=60)
    st = fuse_runs(runs, grid, REG)
    c = np.arange(grid.n) * G
    dip = np.where(np.abs(c - 3301.0) < 3.0, -2.0 * (1 + np.cos(np.pi * (c - 3301.0) / 3.0)), 0.0)  # 4 mm deep
    worse = track.copy()
    worse[0] = worse[0] + bandpass_distance(dip, G)
    first = _run(track, 70, seed=61, truth=worse)
    found = detect_changes(st, first, check_run(st, first))
    assert len(found) == 1, [f.to_dict() for f in found]
    f = found[0]
    assert f.channel == "vertical" and abs(f.peak_m - 3301.0) < 1.0 and f.location.startswith("3+30")
    assert -4.5 < f.size_mm < -2.0
    # one run alone: the measured heavy tail of single-run errors (bursts) limits its significance;
    # measured z -10.8, p 0.19 -> a candidate; the second run: z -11.1, confirmed p 7e-5
    assert 0.01 < f.p_value < 0.5 and not f.significant
    # a second run over the dip confirms it at the same place: significant
    second = _run(track, 71, seed=62, truth=worse)
    f2 = detect_changes(st, second, check_run(st, second))
    conf = confirm_changes(f2, found)
    assert len(conf) == 1 and conf[0].confirmed_by == [first.run_id]
    assert conf[0].significant and conf[0].p_value < 1e-3
    # clean runs against the others: nothing significant (candidates rare: measured none)
    flags = [x for r in runs for x in detect_changes(st, r, st.records[r.run_id])]
    assert not [x for x in flags if x.significant]
    assert len(flags) <= 1


def test_step_change_of_a_scalar_series():
    rng = np.random.default_rng(1)
    t = np.arange(30.0)
    y = np.where(t < 18, 1.6, 1.0) + rng.normal(0, 0.05, t.size)
    s = step_change(t, y)
    assert s.significant and s.index == 18 and s.size == pytest.approx(-0.6, abs=0.06)
    flat = step_change(t, 1.2 + rng.normal(0, 0.05, t.size))
    assert not flat.significant


def test_trend_and_forecast_recover_a_linear_degradation():
    rng = np.random.default_rng(7)
    t = np.sort(rng.uniform(0, 365, 40))
    slope = 0.0015  # mm/day
    y = 1.2 + slope * t + rng.normal(0, 0.03, t.size)
    tr = fit_trend(t, y, np.full(t.size, 0.03))
    s = math.sqrt(tr.cov[1, 1])
    assert abs(tr.slope_per_day - slope) < 3 * s and s < 0.2 * slope
    fc = forecast_crossing(tr, 2.0)
    true_cross = (2.0 - 1.2) / slope  # 533 days
    assert fc["slope_significant"] and abs(fc["crossing_days"] - true_cross) < 30
    assert fc["lower_days"] < true_cross < fc["upper_days"]
    # no trend: no bounded forecast
    flat = fit_trend(t, 1.2 + rng.normal(0, 0.03, t.size))
    assert forecast_crossing(flat, 2.0)["upper_days"] is None


def test_fused_table_columns_and_empty_cells(track):
    grid = _grid(track)
    runs = [_run(track, k, seed=70, lo=4000, hi=20000) for k in range(3)]
    st = fuse_runs(runs, grid, REG)
    df = fused_table(st)
    assert tuple(df.columns) == FUSED_COLUMNS
    assert len(df) == grid.n
    none = df[df["distance_m"] < 900]
    assert none.drop(columns="distance_m").isna().all().all()
    mid = df[(df["distance_m"] > 1500) & (df["distance_m"] < 4500)]
    assert (mid["n_runs"] == 3).all() and mid["vertical_sd_mm"].notna().all()
    assert mid["speed_kmh"].between(79.9, 80.1).all()


def test_state_persists_through_arrays(track):
    grid = _grid(track)
    runs = _good_runs(track, n=3, seed=80)
    st = fuse_runs(runs, grid, REG)
    back = FusionState.from_arrays(st.to_arrays(), st.options, st.records)
    np.testing.assert_array_equal(back.consensus("lateral")[0], st.consensus("lateral")[0])
    new = _good_runs(track, n=4, seed=80)[3]
    r1 = add_run(st, new)
    r2 = add_run(back, new)
    np.testing.assert_allclose(back.consensus("vertical")[0], st.consensus("vertical")[0], rtol=1e-12)
    assert r1.warp.offset_m == pytest.approx(r2.warp.offset_m)


def test_repeatability_and_series(track):
    grid = _grid(track)
    runs = [_run(track, k, seed=90, time_days=float(k // 2)) for k in range(6)]
    st = fuse_runs(runs, grid, NOREG)
    rep = repeatability(st, runs, 1000.0, 5000.0)
    s = 0.08 * np.sqrt(np.mean(track[0] ** 2))
    # each run against the mean of the 5 others: sqrt(1 + 1/5) s
    assert rep["vertical"]["pooled_rms_diff_mm"] == pytest.approx(math.sqrt(1.2) * s, rel=0.12)
    assert rep["vertical"]["within_eighth_inch"] > 0.99
    series = section_series(st, runs, 1000.0, 5000.0, bin_days=1.0)
    assert [r["n_runs"] for r in series] == [2, 2, 2]
    true_sd = np.mean([np.std(track[0][int(a / G):int((a + 200) / G)], ddof=1) for a in range(1000, 5000, 200)])
    for row in series:
        assert row["vertical_sd_mm"] == pytest.approx(true_sd, rel=0.05)


def test_error_model_features():
    fin = np.array([False, True, True, True, True, False, True, True])
    np.testing.assert_array_equal(distance_to_end_m(fin, 1.0), [0, 1, 2, 2, 1, 0, 1, 1])
    x = np.concatenate([np.full(50, np.nan), np.sin(np.arange(4000) * 0.3), np.full(50, np.nan)])
    sd_slow = run_sd(x, np.full(x.size, 50.0), G, "vertical")
    sd_fast = run_sd(x, np.full(x.size, 110.0), G, "vertical")
    assert np.isnan(sd_slow[:50]).all()
    mid = slice(2000, 2100)
    assert np.all(sd_fast[mid] > 1.5 * sd_slow[mid])  # error grows with speed
    assert sd_slow[55] > 5 * sd_slow[2000]  # and near a stretch end


def test_km_m():
    assert km_m(3301.25) == "3+301.25"
    assert km_m(12.5) == "0+012.50"
    assert km_m(20000.0) == "20+000.00"
