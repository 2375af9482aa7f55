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
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from trackscope.estimation import calibration as cal
from trackscope.estimation.params import VehicleParams, load_vehicle

__all__ = ["CALIBRATION_MODES", "piece_signals", "calibrate_pieces", "calibration_step", "describe",
           "prior_vehicle"]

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
    c = calibrate_pieces([piece_signals(item[0], item[3]) for item in inputs], preset, sensor_x_m=setup.lever_m,
                         fs_hz=fs, priors=priors)
    if c is None:
        return setup, {"used": False, "mode": "skipped", "preset": preset.name,
                       "reason": "no steady-speed stretch of 20 s or more to calibrate on"}, []
    summary = c.to_dict()
    summary["mode"] = "prior" if priors else "preset"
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


# --------------------------------------------------------------------------------------------
# several logs of one vehicle (trackscope calibrate)
# --------------------------------------------------------------------------------------------
def run_signals(log, metadata: Mapping[str, Any] | None, *, line=None, reference=None, vehicle=None):
    """Prepared signals of one log for calibration: curving removed when a line is given, and the
    reference profile under the car-body centre when a reference is given.

    Returns
    -------
    setup : RunSetup
    signals : list of dict
        Per piece, :func:`piece_signals` plus ``profile_vertical_m`` / ``profile_lateral_m`` (vehicle
        axes; NaN where the reference or the placement does not cover).
    fs_hz : float
    warnings : list of str
    """
    from trackscope import pipeline  # the pipeline imports this module: import it when called

    metadata = dict(metadata or {})
    prepared = pipeline.prepare_run(log, metadata)
    setup = pipeline.run_setup(metadata, pipeline.AnalysisOptions(vehicle=vehicle))
    warnings = list(prepared.warnings)
    direction = setup.direction
    out = []
    for piece in prepared.pieces:
        chainage = None
        if line is not None:
            placement, chainage = pipeline.place_piece(piece, line, reference, setup, direction)
            warnings.extend(placement.warnings)
            if chainage is not None:
                direction = placement.direction or direction
        channels, _ = pipeline.estimation_inputs(piece, chainage, line, direction, setup)
        sig = piece_signals(piece, channels)
        if reference is not None and chainage is not None:
            sgn = 1.0 if np.nanmedian(np.diff(chainage)) >= 0 else -1.0  # chainage grows forward?
            centre = chainage - sgn * setup.lever_m
            sig["profile_vertical_m"] = np.asarray(reference.at("vertical_mm", centre), float) * 1e-3
            # the reference's lateral is in the line's up frame (+ = right looking up the chainage)
            sig["profile_lateral_m"] = sgn * np.asarray(reference.at("lateral_mm", centre), float) * 1e-3
        out.append(sig)
    fs = float(prepared.pieces[0].fs_hz) if prepared.pieces else 100.0
    return setup, out, fs, warnings


