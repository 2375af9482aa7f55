"""The chapter-3 numerical study, rerun (``trackscope bench seed``).

Setting (dissertation sections 3.4.1-3.4.4): FRA class 4 profile (Table 3.2, spectral
representation eq. 3.22-3.29, wavelengths 0.5-300 m), constant 90 km/h, 100 Hz, 1000 m of track,
5 % measurement noise (eq. 3.33: white, standard deviation 5 % of each clean signal's), Table 3.3
vehicle.  The measured responses always come from the **6DOF** model (one input per axle, bogie
pitch/yaw), as in the dissertation; the 4DOF rows estimate with the simplified model (averaged
bogie input) from the car-body sensors of that 6DOF simulation.

Forward simulation: the same :class:`~trackscope.estimation.models.MechanicalModel` in first-order
form integrated with :func:`scipy.signal.lsim` at 10x the sample rate (inputs: the profile and its
slope at each axle, from a cubic spline of the generated profile), then every 10th sample.

Scoring (uncorrected: no Hilbert phase borrowing): every estimate is placed at the track point the
sensor was above (``ChannelEstimate.distance_m``); the truth is the point profile at that track
point (= what the leading wheel runs over), band-passed with the same defined 6-60 m filter over the
whole generated profile; RMSD / CC / RMSE (eq. 3.16-3.19, ``trackscope.track.stats``) over the
sensor distances 50-950 m.  A second truth, the bogie average ``(r(x + l_t) + r(x - l_t)) / 2``, is
reported for the 4DOF rows (what the 4DOF model's input physically is).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np
import scipy.interpolate
import scipy.signal

from trackscope.estimation.estimator import EstimatorOptions, estimate_channel
from trackscope.estimation.models import build_model
from trackscope.estimation.params import load_vehicle
from trackscope.track.filters import bandpass_distance
from trackscope.track.generator import generate_profile
from trackscope.track.stats import compare

#: Dissertation numbers (uncorrected), formulation -> (RMSD %, CC, RMSE mm or None).
DISSERTATION = {
    ("vertical", "4dof", "T"): {"conventional": (109.5, 0.88, 4.34), "a": (33.38, 0.94, 1.32), "b": (121.1, 0.86, 4.74)},
    ("lateral", "4dof", "S"): {"conventional": (99.37, 0.93, 3.65), "a": (11.1, 0.99, 0.41), "b": (109.0, 0.84, 4.37)},
    ("vertical", "6dof", "M1"): {"conventional": (146.9, 0.43, None), "a": (133.9, 0.53, None), "b": (192.7, 0.48, None)},
    ("vertical", "6dof", "M2"): {"conventional": (135.9, 0.26, None), "a": (50.1, 0.89, None), "b": (118.2, 0.78, None)},
    ("vertical", "6dof", "M3"): {"conventional": (157.6, 0.28, None), "a": (53.2, 0.89, None), "b": (68.1, 0.87, None)},
    ("vertical", "6dof", "M4"): {"conventional": (154.9, 0.30, None), "a": (45.8, 0.89, None), "b": (52.3, 0.89, None)},
    ("vertical", "6dof", "M5"): {"conventional": (162.8, 0.32, None), "a": (45.9, 0.89, None), "b": (52.1, 0.89, None)},
    ("vertical", "6dof", "M6"): {"conventional": (203.1, 0.30, None), "a": (61.8, 0.85, None), "b": (90.7, 0.82, None)},
    ("lateral", "6dof", "A1"): {"conventional": (98.1, 0.69, None), "a": (56.7, 0.84, None), "b": (75.1, 0.76, None)},
    ("lateral", "6dof", "A2"): {"conventional": (219.1, 0.19, None), "a": (56.1, 0.88, None), "b": (97.3, 0.73, None)},
    ("lateral", "6dof", "A3"): {"conventional": (278.8, 0.29, None), "a": (52.6, 0.88, None), "b": (92.3, 0.76, None)},
    ("lateral", "6dof", "A4"): {"conventional": (268.4, 0.29, None), "a": (52.3, 0.88, None), "b": (65.7, 0.83, None)},
    ("lateral", "6dof", "A5"): {"conventional": (263.1, 0.32, None), "a": (52.2, 0.88, None), "b": (65.6, 0.83, None)},
    ("lateral", "6dof", "A6"): {"conventional": (225.4, 0.11, None), "a": (176.7, 0.26, None), "b": (156.4, 0.27, None)},
}

#: Measurement sets (section 3.4.3.1 / 3.4.4.1): sensor labels; "cb" = car body above the front bogie.
MEASUREMENT_SETS = {
    "T": ("cb:acc", "cb:rate"),
    "S": ("cb:acc", "cb:rate"),
    "M1": ("cb:acc", "cb:rate"),
    "M2": ("cb:acc", "cb:rate", "front_bogie:acc", "rear_bogie:acc", "front_bogie:rate", "rear_bogie:rate"),
    "M3": ("cb:acc", "cb:rate", "front_bogie:acc", "front_bogie:rate"),
    "M4": ("cb:acc", "cb:rate", "front_bogie:rate", "rear_bogie:rate"),
    "M5": ("cb:acc", "cb:rate", "front_bogie:rate"),
    "M6": ("front_bogie:acc", "rear_bogie:acc", "front_bogie:rate", "rear_bogie:rate"),
}
for _m in range(1, 7):
    MEASUREMENT_SETS[f"A{_m}"] = MEASUREMENT_SETS[f"M{_m}"]

#: Targets of issue 2 item 8 (Approach (a), uncorrected, leading-wheel truth): RMSD % max, CC min.
TARGETS = {("vertical", "4dof", "T"): (20.0, 0.97), ("lateral", "4dof", "S"): (10.0, 0.99),
           ("vertical", "6dof", "M3"): (15.0, 0.98), ("lateral", "6dof", "A3"): (15.0, 0.98)}


@dataclass(frozen=True)
class StudySetup:
    """Parameters of the numerical study (defaults = dissertation chapter 3)."""

    length_m: float = 1000.0
    speed_kmh: float = 90.0
    fs_hz: float = 100.0
    noise_pct: float = 5.0
    fra_class: int = 4
    psd_convention: str = "dissertation"
    score_from_m: float = 50.0
    score_to_m: float = 950.0
    band_m: tuple[float, float] = (6.0, 60.0)
    vehicle: str = "narrow-gauge-local"
    oversample: int = 10
    run_in_s: float = 10.0
    seed: int = 1
    known_noise: bool = True  # R from the eq. 3.33 noise level ("sensor specification")


@dataclass
class SimulatedRun:
    """One forward simulation: time base, every sensor signal (noisy and clean) and the truth."""

    t_s: np.ndarray
    distance_m: np.ndarray       # sensor (car body above the front bogie) travelled distance
    speed_mps: np.ndarray
    signals: dict                # label -> noisy signal
    clean: dict                  # label -> clean signal
    profile_x_m: np.ndarray      # truth profile grid (track coordinate = sensor distance)
    profile_m: np.ndarray
    sensor_x_m: float            # sensor position forward of the car-body centre


def simulate_6dof(direction: str, setup: StudySetup = StudySetup(), *, speed_mps=None,
                  truth_model: str = "6dof") -> SimulatedRun:
    """Forward response of the 6DOF model to a generated FRA profile.

    Parameters
    ----------
    direction : {"vertical", "lateral"}
    setup : StudySetup
    speed_mps : array_like (n,), optional
        Speed profile per output sample (default constant ``setup.speed_kmh``).
    truth_model : {"6dof", "4dof"}
        Model that produces the responses ("4dof": the inputs are the two-axle means, the bogie
        signals have no rotation; for self-consistency checks).

    Returns
    -------
    SimulatedRun
        Signals: ``cb:acc`` (car body at ``x = l_c``), ``cb:rate``, ``front_bogie:acc``,
        ``front_bogie:rate``, ``rear_bogie:acc``, ``rear_bogie:rate`` (bogie centres).
    """
    vehicle = load_vehicle(setup.vehicle)
    mech = build_model(vehicle, f"{truth_model}-{direction}")
    lc = vehicle.half_car_body_base_m
    lt = vehicle.half_wheelbase_m
    # independent profiles for the two directions (the dissertation PSD has A_a = A_v)
    rng = np.random.default_rng([setup.seed, 0 if direction == "vertical" else 1])
    fs_sim = setup.fs_hz * setup.oversample
    v0 = setup.speed_kmh / 3.6
    if speed_mps is None:
        n_out = int(round(setup.length_m / v0 * setup.fs_hz)) + 1
        v_out = np.full(n_out, v0)
    else:
        v_out = np.asarray(speed_mps, dtype=float)
        n_out = v_out.size
    t_out = np.arange(n_out) / setup.fs_hz
    # run-in: the vehicle starts at rest on a profile that is not zero; simulate `run_in_s` more
    # and drop them so the recorded part is free of that start-up response
    n_in = int(round(setup.run_in_s * setup.fs_hz))
    t_all = np.arange(-n_in, n_out) / setup.fs_hz
    v_all = np.concatenate((np.full(n_in, v_out[0]), v_out))
    t_sim = t_all[0] + np.arange((t_all.size - 1) * setup.oversample + 1) / fs_sim
    v_sim = np.interp(t_sim, t_all, v_all)
    d_sim = np.concatenate(([0.0], np.cumsum(0.5 * (v_sim[1:] + v_sim[:-1]) / fs_sim)))
    d_sim -= np.interp(0.0, t_sim, d_sim)
    # profile over the whole range any axle sees (track coordinate = sensor distance)
    offsets = np.asarray(mech.input_offsets_m) - lc
    margin = 200.0
    x0 = d_sim[0] - margin + offsets.min()
    length = d_sim[-1] - d_sim[0] + offsets.max() - offsets.min() + 2 * margin
    xg, rg = generate_profile(length, grid_m=0.05, fra_class=setup.fra_class, kind=direction,
                              seed=rng, convention=setup.psd_convention)
    xg = xg + x0
    spline = scipy.interpolate.CubicSpline(xg, rg)
    pos = d_sim[:, None] + offsets[None, :]
    if truth_model == "4dof":
        r = 0.5 * (spline(pos + lt) + spline(pos - lt))
        dr = 0.5 * (spline(pos + lt, 1) + spline(pos - lt, 1)) * v_sim[:, None]
    else:
        r = spline(pos)
        dr = spline(pos, 1) * v_sim[:, None]
    n, p = mech.ndof, mech.ninputs
    Minv = np.linalg.inv(mech.M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ mech.K, -Minv @ mech.C]])
    B = np.block([[np.zeros((n, 2 * p))], [Minv @ mech.K_in, Minv @ mech.C_in]])
    C = np.vstack([A[n:], np.hstack([np.zeros((n, n)), np.eye(n)])])   # q'' then q'
    D = np.vstack([B[n:], np.zeros((n, 2 * p))])
    u = np.hstack([r, dr])
    _, y, _ = scipy.signal.lsim((A, B, C, D), u, t_sim - t_sim[0])
    y = y[n_in * setup.oversample:: setup.oversample]
    qdd, qd = y[:, :n], y[:, n:]
    bi = mech.body_index
    clean = {
        "cb:acc": qdd[:, bi["car_body"]["translation"]] + lc * qdd[:, bi["car_body"]["rotation"]],
        "cb:rate": qd[:, bi["car_body"]["rotation"]],
        "front_bogie:acc": qdd[:, bi["front_bogie"]["translation"]],
        "rear_bogie:acc": qdd[:, bi["rear_bogie"]["translation"]],
    }
    if "rotation" in bi["front_bogie"]:
        clean["front_bogie:rate"] = qd[:, bi["front_bogie"]["rotation"]]
        clean["rear_bogie:rate"] = qd[:, bi["rear_bogie"]["rotation"]]
    noisy = {k: s + setup.noise_pct / 100.0 * np.std(s) * rng.standard_normal(s.size) for k, s in clean.items()}
    return SimulatedRun(t_s=t_out, distance_m=d_sim[n_in * setup.oversample:: setup.oversample], speed_mps=v_out, signals=noisy,
                        clean=clean, profile_x_m=xg, profile_m=rg, sensor_x_m=lc)


def truth_on_grid(run: SimulatedRun, grid_d, band_m=(6.0, 60.0), grid_m=0.25, average_half_m=0.0):
    """Band-passed truth at the grid's track points (optionally the two-axle average), mm."""
    x = np.arange(run.profile_x_m[0], run.profile_x_m[-1], grid_m)
    spline = scipy.interpolate.CubicSpline(run.profile_x_m, run.profile_m)
    r = spline(x) if average_half_m == 0 else 0.5 * (spline(x + average_half_m) + spline(x - average_half_m))
    bp = bandpass_distance(r, grid_m, band_m)
    return np.interp(grid_d, x, bp) * 1e3


