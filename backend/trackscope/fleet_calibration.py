"""Calibration of one vehicle from several run logs (``trackscope calibrate``; issue 14).

Above the pipeline: each log is prepared, placed and cleared of its curving response by the
pipeline's own steps, calibrated alone (:func:`trackscope.vehicle_calibration.calibrate_pieces`),
and the runs are pooled (output-only) or fitted together against a recording-car reference.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from trackscope import pipeline
from trackscope.estimation import calibration as cal
from trackscope.vehicle_calibration import calibrate_pieces, piece_signals

__all__ = ["run_signals", "calibrate_logs"]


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
