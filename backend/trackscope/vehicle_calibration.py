"""Calibration step of the analysis and of ``trackscope calibrate`` (issue 14).

Between ingest and estimation: the run's own car-body signals decide whether the named vehicle
preset fits the car that ran (:func:`trackscope.estimation.calibration.calibrate`); when the data
contradict it, the analysis uses the calibrated vehicle and says so.  This module only connects the
pipeline's pieces and options to the pure numerics of :mod:`trackscope.estimation.calibration`.

Stored calibrations (options ``calibration``, from the service's per-vehicle memory or a
``trackscope calibrate`` file):

* ``{"mode": "pinned", "vehicle": {...}}`` -- an engineer pinned this vehicle: analyse with it,
  fit nothing;
* ``{"mode": "prior", "priors": {channel: Prior.to_dict()}}`` -- e.g. a reference-based or pooled
  calibration: the run is fitted with it as the prior (and, when the run alone does not contradict
  it significantly, analysed with the prior's mean).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from trackscope.estimation import calibration as cal
from trackscope.estimation.params import VehicleParams, load_vehicle

__all__ = ["CALIBRATION_MODES", "piece_signals", "calibrate_pieces", "calibration_step", "describe",
           "prior_vehicle", "read_calibration", "stored_from_file_record"]

CALIBRATION_MODES = ("pinned", "prior")


def piece_signals(piece: Any, channels: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None) -> dict:
    """Signals of one ingest piece in the form :func:`~trackscope.estimation.calibration.run_spectra` takes.

    Parameters
    ----------
    piece : trackscope.ingest.prepare.Piece
    channels : mapping, optional
        ``{"vertical": (acc, pitch_rate), "lateral": (acc, yaw_rate)}`` with the curving response
        removed (:func:`trackscope.pipeline.estimation_inputs`); default the raw piece signals (the
        quasi-static curving lies below the fit band).
    """
    if channels is None:
        channels = {"vertical": (piece.acc_mps2[:, 2], piece.gyro_rps[:, 1]),
                    "lateral": (piece.acc_mps2[:, 0], piece.gyro_rps[:, 2])}
    return {"speed_mps": piece.speed_mps,
            "acc_vertical_mps2": channels["vertical"][0], "rate_pitch_rps": channels["vertical"][1],
            "acc_lateral_mps2": channels["lateral"][0], "rate_yaw_rps": channels["lateral"][1]}


def priors_from(stored: Mapping[str, Any] | None) -> dict[str, cal.Prior] | None:
    """Per-channel priors of a stored calibration of mode ``"prior"`` (None otherwise)."""
    if not stored or stored.get("mode") != "prior":
        return None
    return {ch: cal.Prior.from_dict(p) for ch, p in (stored.get("priors") or {}).items()}


def prior_vehicle(preset: VehicleParams, priors: Mapping[str, cal.Prior]) -> VehicleParams:
    """The preset with the priors' mean multipliers applied."""
    v = preset
    for ch, p in priors.items():
        v = cal.apply_multipliers(v, dict(zip(p.keys, np.exp(p.mean))), ch)
    return v


def calibrate_pieces(signals: Iterable[Mapping[str, Any]], preset: VehicleParams, *, sensor_x_m: float,
                     fs_hz: float, priors: Mapping[str, cal.Prior] | None = None,
                     max_total_s: float | None = 900.0) -> cal.Calibration | None:
    """Output-only calibration of one run from its pieces' signals (None: no usable stretch)."""
    spectra = cal.run_spectra(signals, sensor_x_m=sensor_x_m, fs_hz=fs_hz, max_total_s=max_total_s)
    if not spectra:
        return None
    return cal.calibrate(spectra, preset, priors=priors)


