"""Forward simulator: exact responses, device conventions, run log + truth files, CLI."""

import gzip
import json

import numpy as np
import pandas as pd
import pytest

from trackscope.cli import main
from trackscope.estimation.models import build_model
from trackscope.estimation.params import load_vehicle
from trackscope.ingest.validation import load_and_validate
from trackscope.simulate.device import device_signals
from trackscope.track.earth import G0_MPS2
from trackscope.simulate.responses import add_noise, simulate_responses
from trackscope.simulate.run import simulate_run

PARAMS = load_vehicle("narrow-gauge-local")


@pytest.mark.parametrize("name", ["4dof-vertical", "6dof-vertical", "6dof-lateral", "4dof-lateral"])
@pytest.mark.parametrize("wavelength_m,speed_mps", [(25.0, 25.0), (8.0, 20.0)])
def test_steady_state_matches_frequency_response(name, wavelength_m, speed_mps):
    """After the transient, every DOF equals the analytic harmonic response of M, C, K, K_in, C_in."""
    model = build_model(PARAMS, name)
    x = np.arange(0, 1500, 0.25)
    k = 2 * np.pi / wavelength_m
    prof = 0.004 * np.sin(k * x)
    r = simulate_responses(model, x, prof, speed_mps, fs_hz=100.0, duration_s=40.0, start_m=50.0,
                           noise_pct=0.0)
    w = k * speed_mps
    offs = np.asarray(model.input_offsets_m)
    if name.startswith("4dof"):  # one input per bogie = mean of its two axles
        lt = PARAMS.half_wheelbase_m
        phasor = 0.5 * (np.exp(1j * k * (offs + lt)) + np.exp(1j * k * (offs - lt)))
    else:
        phasor = np.exp(1j * k * offs)
    R = 0.004 * phasor  # profile(x_c + off) = Im(0.004 e^{i k (x_c + off)}), x_c = start + v t
    H = np.linalg.solve(-w**2 * model.M + 1j * w * model.C + model.K, (model.K_in + 1j * w * model.C_in) @ R)
    t = r["t_s"]
    steady = t > 20.0
    expected = np.imag(np.outer(H, np.exp(1j * k * r["distance_m"])))
    scale = np.max(np.abs(expected), axis=1, keepdims=True)
    err = np.max(np.abs(r["q"][:, steady] - expected[:, steady]), axis=1, keepdims=True) / scale
    assert np.all(err < 1e-4), err.ravel()  # measured <= 3e-6
    # accelerations too (they use r' = slope * v)
    acc = -w**2 * expected
    err_a = np.max(np.abs(r["qdd"][:, steady] - acc[:, steady]), axis=1) / np.max(np.abs(acc), axis=1)
    assert np.all(err_a < 5e-3), err_a  # measured <= 2.2e-3 (bogie yaw, 8 m); a linear hold gave 4e-2


def test_zero_profile_gives_zero_response_and_noise_level():
    model = build_model(PARAMS, "6dof-vertical")
    x = np.arange(0, 500, 0.25)
    r = simulate_responses(model, x, np.zeros_like(x), 20.0, 100.0, duration_s=5.0, start_m=20.0, noise_pct=0.0)
    assert np.max(np.abs(r["q"])) == 0.0 and np.max(np.abs(r["acc_car_body_mps2"])) == 0.0
    rng = np.random.default_rng(0)
    sig = np.sin(np.linspace(0, 200, 100000))
    noisy = add_noise(sig, 5.0, rng)
    assert np.std(noisy - sig) == pytest.approx(0.05 * np.std(sig), rel=0.02)


def test_profile_must_cover_wheels():
    model = build_model(PARAMS, "6dof-vertical")
    x = np.arange(0, 100, 0.25)
    with pytest.raises(ValueError, match="profile covers"):
        simulate_responses(model, x, np.zeros_like(x), 20.0, 100.0, length_m=200.0, start_m=20.0)


def _fake(n, **arrays):
    base = {"t_s": np.arange(n) / 100.0, "distance_m": np.zeros(n), "speed_mps": np.zeros(n),
            "acc_long_mps2": np.zeros(n), "acc_car_body_mps2": np.zeros(n), "rate_car_body_rps": np.zeros(n),
            "angle_car_body_rad": np.zeros(n)}
    base.update(arrays)
    return base