def calibrate_logs(runs: Sequence[tuple[str, Any, Mapping[str, Any] | None]], *, line=None, reference=None,
                   vehicle=None, alpha: float = cal.ALPHA) -> dict[str, Any]:
    """Calibrate one vehicle from several logs: output-only and pooled, or against a reference.

    Parameters
    ----------
    runs : sequence of (run_id, log, metadata)
    line, reference : optional
        A reference needs the line (placement).
    vehicle : preset name or parameters, optional
        Overrides the metadata's vehicle.

    Returns
    -------
    dict
        The calibration file record: ``kind``, ``source``, ``preset``, ``calibration``
        (:meth:`Calibration.to_dict` of the pooled or reference calibration), ``priors``
        (per channel, for later fits of this vehicle), ``runs`` (per run: its own calibration and
        whether it contradicts the others), ``warnings``.
    """
    if reference is not None and line is None:
        raise ValueError("a reference-based calibration needs the line (--line) to place the runs")
    per_run, warnings, preset, sensor = [], [], None, None
    ref_parts: dict[str, list] = {ch: [] for ch in cal.CHANNELS}
    for run_id, log, meta in runs:
        setup, signals, fs, w = run_signals(log, meta, line=line, reference=reference, vehicle=vehicle)
        warnings.extend(f"{run_id}: {x}" for x in w)
        if preset is None:
            preset, sensor = setup.vehicle, setup.lever_m
        elif setup.vehicle != preset or abs(setup.lever_m - sensor) > 1e-9:
            raise ValueError(f"{run_id}: a different vehicle or sensor position than the first log; "
                             "calibrate one vehicle (and one mounting) at a time")
        if setup.sensor_on != "car_body":
            raise ValueError(f"{run_id}: the sensor is on the {setup.sensor_on}; calibration models car-body sensors")
        c = calibrate_pieces(signals, preset, sensor_x_m=sensor, fs_hz=fs)
        per_run.append((run_id, c))
        if reference is not None:
            for ch, acc_k, rate_k, prof_k in (("vertical", "acc_vertical_mps2", "rate_pitch_rps", "profile_vertical_m"),
                                              ("lateral", "acc_lateral_mps2", "rate_yaw_rps", "profile_lateral_m")):
                for sig in signals:
                    if prof_k in sig:
                        sp = cal.reference_spectra(ch, sig[acc_k], sig[rate_k], sig["speed_mps"], sig[prof_k], fs,
                                                   sensor_x_m=sensor)
                        if sp.segments:
                            ref_parts[ch].append(sp)
    if preset is None:
        raise ValueError("no log given")
    runs_out = []
    estimates = {ch: [(rid, cal.RunEstimate.from_fit(c.fits[ch], run_id=rid)) for rid, c in per_run
                      if c is not None and ch in c.fits and np.all(np.isfinite(c.fits[ch].covariance))]
                 for ch in cal.CHANNELS}
    pooled = {ch: cal.pool([e for _, e in ests]) for ch, ests in estimates.items() if ests}
    for rid, c in per_run:
        entry: dict[str, Any] = {"run_id": rid, "channels": {}}
        if c is None:
            entry["skipped"] = "no steady-speed stretch of 20 s or more"
        else:
            for ch, f in c.fits.items():
                item = {"lr_statistic": f.lr_statistic, "threshold": c.threshold(ch), "used": ch in c.used_channels,
                        "multipliers": f.multipliers(), "std_log": dict(zip(f.keys, f.std_error.tolist())),
                        "duration_s": f.duration_s}
                others = [e for r2, e in estimates.get(ch, []) if r2 != rid]
                mine = [e for r2, e in estimates.get(ch, []) if r2 == rid]
                if others and mine:
                    item["consistency"] = cal.consistency(mine[0], cal.pool(others), alpha).to_dict()
                entry["channels"][ch] = item
        runs_out.append(entry)
    if reference is not None:
        spectra = {ch: cal.merge_spectra(parts) for ch, parts in ref_parts.items() if parts}
        if not spectra:
            raise ValueError("no steady-speed stretch of the runs is covered by the reference")
        final = cal.calibrate_reference(spectra, preset, alpha=alpha)
    else:
        if not pooled:
            raise ValueError("no log has a steady-speed stretch of 20 s or more to calibrate on")
        final = cal.pooled_calibration(preset, pooled, alpha=alpha)
    record = {
        "kind": "trackscope-calibration", "version": 1, "source": final.source, "preset": preset.name,
        "sensor_x_m": sensor, "calibration": final.to_dict(),
        "priors": {ch: final.prior(ch).to_dict() for ch in final.fits
                   if np.all(np.isfinite(final.fits[ch].covariance))},
        "runs": runs_out, "warnings": warnings,
    }
    contradicting = [r["run_id"] for r in runs_out
                     if any(ch.get("consistency", {}).get("contradicts") for ch in r["channels"].values())]
    record["contradicting_runs"] = contradicting
    return record
