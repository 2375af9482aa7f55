"""The bad-input corpus: every file gives its clear error or warning; tolerable defects still analyse."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bad_logs.make_corpus import CASES, G0, build_corpus, log_bytes, synthetic_frame, true_distance_m
from trackscope.ingest.prepare import prepare_run
from trackscope.ingest.reader import LogError, read_log
from trackscope.ingest.validation import load_and_validate, validate_log

COMMITTED = Path(__file__).parent / "bad_logs" / "files"


def _verdict(source) -> tuple[str, str]:
    try:
        rep = validate_log(read_log(source))
    except LogError as exc:
        return "error", str(exc)
    if rep.errors:
        return "error", rep.errors[0]
    return ("warning" if rep.warnings else "ok"), " | ".join(rep.warnings)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return {p.name: (p, kind, frag) for p, kind, frag in build_corpus(tmp_path_factory.mktemp("bad"))}


@pytest.mark.parametrize("name", [c[0] for c in CASES])
def test_corpus_file_gives_its_message(corpus, name):
    path, kind, fragment = corpus[name]
    got_kind, message = _verdict(path)
    assert got_kind == kind, message
    assert fragment in message
    if kind == "error":
        assert "\n" not in message and len(message) < 300
        with pytest.raises(LogError):
            load_and_validate(path)


def test_committed_files_are_tiny_and_rejected():
    files = sorted(COMMITTED.iterdir())
    assert files and sum(p.stat().st_size for p in files) < 200 * 1024
    expected = {
        "header_only.csv": "no data rows after the header (line 2)",
        "semicolons.csv": "separated by semicolons",
        "truncated.csv.gz": "the gzip data is truncated",
        "mps2.csv": "values look like m/s², not g",
    }
    for p in files:
        kind, message = _verdict(p)
        assert kind == "error" and expected[p.name] in message, (p.name, message)


def test_error_messages_for_metadata():
    data = log_bytes(synthetic_frame(duration_s=20.0))
    raw = read_log(data)
    cases = [
        ({"sensor": {"axes": {"lateral": "+x", "longitudinal": "+x", "vertical": "+z"}}},
         "device axis x is used twice"),
        ({"sensor": {"axes": {"lateral": "-x", "longitudinal": "+y", "vertical": "+z"}}},
         "mirror image, not a proper rotation"),
        ({"sensor": {"axes": {"lateral": "+x", "longitudinal": "+y"}}}, "direction vertical missing"),
        ({"sensor": {"axes": {"lateral": "+x", "longitudinal": "+y", "vertical": "up"}}},
         "is not one of +x, -x"),
        ({"sensor": {"axes": {"lateral": "+x", "longitudinal": "-z", "vertical": "+y"}}},
         "° away from the vertical axis +y given by sensor.axes"),
        ({"sensor": {"acc_convention": "android"}}, "sensor.acc_convention 'android' contradicts the data"),
        ({"sensor": {"acc_convention": "windows"}}, "is not ios or android"),
        ({"sensor": {"on": "roof"}}, "sensor.on: 'roof' is not car_body or front_bogie"),
        ("not a dict", "metadata must be a JSON object"),
    ]
    for meta, fragment in cases:
        rep = validate_log(raw, meta)
        assert rep.errors and fragment in rep.errors[0], (meta, rep.errors)
    ok = validate_log(raw, {"sensor": {"acc_convention": "ios", "axes": {"lateral": "+x",
                                        "longitudinal": "+y", "vertical": "+z"}}})
    assert ok.ok and ok.facts["acc_convention"] == "ios" and not ok.facts["acc_convention_inferred"]


def test_no_data_after_partial_parse_is_passed_on(corpus):
    # Any rejected file raises from prepare_run too: nothing half-parsed goes on.
    for name, (path, kind, _) in corpus.items():
        if kind == "error":
            with pytest.raises(LogError):
                prepare_run(path)


# ---------------------------------------------------------------- tolerable defects still analyse


def _distance_error(frame, prepared) -> float:
    truth = true_distance_m(frame)
    t_truth = frame["time_s"].to_numpy() - frame["time_s"].iloc[0]
    worst = 0.0
    for p in prepared.pieces:
        worst = max(worst, float(np.max(np.abs(p.distance_m - np.interp(p.t_s, t_truth, truth)))))
    return worst


def _check_analysable(frame, data, *, metadata=None, expect_warning=None, max_err_m=3.0):
    prepared = prepare_run(data, metadata)
    if expect_warning:
        assert any(expect_warning in w for w in prepared.warnings), prepared.warnings
    err = _distance_error(frame, prepared)
    assert err < max_err_m, err
    o = prepared.orientation
    assert abs(o.tilt_roll_deg - 2.0) < 0.3 and abs(o.tilt_pitch_deg + 3.0) < 0.3
    for p in prepared.pieces:
        assert np.all(np.isfinite(p.acc_mps2)) and np.all(np.isfinite(p.speed_mps))
        assert np.all(np.diff(p.t_s) > 0) and np.allclose(np.diff(p.t_s), 1 / p.fs_hz)
    return prepared


@pytest.fixture(scope="module")
def frame():
    return synthetic_frame(duration_s=90.0)


def test_clean_log_analyses(frame):
    prepared = _check_analysable(frame, log_bytes(frame), max_err_m=1.5)
    assert not prepared.warnings
    assert len(prepared.pieces) == 1


def test_gzip_crlf_bom_comments_reordered(frame):
    cols = list(reversed(frame.columns))
    data = log_bytes(frame, columns=cols, newline="\r\n", bom=True, gz=True, comments={"device": "p7"})
    _check_analysable(frame, data, max_err_m=1.5)


def test_jitter_is_resampled(frame):
    jittered = synthetic_frame(duration_s=90.0, jitter_s=0.003)
    prepared = _check_analysable(jittered, log_bytes(jittered), max_err_m=1.5)
    assert prepared.pieces[0].fs_hz == 100.0


def test_one_duplicated_timestamp(frame):
    f = frame.copy()
    f.loc[4000, "time_s"] = f.loc[3999, "time_s"]
    _check_analysable(frame, log_bytes(f), expect_warning="time_s repeats on 1 line(s)")


def test_gap_splits_into_pieces_with_continuous_distance(frame):
    f = frame.copy()
    f = f.drop(index=range(4000, 4200)).reset_index(drop=True)  # 2 s without samples
    prepared = prepare_run(log_bytes(f))
    assert len(prepared.pieces) == 2
    assert any("time gap of 2.0 s" in w for w in prepared.warnings)
    a, b = prepared.pieces
    assert b.t_s[0] - a.t_s[-1] == pytest.approx(2.01, abs=0.011)  # no invented samples
    truth = true_distance_m(frame)
    t_truth = frame["time_s"].to_numpy() - frame["time_s"].iloc[0]
    for p in prepared.pieces:
        assert np.max(np.abs(p.distance_m - np.interp(p.t_s, t_truth, truth))) < 2.5
    assert b.distance_sigma_m[0] > a.distance_sigma_m[-1]  # the bridge costs certainty


def test_short_gnss_outage(frame):
    f = frame.copy()
    rel = f["time_s"] - f["time_s"].iloc[0]
    f.loc[f["speed_mps"].notna() & rel.between(30, 70), ["lat_deg", "lon_deg", "speed_mps"]] = np.nan
    prepared = _check_analysable(frame, log_bytes(f), expect_warning="GNSS outage of 42.0 s",
                                 max_err_m=6.0)
    sig = prepared.pieces[0].distance_sigma_m
    t = prepared.pieces[0].t_s
    assert sig[np.searchsorted(t, 50)] > 2 * sig[np.searchsorted(t, 25)]  # uncertainty grows inside


def test_clipped_sensor_warns_but_analyses(frame):
    f = frame.copy()
    f.loc[f["acc_z_g"] < -1.05, "acc_z_g"] = -1.05
    _check_analysable(frame, log_bytes(f), expect_warning="acc_z_g looks clipped")


def test_android_standing_phone_with_axes():
    # Phone standing in a holder: top edge up (+y vertical), screen facing back (-z forward).
    flat = synthetic_frame(duration_s=60.0, convention="android", roll_deg=0.0, pitch_deg=0.0)
    f = flat.copy()
    # vehicle (lat, lon, vert) = (x, -z, y) of the device -> device x = lat, y = vert, z = -lon.
    f["acc_x_g"], f["acc_y_g"], f["acc_z_g"] = flat["acc_x_g"], flat["acc_z_g"], -flat["acc_y_g"]
    meta = {"sensor": {"axes": {"lateral": "+x", "longitudinal": "-z", "vertical": "+y"}}}
    prepared = prepare_run(log_bytes(f), meta)
    assert prepared.orientation.convention == "android" and prepared.orientation.tilt_deg < 0.3
    assert _distance_error(flat, prepared) < 1.5
    # Without the axes, gravity is along device y: a clear error.
    with pytest.raises(LogError, match="gravity is 90° away from the vertical axis"):
        prepare_run(log_bytes(f))


def test_200hz_log_resampled_to_100hz():
    f = synthetic_frame(duration_s=40.0, fs_hz=200.0)
    prepared = _check_analysable(f, log_bytes(f), max_err_m=1.5)
    p = prepared.pieces[0]
    assert p.fs_hz == 100.0 and abs(p.t_s.size - 40 * 100) <= 1
    assert prepared.summary["fs_in_hz"] == pytest.approx(200.0)


def test_speed_from_positions_when_speed_is_broken():
    f = synthetic_frame(duration_s=90.0)
    f["speed_mps"] = np.where(f["speed_mps"].notna(), 0.0, np.nan)
    prepared = prepare_run(log_bytes(f))
    assert prepared.summary["speed_source"] == "positions"
    assert _distance_error(f, prepared) < 15.0


def test_gravity_in_mps2_not_mistaken_for_g_when_in_g():
    # A genuine log in g with strong vibration is not flagged as m/s^2.
    f = synthetic_frame(duration_s=30.0)
    f["acc_z_g"] = f["acc_z_g"] + 0.3 * np.sin(np.arange(len(f)) * 0.7)
    rep = validate_log(read_log(log_bytes(f)))
    assert rep.ok, rep.errors
    assert abs(rep.facts["gravity_g"] - 1.0) < 0.1
    assert G0 > 9.8


def test_gnss_copied_on_every_row_uses_only_the_real_fixes(frame):
    f = frame.copy()
    cols = ["lat_deg", "lon_deg", "speed_mps"]
    f[cols] = f[cols].ffill()
    prepared = _check_analysable(frame, log_bytes(f), expect_warning="GNSS values are repeated on",
                                 max_err_m=1.5)
    n_real = int(frame["speed_mps"].notna().sum())
    # (a real fix repeating the values of the one before, at a standstill, looks like a copy)
    assert 0.95 * n_real <= prepared.report.facts["n_speed_fix"] <= n_real
    clean = prepare_run(log_bytes(frame))
    # Same information, same uncertainty: the copies are not counted as independent fixes.
    assert prepared.summary["distance_sigma_end_m"] == pytest.approx(clean.summary["distance_sigma_end_m"], rel=0.02)


@pytest.mark.parametrize("yaw_deg", [90.0, 180.0, -20.0])
def test_device_turned_on_the_floor_is_corrected(yaw_deg):
    straight = prepare_run(log_bytes(synthetic_frame(duration_s=120.0, seed=4)))
    f = synthetic_frame(duration_s=120.0, seed=4, yaw_deg=yaw_deg)
    prepared = prepare_run(log_bytes(f))
    o = prepared.orientation
    assert o.yaw["applied"]
    assert abs((o.yaw_offset_deg - yaw_deg + 180.0) % 360.0 - 180.0) < 2.0
    assert any("forward axis is" in w for w in prepared.warnings)
    a, b = straight.pieces[0], prepared.pieces[0]
    for j in range(3):  # lateral, longitudinal, vertical all back where they belong
        # (not 1: the sensor noise was drawn in device axes, so it lands differently)
        assert np.corrcoef(a.acc_mps2[:, j], b.acc_mps2[:, j])[0, 1] > 0.97
    assert _distance_error(f, prepared) < _distance_error(f, straight) + 0.2


def test_no_yaw_correction_without_a_heading_offset():
    for seed in (1, 2, 3):
        prepared = prepare_run(log_bytes(synthetic_frame(duration_s=120.0, seed=seed)))
        assert prepared.orientation.yaw["trusted"] and not prepared.orientation.yaw["applied"]
        assert prepared.orientation.yaw_offset_deg == 0.0


def test_prepare_run_fuzz_only_log_errors():
    """Damaged-but-parsable logs either analyse or raise LogError, never anything else."""
    rng = np.random.default_rng(0)
    base = synthetic_frame(duration_s=30.0)
    for k in range(40):
        f = base.copy()
        for op in rng.integers(0, 7, 3):
            n = len(f)
            if op == 0:  # a gap of random length
                a = int(rng.integers(0, n - 1))
                f = f.drop(index=f.index[a: a + int(rng.integers(1, 2000))])
            elif op == 1:  # lose most GNSS
                idx = f.sample(frac=rng.uniform(0.5, 1.0), random_state=k).index
                f.loc[idx, ["lat_deg", "lon_deg", "speed_mps"]] = np.nan
            elif op == 2:  # a column scaled or sign-flipped
                c = rng.choice(["acc_x_g", "acc_y_g", "acc_z_g", "gyro_x_rps", "speed_mps", "lat_deg"])
                f[c] = f[c] * rng.uniform(-3, 3)
            elif op == 3:  # cut short
                f = f.iloc[: int(rng.integers(2, n + 1))]
            elif op == 4:  # a stuck channel
                f[rng.choice(["acc_x_g", "acc_z_g", "gyro_z_rps"])] = rng.uniform(-2, 2)
            elif op == 5:  # many small gaps
                t = f["time_s"].to_numpy().copy()
                for i in rng.integers(0, len(t), 10):
                    t[i:] += rng.uniform(0.4, 3.0)
                f["time_s"] = t
            else:  # repeated rows
                f = f.loc[f.index.repeat(rng.integers(1, 3, len(f)))]
        try:
            prepared = prepare_run(log_bytes(f.reset_index(drop=True)))
        except LogError as exc:
            assert str(exc) and "\n" not in str(exc)
            continue
        for p in prepared.pieces:
            assert np.all(np.isfinite(p.speed_mps)) and np.all(np.diff(p.distance_m) >= 0)


def test_long_gap_placed_by_positions():
    f = synthetic_frame(duration_s=120.0, seed=3)
    g = f.drop(index=range(4000, 7000)).reset_index(drop=True)  # 30 s without samples mid-cruise
    prepared = prepare_run(log_bytes(g))
    (bridge,) = prepared.summary["position_bridges"]
    assert bridge["gap_s"] == pytest.approx(30.01, abs=0.02)
    a, b = prepared.pieces
    truth = true_distance_m(f)
    t_truth = f["time_s"].to_numpy() - f["time_s"].iloc[0]
    err_b = np.abs(b.distance_m - np.interp(b.t_s, t_truth, truth))
    assert np.all(err_b < 3 * b.distance_sigma_m)
    assert b.distance_sigma_m[0] >= bridge["sigma_m"]
    # Without positions the GNSS speeds carry the gap inside one fusion, with more doubt.
    g2 = g.copy()
    g2[["lat_deg", "lon_deg"]] = np.nan
    by_speed = prepare_run(log_bytes(g2))
    assert by_speed.summary["position_bridges"] == []
    b2 = by_speed.pieces[1]
    assert np.all(np.abs(b2.distance_m - np.interp(b2.t_s, t_truth, truth)) < 3 * b2.distance_sigma_m)


def test_noisy_gnss_speed_is_measured_and_used():
    f = synthetic_frame(duration_s=300.0, seed=5)
    clean = prepare_run(log_bytes(f))
    assert clean.summary["gnss_speed_sigma_used_mps"] == 0.2
    assert clean.summary["gnss_speed_scatter_mps"] < 0.2
    rng = np.random.default_rng(9)
    m = f["speed_mps"].notna()
    f.loc[m, "speed_mps"] = np.clip(f.loc[m, "speed_mps"] + rng.normal(0, 0.8, int(m.sum())), 0, None)
    noisy = prepare_run(log_bytes(f))
    assert any("the GNSS speed scatters by" in w for w in noisy.warnings)
    assert 0.6 < noisy.summary["gnss_speed_sigma_used_mps"] < 1.0
    p = noisy.pieces[0]
    err = np.abs(p.distance_m - true_distance_m(f)[: p.n])
    assert np.all(err < 3 * p.distance_sigma_m + 0.5)
    assert p.distance_sigma_m[-1] > 2 * clean.pieces[0].distance_sigma_m[-1]