def test_device_conventions():
    n = 3
    rest = device_signals(_fake(n), _fake(n), acc_convention="ios")
    np.testing.assert_allclose([rest["acc_x_g"][0], rest["acc_y_g"][0], rest["acc_z_g"][0]], [0, 0, -1], atol=1e-12)
    rest_a = device_signals(_fake(n), _fake(n), acc_convention="android")
    assert rest_a["acc_z_g"][0] == pytest.approx(1.0)
    up = device_signals(_fake(n, acc_car_body_mps2=np.full(n, 1.0)), None, acc_convention="ios")
    assert up["acc_z_g"][0] == pytest.approx(-(G0_MPS2 + 1.0) / G0_MPS2)  # more negative
    right = device_signals(None, _fake(n, acc_car_body_mps2=np.full(n, 0.5)), acc_convention="ios")
    assert right["acc_x_g"][0] == pytest.approx(-0.5 / G0_MPS2)  # iOS: more negative
    pitch = device_signals(_fake(n, rate_car_body_rps=np.full(n, 0.01)), None)
    assert pitch["gyro_x_rps"][0] == pytest.approx(0.01)  # nose-up -> +gyro_x
    yaw = device_signals(None, _fake(n, rate_car_body_rps=np.full(n, 0.02)))
    assert yaw["gyro_z_rps"][0] == pytest.approx(-0.02)  # nose right -> -gyro_z
    # mounting tilt: 3 degrees about x -> gravity shows on y; roll right side down -> f_x < 0
    tilted = device_signals(_fake(n), None, tilt_deg=(3.0, 0.0), acc_convention="android")
    assert tilted["acc_y_g"][0] == pytest.approx(np.sin(np.radians(3.0)))
    assert tilted["acc_z_g"][0] == pytest.approx(np.cos(np.radians(3.0)))
    rolled = device_signals(_fake(n), None, roll_rad=np.full(n, 0.05), acc_convention="android")
    assert rolled["acc_x_g"][0] == pytest.approx(-np.sin(0.05))


def test_simulate_run_files_and_truth(tmp_path):
    out = simulate_run(tmp_path / "r.csv.gz", length_m=600.0, speed_kmh=72.0, seed=4, tilt_deg=(2.0, 1.0),
                       defects=[{"type": "dip", "at_m": 300.0, "depth_mm": 12.0, "length_m": 4.0}])
    assert out["log"].exists() and out["metadata"] == tmp_path / "r.json" and out["truth"].exists()
    raw, report = load_and_validate(out["log"])  # the project's own reader accepts it
    assert not report.errors
    meta = json.loads(out["metadata"].read_text())
    assert meta["sensor"]["x_m"] == PARAMS.half_car_body_base_m and meta["sensor"]["acc_convention"] == "ios"
    log = pd.read_csv(out["log"], comment="#")
    assert len(log) == int(600 / 20.0 * 100) + 1
    fixes = log.dropna(subset=["lat_deg"])
    assert len(fixes) == 31 and np.allclose(np.diff(fixes["time_s"]), 1.0)
    assert fixes["speed_mps"].mean() == pytest.approx(20.0, abs=0.05)
    # tilt shows in the mean gravity direction (iOS sign)
    assert log["acc_y_g"].mean() == pytest.approx(-np.sin(np.radians(2.0)), abs=2e-3)
    truth = pd.read_csv(out["truth"], comment="#")
    assert truth["distance_m"].iloc[1] == 0.25 and truth["distance_m"].iloc[-1] == pytest.approx(600.0)
    near = truth[(truth["distance_m"] > 295) & (truth["distance_m"] < 305)]
    base = truth[(truth["distance_m"] > 280) & (truth["distance_m"] < 320)]["vertical_mm"]
    # the 12 mm dip sits at 300 m below the sensor: the truth drops there relative to its surroundings
    dip_at = near["distance_m"].iloc[int(np.argmin(near["vertical_mm"].to_numpy()
                                                   - np.interp(near["distance_m"], base.index, base)))]
    assert abs(dip_at - 300.0) < 1.0
    i300 = int(np.argmin(np.abs(truth["distance_m"] - 300.0)))
    seen = truth["vertical_mm"].iloc[i300] - 0.5 * (truth["vertical_mm"].iloc[i300 - 12] + truth["vertical_mm"].iloc[i300 + 12])
    assert seen < -8.0  # most of the 12 mm dip relative to points 3 m either side
    # leading wheel leads the sensor by l_c + l_t - x_s = l_t (1.125 m, between grid points)
    from scipy.interpolate import CubicSpline

    d = truth["distance_m"].to_numpy()
    ahead = CubicSpline(d, truth["vertical_mm"].to_numpy())(d + PARAMS.half_wheelbase_m)
    inner = slice(40, -40)
    np.testing.assert_allclose(truth["vertical_leading_wheel_mm"].to_numpy()[inner], ahead[inner], atol=1e-3)