def estimate_set(run: SimulatedRun, direction: str, model: str, set_name: str, formulation: str,
                 setup: StudySetup = StudySetup(), **option_changes):
    """Run the estimator on one measurement set of a simulated run."""
    vehicle = load_vehicle(setup.vehicle)
    labels = MEASUREMENT_SETS[set_name]
    acc = run.signals["cb:acc"] if "cb:acc" in labels else None
    rate = run.signals["cb:rate"] if "cb:rate" in labels else None
    # R from the "sensor specification": the noise of eq. 3.33 is known by construction
    noise = {lab: setup.noise_pct / 100.0 * np.std(run.clean[lab]) for lab in labels}
    if not setup.known_noise:  # R from each signal's high-frequency floor instead
        noise = {}
    extra = {lab: (run.signals[lab], noise[lab]) if lab in noise else run.signals[lab]
             for lab in labels if not lab.startswith("cb:")}
    acc_n = noise.get("cb:acc")
    rate_n = noise.get("cb:rate")
    opts = EstimatorOptions(formulation=formulation, model=model, band_m=setup.band_m,
                            accel_noise_mps2=acc_n, rate_noise_rps=rate_n, track_class=setup.fra_class,
                            psd_convention=setup.psd_convention)
    if option_changes:
        opts = replace(opts, **option_changes)
    sensor_on = "car_body"
    if acc is None and rate is None:
        # bogie-only set: the reference point is still the car-body point above the front bogie
        pass
    return estimate_channel(direction, run.t_s, acc, rate, run.speed_mps, run.distance_m, vehicle,
                            sensor_on=sensor_on, sensor_x_m=run.sensor_x_m, options=opts,
                            extra_measurements=extra)