def calibration_step(inputs: Sequence[Any], setup: Any, options: Any):
    """The analysis's calibration step: the vehicle to estimate with, its summary and warnings.

    Parameters
    ----------
    inputs : sequence of (piece, chainage_m, placement, channels, curving)
        The run's ingest pieces with the estimator's measurements (curving removed), as the
        pipeline holds them between placement and estimation.
    setup : trackscope.pipeline.RunSetup
    options : trackscope.pipeline.AnalysisOptions
        ``calibrate`` (bool) and ``calibration`` (a stored calibration, see the module docstring).

    Returns
    -------
    setup : RunSetup
        With ``vehicle`` replaced when a calibration is used.
    summary : dict
        JSON-able record for the analysis summary (``used``, ``reason``, per channel fitted vs
        preset parameters, modes with intervals, likelihood-ratio test, cost).
    warnings : list of str
    """
    preset = setup.vehicle
    stored = getattr(options, "calibration", None) or None
    if stored and stored.get("mode") == "pinned":
        vehicle = load_vehicle(stored["vehicle"])
        return (dataclasses.replace(setup, vehicle=vehicle),
                {"used": True, "mode": "pinned", "reason": "an engineer pinned this vehicle's calibration",
                 "preset": preset.name, "vehicle": vehicle.to_dict()},
                [f"calibration: analysed with the pinned calibration {vehicle.name!r} of this vehicle"])
    if not getattr(options, "calibrate", True):
        return setup, {"used": False, "mode": "off", "reason": "calibration turned off", "preset": preset.name}, []
    if setup.sensor_on != "car_body":
        return setup, {"used": False, "mode": "skipped", "preset": preset.name,
                       "reason": f"the sensor is on the {setup.sensor_on}: calibration models car-body sensors"}, []
    priors = priors_from(stored)
    fs = float(inputs[0][0].fs_hz) if inputs else 100.0
    t0 = time.perf_counter()
    c = calibrate_pieces([piece_signals(item[0], item[3]) for item in inputs], preset, sensor_x_m=setup.lever_m,
                         fs_hz=fs, priors=priors)
    if c is None:
        return setup, {"used": False, "mode": "skipped", "preset": preset.name,
                       "reason": "no steady-speed stretch of 20 s or more to calibrate on"}, []
    summary = c.to_dict()
    summary["mode"] = "prior" if priors else "preset"
    summary["step_s"] = time.perf_counter() - t0  # spectra + fits + intervals (elapsed_s: the fits)
    warnings = []
    vehicle = c.vehicle
    if c.used:
        summary["reason"] = "the data contradict the " + ("stored calibration" if priors else f"preset {preset.name!r}")
        warnings.append(f"calibration: the run's car-body response contradicts the "
                        f"{'stored calibration of this vehicle' if priors else 'preset ' + repr(preset.name)} "
                        f"({describe(c)}); analysed with the calibrated vehicle")
        if priors:
            # channels the run did not contradict keep the stored calibration's values
            for ch, p in priors.items():
                if ch not in c.used_channels:
                    vehicle = cal.apply_multipliers(vehicle, dict(zip(p.keys, np.exp(p.mean))), ch)
    else:
        summary["reason"] = ("the data agree with the stored calibration" if priors else
                             f"the data do not contradict the preset {preset.name!r}")
        if priors:
            vehicle = prior_vehicle(preset, priors).replace(name=f"{preset.name}-calibrated")
    summary["vehicle"] = vehicle.to_dict()
    return dataclasses.replace(setup, vehicle=vehicle), summary, warnings


def describe(c: cal.Calibration) -> str:
    """One line per used channel: likelihood ratio and the largest changes, e.g.
    ``vertical: LR 6434 > 20.5, secondary damping x0.48, secondary stiffness x0.80``."""
    parts = []
    for ch in c.used_channels:
        f = c.fits[ch]
        specs = {s.key: s for s in cal.CHANNEL_PARAMETERS[ch]}
        changes = sorted(zip(f.keys, f.log_multipliers), key=lambda kv: -abs(kv[1]))[:3]
        txt = ", ".join(f"{specs[k].label} x{math.exp(x):.2f}" for k, x in changes if abs(x) > 0.02)
        parts.append(f"{ch}: likelihood ratio {f.lr_statistic:.0f} > {c.threshold(ch):.1f}"
                     + (f", {txt}" if txt else ""))
    return "; ".join(parts)


def stored_from_file_record(record: Mapping[str, Any]) -> dict[str, Any]:
    """The ``calibration`` analysis option from a ``trackscope calibrate`` output record."""
    priors = record.get("priors")
    if not isinstance(priors, Mapping) or not priors:
        raise ValueError("calibration file has no priors (write it with 'trackscope calibrate')")
    for ch, p in priors.items():
        if ch not in cal.CHANNELS:
            raise ValueError(f"calibration file: unknown channel {ch!r}")
        try:
            pr = cal.Prior.from_dict(p)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"calibration file: bad prior of channel {ch}: {exc}") from None
        if pr.mean.shape != (len(pr.keys),) or pr.cov.shape != (len(pr.keys),) * 2 or not np.all(np.isfinite(pr.cov)):
            raise ValueError(f"calibration file: prior of channel {ch} has inconsistent shapes")
        known = {spec.key for spec in cal.CHANNEL_PARAMETERS[ch]}
        if not set(pr.keys) <= known:
            raise ValueError(f"calibration file: unknown {ch} parameters {sorted(set(pr.keys) - known)}")
        try:
            np.linalg.cholesky(pr.cov)
        except np.linalg.LinAlgError:
            raise ValueError(f"calibration file: the {ch} covariance is not positive definite") from None
    return {"mode": "prior", "priors": {ch: dict(p) for ch, p in priors.items()},
            "preset": record.get("preset")}


def read_calibration(path) -> dict[str, Any]:
    """Read a ``trackscope calibrate`` file into the ``calibration`` analysis option."""
    p = Path(path)
    if p.stat().st_size > 5_000_000:
        raise ValueError(f"calibration file {p} is larger than 5 MB")
    try:
        record = json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"calibration file {p} is not valid JSON: {exc.msg} (line {exc.lineno})") from None
    if not isinstance(record, Mapping):
        raise ValueError(f"calibration file {p} is not a JSON object")
    return stored_from_file_record(record)