def test_simulate_run_reproducible(tmp_path):
    a = simulate_run(tmp_path / "a.csv.gz", length_m=200.0, speed_kmh=60.0, seed=9)
    b = simulate_run(tmp_path / "b.csv.gz", length_m=200.0, speed_kmh=60.0, seed=9)
    with gzip.open(a["log"]) as fa, gzip.open(b["log"]) as fb:
        la, lb = fa.read().split(b"\n")[2:], fb.read().split(b"\n")[2:]  # skip the comment naming the truth file
    assert la == lb
    c = simulate_run(tmp_path / "c.csv", length_m=200.0, speed_kmh=60.0, seed=10)
    assert c["log"].read_bytes()[:2] != b"\x1f\x8b"  # plain CSV for .csv


def test_cli_simulate(tmp_path, capsys):
    out = tmp_path / "cli.csv.gz"
    rc = main(["simulate", "--out", str(out), "--length-m", "300", "--speed-kmh", "80", "--seed", "1",
               "--tilt-deg", "2,1", "--convention", "android", "--defect", "kink:150:5:6"])
    assert rc == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["truth"].endswith("cli.truth.csv")
    meta = json.loads((tmp_path / "cli.json").read_text())
    assert meta["sensor"]["acc_convention"] == "android"
    assert meta["simulation"]["defects"][0]["channel"] == "lateral"
    assert main(["simulate", "--out", str(tmp_path / "x.txt")]) == 2


def test_defect_seen_by_the_vehicle_where_the_truth_puts_it(tmp_path):
    """A dip at sensor distance 300 m is under the front bogie centre (sensor above it) at 300 m."""
    x = np.arange(0, 800, 0.25)
    flat = (x, np.zeros_like(x))
    out = simulate_run(tmp_path / "d.csv", length_m=500.0, speed_kmh=36.0, seed=1, noise_pct=0.0,
                       vertical_profile=flat, lateral_profile=flat,
                       defects=[{"type": "dip", "at_m": 300.0, "depth_mm": 10.0, "length_m": 6.0}])
    rv = out["responses"]["vertical"]
    d_sensor = rv["distance_m"] - rv["distance_m"][0]
    z_bogie = rv["q"][rv["dof_names"].index("z_t1")]
    assert abs(d_sensor[int(np.argmin(z_bogie))] - 300.0) < 0.5
    truth = pd.read_csv(out["truth"], comment="#")
    assert truth["distance_m"][int(np.argmin(truth["vertical_mm"]))] == pytest.approx(300.0)
    assert truth["vertical_mm"].min() == pytest.approx(-10.0, abs=1e-4)  # truth rows sit on profile grid points
    assert np.allclose(truth["lateral_mm"], 0.0)


def test_varying_speed_callable_and_longitudinal_acceleration():
    model = build_model(PARAMS, "4dof-vertical")
    x = np.arange(0, 600, 0.25)
    r = simulate_responses(model, x, np.zeros_like(x), lambda t: 5.0 + 0.5 * t, 100.0, length_m=300.0,
                           start_m=20.0, noise_pct=0.0)
    travelled = r["distance_m"][-1] - r["distance_m"][0]
    assert 300.0 <= travelled < 300.0 + 0.5
    # 5 t + 0.25 t^2 = 300 -> t = 26.06 s
    assert r["t_s"][-1] == pytest.approx(26.06, abs=0.02)
    np.testing.assert_allclose(r["acc_long_mps2"][1:-1], 0.5, atol=1e-9)
    dev = device_signals(r, None, acc_convention="android")
    assert dev["acc_y_g"][10] == pytest.approx(0.5 / G0_MPS2)  # forward specific force


def test_front_bogie_sensor(tmp_path):
    body = simulate_run(tmp_path / "cb.csv", length_m=300.0, speed_kmh=72.0, seed=3)
    bog = simulate_run(tmp_path / "bg.csv", length_m=300.0, speed_kmh=72.0, seed=3, sensor_on="front_bogie")
    assert json.loads(bog["metadata"].read_text())["sensor"]["on"] == "front_bogie"
    lb = pd.read_csv(bog["log"], comment="#")
    lc = pd.read_csv(body["log"], comment="#")
    rv = bog["responses"]["vertical"]
    # the bogie's own (noisy) pitch rate is what the device reports, and it is far livelier
    np.testing.assert_allclose(lb["gyro_x_rps"], rv["rate_front_bogie_rps"], atol=1e-6)
    assert lb["gyro_x_rps"].std() > 3 * lc["gyro_x_rps"].std()
    assert lb["acc_z_g"].std() > 2 * lc["acc_z_g"].std()