def score(run: SimulatedRun, est, setup: StudySetup = StudySetup(), average_half_m=0.0):
    """RMSD / CC / RMSE of an estimate against the band-passed truth over the scored distances."""
    truth = truth_on_grid(run, est.distance_m, setup.band_m, average_half_m=average_half_m)
    m = (est.distance_m >= setup.score_from_m) & (est.distance_m <= setup.score_to_m)
    return compare(truth[m], est.profile_mm[m])


ROWS = [("vertical", "4dof", "T"), ("lateral", "4dof", "S")] + \
    [("vertical", "6dof", f"M{i}") for i in range(1, 7)] + [("lateral", "6dof", f"A{i}") for i in range(1, 7)]


def run_study(setup: StudySetup = StudySetup(), rows=None, formulations=("conventional", "a", "b"),
              progress=None, **option_changes) -> list[dict]:
    """Run every row of Tables 3.5, 3.7, 3.10 and 3.12; one dict per (row, formulation)."""
    rows = rows or ROWS
    runs = {}
    out = []
    for direction, model, set_name in rows:
        if direction not in runs:
            runs[direction] = simulate_6dof(direction, setup)
        run = runs[direction]
        for f in formulations:
            t0 = time.perf_counter()
            try:
                est = estimate_set(run, direction, model, set_name, f, setup, **option_changes)
                s = score(run, est, setup)
                s_avg = score(run, est, setup, average_half_m=load_vehicle(setup.vehicle).half_wheelbase_m)
                err = None
            except Exception as exc:  # a formulation that fails is reported, not hidden
                s = s_avg = {"rmse": math.nan, "rmsd_pct": math.nan, "cc": math.nan, "n": 0}
                err = f"{type(exc).__name__}: {exc}"
            diss = DISSERTATION.get((direction, model, set_name), {}).get(f)
            row = {"direction": direction, "model": model, "set": set_name, "formulation": f,
                   "rmsd_pct": s["rmsd_pct"], "cc": s["cc"], "rmse_mm": s["rmse"],
                   "rmsd_pct_bogie_avg": s_avg["rmsd_pct"], "cc_bogie_avg": s_avg["cc"],
                   "dissertation": diss, "error": err, "seconds": time.perf_counter() - t0}
            out.append(row)
            if progress:
                progress(row)
    return out
