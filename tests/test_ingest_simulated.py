"""Ingest against the forward simulator (an independent implementation of the log v1 conventions)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from trackscope.ingest.prepare import prepare_run
from trackscope.simulate.run import simulate_run


@pytest.mark.parametrize("convention,tilt", [("android", (2.0, -1.5)), ("ios", (-3.0, 4.0))])
def test_simulated_run_signs_tilt_and_distance(tmp_path, convention, tilt):
    out = simulate_run(tmp_path / "run.csv.gz", length_m=1200.0, speed_kmh=80.0, seed=11,
                       tilt_deg=tilt, acc_convention=convention)
    meta = json.loads(out["metadata"].read_text())
    meta["sensor"].pop("acc_convention")  # must be inferred from gravity
    prepared = prepare_run(out["log"], meta)
    o = prepared.orientation
    assert o.convention == convention and o.convention_inferred
    # simulator tilt (a, b): a about x (top edge up), b about y (right edge down)
    # measured 2026-12-17: within 0.0007 deg (pitch) and 0.005 deg (roll)
    assert o.tilt_pitch_deg == pytest.approx(tilt[0], abs=0.01)
    assert o.tilt_roll_deg == pytest.approx(tilt[1], abs=0.01)
    (p,) = prepared.pieces
    r = out["responses"]
    n = min(p.n, r["vertical"]["t_s"].size)
    pairs = [
        (p.acc_mps2[:n, 2], r["vertical"]["sensor_acc_mps2"][:n]),
        (p.acc_mps2[:n, 0], r["lateral"]["sensor_acc_mps2"][:n]),
        (p.gyro_rps[:n, 1], r["vertical"]["rate_car_body_rps"][:n]),
        (p.gyro_rps[:n, 2], r["lateral"]["rate_car_body_rps"][:n]),
    ]
    # oriented signals against the simulator's body signals: measured CC >= 0.9999999967 and a
    # difference <= 8.1e-5 of the signal SD (the log's 9 significant digits, tilt estimate)
    for got, want in pairs:
        assert np.corrcoef(got, want)[0, 1] > 0.99999
        assert np.std(got - want) < 2e-4 * np.std(want)
    truth_d = r["vertical"]["distance_m"][:n] - r["vertical"]["distance_m"][0]
    err = np.abs(p.distance_m[:n] - truth_d)
    # measured 0.189 m (both seeds' GNSS-speed noise, 0.05 m/s), stated sigma up to 1.46 m
    assert err.max() < 0.25
    assert err.max() < p.distance_sigma_m[:n].max()
    assert np.all(p.moving) and np.allclose(p.speed_mps, 80 / 3.6, atol=0.05)  # measured 0.026 m/s
