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
    assert o.tilt_pitch_deg == pytest.approx(tilt[0], abs=0.05)
    assert o.tilt_roll_deg == pytest.approx(tilt[1], abs=0.05)
    (p,) = prepared.pieces
    r = out["responses"]
    n = min(p.n, r["vertical"]["t_s"].size)
    pairs = [
        (p.acc_mps2[:n, 2], r["vertical"]["sensor_acc_mps2"][:n]),
        (p.acc_mps2[:n, 0], r["lateral"]["sensor_acc_mps2"][:n]),
        (p.gyro_rps[:n, 1], r["vertical"]["rate_car_body_rps"][:n]),
        (p.gyro_rps[:n, 2], r["lateral"]["rate_car_body_rps"][:n]),
    ]
    for got, want in pairs:
        assert np.corrcoef(got, want)[0, 1] > 0.999
        assert np.std(got - want) < 0.02 * np.std(want)
    truth_d = r["vertical"]["distance_m"][:n] - r["vertical"]["distance_m"][0]
    err = np.abs(p.distance_m[:n] - truth_d)
    assert err.max() < max(1.0, 3 * p.distance_sigma_m[:n].max())
    assert np.all(p.moving) and np.allclose(p.speed_mps, 80 / 3.6, atol=0.3)
