"""The one analysis function: run log -> chainage-referenced track geometry and section results.

:func:`analyze_run` is called by the command line (``trackscope analyze``), the service's worker and the
nightly re-analysis alike, so that a run gives the same result whichever way it was analysed.

Data flow (one direction only)::

    log v1 --ingest.prepare_run--> pieces (uniform 100 Hz, vehicle axes, speed, distance)
          --ingest.placement.place_run--> chainage per sample (when a line is given)
          --ingest.curves.remove_curving--> lateral channel without the quasi-static curving response
          --estimation.estimator.estimate_channel--> band-limited profiles on the 0.25 m distance grid
          --track.*--> versines, PSD and FRA class, 200 m SD, exceedances, reference scores
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Callable

import numpy as np
import pandas as pd

from trackscope import ALGORITHM_VERSION
from trackscope.channels import run_channels
from trackscope.estimation.estimator import ChannelEstimate, EstimatorOptions, estimate_channel
from trackscope.estimation.params import VehicleParams, load_vehicle
from trackscope.ingest.curves import remove_curving
from trackscope.ingest.limits import LOG_LIMITS, ReadLimits
from trackscope.ingest.placement import Placement, place_run
from trackscope.ingest.prepare import Piece, prepare_run
from trackscope.ingest.reference import Reference, align_to_reference, score_against_reference
from trackscope.results import PROFILE_COLUMNS, Exceedance, SectionResult, profile_to_csv
from trackscope.track.line import Line
from trackscope.track.psd import profile_psd
from trackscope.track.runs import finite_runs
from trackscope.track.stats import segment_sd
from trackscope.track.versine import versine
from trackscope.vehicle_calibration import calibration_step

GRID_M = 0.25
CHANNELS = ("vertical", "lateral")

ProgressFn = Callable[[str, float], None]


@dataclass(frozen=True)
class AnalysisOptions:
    """Options of one analysis; their values enter the nightly job's input hash.

    Attributes
    ----------
    formulation : str
        ``"a"`` (default), ``"b"`` or ``"conventional"``.
    model : str
        ``"4dof"`` (default) or ``"6dof"``.
    band_m : tuple of float
        Analysed wavelength band, m (spec default 6-60 m).
    vehicle : str or dict or None
        Overrides the metadata's vehicle (preset name or parameter object).
    method : str
        ``"fast"`` (steady-state filter and smoother) or ``"reference"`` (filterpy).
    fs_hz : float
        Uniform sample rate the log is resampled to, Hz.
    edge_trim_m : float
        Estimates within this distance of the start or end of every analysed stretch (run ends,
        stops, gaps) are left empty: the smoother's and the band-pass's start-up transients put
        errors of several mm there (measured up to 15 mm in the first 20 m), which would otherwise
        show as false exceedances.
    calibrate : bool
        Calibrate the vehicle from the run's own measurements and use the calibration whenever the
        data contradict the named preset (likelihood-ratio test; docs/calibration.md). Default on.
    calibration : dict or None
        A stored calibration of this vehicle (``{"mode": "pinned", "vehicle": ...}`` or
        ``{"mode": "prior", "priors": ...}``, see :mod:`trackscope.vehicle_calibration`).
    """

    formulation: str = "a"
    model: str = "4dof"
    band_m: tuple[float, float] = (6.0, 60.0)
    vehicle: Any = None
    method: str = "fast"
    fs_hz: float = 100.0
    edge_trim_m: float = 30.0
    calibrate: bool = True
    calibration: Any = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "calibrate": self.calibrate,
            "calibration": self.calibration,
            "formulation": self.formulation,
            "model": self.model,
            "band_m": list(self.band_m),
            "vehicle": self.vehicle,
            "method": self.method,
            "fs_hz": self.fs_hz,
            "edge_trim_m": self.edge_trim_m,
        }


@dataclass
class AnalysisResult:
    """Everything one analysis produces (see docs/ARCHITECTURE.md)."""

    profile: pd.DataFrame
    referenced: bool
    sections: list[SectionResult] = field(default_factory=list)
    exceedances: list[Exceedance] = field(default_factory=list)
    psd: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    #: issue 12: measure-set and ride-quality channels on the profile's grid (trackscope.channels)
    channels: pd.DataFrame | None = None
    measures: dict[str, Any] = field(default_factory=dict)
    ride_exceedances: list[Any] = field(default_factory=list)

    def profile_csv(self) -> str:
        """The profile in the spec's section-3 CSV format (empty cells where not analysed)."""
        return profile_to_csv(self.profile)


class _Stopwatch:
    def __init__(self, progress: ProgressFn | None):
        self.timings: dict[str, float] = {}
        self._progress = progress
        self._stage: str | None = None
        self._t0 = 0.0

    def stage(self, name: str) -> None:
        self._close()
        self._stage, self._t0 = name, time.perf_counter()
        self.report(0.0)

    def report(self, fraction: float) -> None:
        if self._progress is not None and self._stage is not None:
            self._progress(self._stage, float(min(max(fraction, 0.0), 1.0)))

    def _close(self) -> None:
        if self._stage is not None:
            self.timings[self._stage] = self.timings.get(self._stage, 0.0) + time.perf_counter() - self._t0
            self.report(1.0)

    def done(self) -> dict[str, float]:
        self._close()
        self._stage = None
        return self.timings


@dataclass(frozen=True)
class RunSetup:
    """What the analysis of one run takes from its metadata and options (:func:`run_setup`).

    Attributes
    ----------
    vehicle : VehicleParams
        The vehicle model's parameters (options' vehicle, else the metadata's, else the default
        preset).
    sensor_on : str
        Body carrying the sensor (``"car_body"``, ``"front_bogie"``, ``"rear_bogie"``).
    sensor_x_m : float or None
        Sensor position forward of the car-body centre as given in the metadata, m.
    lever_m : float
        Sensor position forward of the car-body centre used for placement and curving, m (spec
        section 2: default above the front bogie, ``l_c``).
    direction : str or None
        Running direction from the metadata (``"up"`` / ``"down"``).
    from_station, to_station : str or None
    estimator : EstimatorOptions
    """

    vehicle: VehicleParams
    sensor_on: str
    sensor_x_m: float | None
    lever_m: float
    direction: str | None
    from_station: str | None
    to_station: str | None
    estimator: EstimatorOptions


def run_setup(metadata: dict[str, Any], options: AnalysisOptions) -> RunSetup:
    """The vehicle, sensor and estimator options of one run.

    Parameters
    ----------
    metadata : dict
        Run metadata (spec section 2).
    options : AnalysisOptions

    Returns
    -------
    RunSetup
    """
    vehicle = load_vehicle(options.vehicle or metadata.get("vehicle") or "narrow-gauge-local")
    sensor_meta = metadata.get("sensor") or {}
    sensor_x_m = sensor_meta.get("x_m")
    return RunSetup(
        vehicle=vehicle,
        sensor_on=sensor_meta.get("on", "car_body"),
        sensor_x_m=sensor_x_m,
        lever_m=float(sensor_x_m) if sensor_x_m is not None else float(vehicle.half_car_body_base_m),
        direction=metadata.get("direction"),
        from_station=metadata.get("from_station"),
        to_station=metadata.get("to_station"),
        estimator=EstimatorOptions(formulation=options.formulation, model=options.model,
                                   band_m=tuple(options.band_m), method=options.method),
    )


@dataclass
class PieceAnalysis:
    """One piece of a run after placement and estimation.

    Attributes
    ----------
    piece : Piece
    estimates : dict of str to ChannelEstimate
        ``"vertical"`` and ``"lateral"``, edge-trimmed.
    chainage_m : ndarray (n,) or None
        Line chainage of every sample; None when not placed (analysed on travelled distance).
    placement : Placement or None
    curving : dict
        ``remove_curving``'s info for this piece.
    """

    piece: Piece
    estimates: dict[str, ChannelEstimate]
    chainage_m: np.ndarray | None
    placement: Placement | None = None
    curving: dict[str, Any] = field(default_factory=dict)


def place_piece(piece: Piece, line: Line, reference: Reference | None, setup: RunSetup,
                direction: str | None) -> tuple[Placement, np.ndarray | None]:
    """Place one piece on the line's chainage.

    Returns
    -------
    placement : Placement
    chainage_m : ndarray (n,) or None
        None when less than half the piece was placed (no usable GNSS and no station to start
        from): it is analysed on travelled distance instead of an invented chainage; the
        placement's warning says why.
    """
    placement = place_run(
        piece.t_s,
        piece.distance_m,
        piece.lat_deg,
        piece.lon_deg,
        piece.gyro_rps[:, 2],
        piece.speed_mps,
        line,
        direction,
        from_station=setup.from_station,
        to_station=setup.to_station,
        reference_curvature=_reference_curvature(reference),
        # The yaw gyro sees the curvature averaged over the bogie base around the body
        # centre, which lies sensor_x_m behind the GNSS antenna (the phone).
        sensor_x_m=setup.lever_m,
        half_base_m=setup.vehicle.half_car_body_base_m,
        distance_sigma_m=piece.distance_sigma_m,
    )
    chainage = np.asarray(placement.chainage_m, dtype=float)
    if np.isfinite(chainage).mean() < 0.5:
        return placement, None
    return placement, chainage


def estimation_inputs(piece: Piece, chainage_m, line: Line | None, direction: str | None,
                      setup: RunSetup) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], dict[str, Any]]:
    """The estimator's measurements of one piece, with the quasi-static curving response removed.

    Returns
    -------
    channels : dict
        ``{"vertical": (acc_mps2, pitch_rate_rps), "lateral": (acc_mps2, yaw_rate_rps)}``.
    curving : dict
        ``remove_curving``'s info.
    """
    acc_vert = piece.acc_mps2[:, 2]
    pitch_rate = piece.gyro_rps[:, 1]
    acc_lat, yaw_rate, curving = remove_curving(
        piece.acc_mps2[:, 0],
        piece.gyro_rps[:, 2],
        piece.gyro_rps[:, 0],
        piece.speed_mps,
        chainage_m=chainage_m,
        line=line,
        direction=direction or "up",
        vehicle=setup.vehicle,
        fs_hz=piece.fs_hz,
        t_s=piece.t_s,
        sensor_x_m=setup.lever_m,
        acc_vertical_mps2=acc_vert,
        pitch_rate_rps=pitch_rate,
    )
    # The body's roll with the cant leaks into the vertical accelerometer and the pitch gyro;
    # the curving model returns both channels with that coupling taken out.
    acc_vert = np.asarray(curving.get("acc_vertical_mps2", acc_vert), dtype=float)
    pitch_rate = np.asarray(curving.get("pitch_rate_rps", pitch_rate), dtype=float)
    return {"vertical": (acc_vert, pitch_rate), "lateral": (acc_lat, yaw_rate)}, curving


def estimate_piece(piece: Piece, channels: dict[str, tuple[np.ndarray, np.ndarray]], setup: RunSetup,
                   edge_trim_m: float, report: Callable[[float], None] | None = None
                   ) -> dict[str, ChannelEstimate]:
    """Both channels' profile estimates of one piece, with the stretch ends blanked.

    Parameters
    ----------
    piece : Piece
    channels : dict
        As returned by :func:`estimation_inputs`.
    setup : RunSetup
    edge_trim_m : float
        Length blanked at both ends of every analysed stretch, m (:func:`trim_edges`).
    report : callable(fraction), optional
        Called after each channel with the fraction of this piece done.
    """
    # One channel after the other. Two threads were measured (2026-12-17, idle machine): the hour took
    # 0.1 s less of 2.1 s, with a peak memory of ~630 MB instead of ~440 MB; not worth it.
    est = {}
    for k, channel in enumerate(CHANNELS):
        acc, rate = channels[channel]
        est[channel] = estimate_channel(
            channel,
            piece.t_s,
            acc,
            rate,
            piece.speed_mps,
            piece.distance_m,
            setup.vehicle,
            sensor_on=setup.sensor_on,
            sensor_x_m=setup.sensor_x_m,
            options=setup.estimator,
        )
        if report is not None:
            report((k + 1) / len(CHANNELS))
    for channel_est in est.values():
        channel_est.profile_mm = trim_edges(channel_est.profile_mm, setup.estimator.grid_m, edge_trim_m)
    return est


def analyze_run(
    log: str | Path | bytes | BinaryIO,
    metadata: dict[str, Any] | None = None,
    *,
    line: Line | None = None,
    reference: Reference | None = None,
    options: AnalysisOptions | None = None,
    progress: ProgressFn | None = None,
    limits: ReadLimits = LOG_LIMITS,
) -> AnalysisResult:
    """Analyse one run log into track geometry.

    Parameters
    ----------
    log : path, bytes or binary file
        Run log v1 (plain or gzip CSV).
    metadata : dict, optional
        Run metadata (spec section 2). When ``log`` is a path and ``metadata`` is None, the sidecar
        ``.json`` with the same base name is read by the caller
        (:func:`trackscope.ingest.metadata.read_sidecar`).
    line : Line, optional
        Line definition; when given the run is placed on its chainage and split into sections.
    reference : Reference, optional
        Track-recording-car reference of the same line, used for scores (and as curvature source).
    options : AnalysisOptions, optional
    progress : callable(stage, fraction), optional
        Called with stages ``parse``, ``orient``, ``distance``, ``filter``, ``sections``.
    limits : ReadLimits, optional
        Caps on the log's decompressed text and rows while it is read (docs/ingest.md); they
        bound memory and never change a result.

    Returns
    -------
    AnalysisResult

    Raises
    ------
    trackscope.ingest.reader.LogError
        The log is invalid (a one-line human-readable message).

    Notes
    -----
    The steps: ``prepare_run`` (ingest), :func:`run_setup`, per piece :func:`place_piece`,
    :func:`estimation_inputs` and :func:`estimate_piece`, then :func:`profile_from_pieces` and
    :func:`evaluate_profile`.
    """
    options = options or AnalysisOptions()
    metadata = dict(metadata or {})
    watch = _Stopwatch(progress)
    warnings: list[str] = []

    # parse, orient and distance are ingest's stages; it reports them through the same callback.
    def ingest_progress(stage: str, fraction: float) -> None:
        if stage != watch._stage:
            watch.stage(stage)
        watch.report(fraction)

    watch.stage("parse")
    prepared = prepare_run(log, metadata, fs_hz=options.fs_hz, progress=ingest_progress, limits=limits)
    warnings.extend(prepared.warnings)
    setup = run_setup(metadata, options)

    watch.stage("filter")
    direction = setup.direction
    pieces: list[PieceAnalysis] = []
    unplaced = False
    n_pieces = len(prepared.pieces)
    inputs = []
    for piece in prepared.pieces:
        placement, chainage = None, None
        if line is not None:
            placement, chainage = place_piece(piece, line, reference, setup, direction)
            warnings.extend(placement.warnings)
            if chainage is None:
                unplaced = True
            else:
                direction = placement.direction or direction
        channels, curving = estimation_inputs(piece, chainage, line, direction, setup)
        inputs.append((piece, chainage, placement, channels, curving))
    # the vehicle that ran, when its own data contradict the named preset (docs/calibration.md)
    setup, calibration, calibration_warnings = calibration_step(inputs, setup, options)
    warnings.extend(calibration_warnings)
    for i, (piece, chainage, placement, channels, curving) in enumerate(inputs):
        est = estimate_piece(piece, channels, setup, options.edge_trim_m,
                             report=lambda f, i=i: watch.report((i + f) / max(n_pieces, 1)))
        pieces.append(PieceAnalysis(piece, est, chainage, placement, curving))

    watch.stage("sections")
    placed = line is not None and not unplaced
    if line is not None and unplaced:
        warnings.append(f"the run could not be placed on line {line.code}: "
                        "results are on travelled distance, without sections")
    profile, alignment_info, scores_as_placed = profile_from_pieces(pieces, placed=placed, direction=direction,
                                                                    line=line, reference=reference)
    referenced = placed and len(profile) > 0
    if not np.isfinite(profile["vertical_mm"].to_numpy()).any():
        warnings.append(
            f"nothing analysed: the train never ran fast enough long enough "
            f"(at least {setup.estimator.min_speed_mps * 3.6:.0f} km/h over a few hundred metres is needed)"
        )
    result = AnalysisResult(profile=profile, referenced=referenced, warnings=warnings)
    evaluate_profile(result, pieces, line, reference, options.band_m, direction=direction)
    result.summary = {
        "algorithm_version": ALGORITHM_VERSION,
        "options": options.to_dict(),
        "vehicle": setup.vehicle.name,
        "calibration": calibration,
        "direction": direction,
        "referenced": referenced,
        "n_pieces": n_pieces,
        "length_m": float(np.nansum(np.isfinite(profile["vertical_mm"].to_numpy())) * GRID_M),
        "ingest": prepared.summary,
        "placement": [p.placement.summary() for p in pieces if p.placement is not None],
        "sd_200m_run": _run_sd(profile),
        "reference_alignment": alignment_info,
        "scores_as_placed": scores_as_placed,
    }
    result.timings_s = watch.done()
    result.summary["timings_s"] = result.timings_s
    return result


def profile_from_pieces(pieces: list[PieceAnalysis], *, placed: bool, direction: str | None,
                        line: Line | None, reference: Reference | None
                        ) -> tuple[pd.DataFrame, dict[str, Any] | None, dict[str, Any] | None]:
    """The run's profile on one 0.25 m grid of chainage (placed) or travelled distance.

    With a reference on a placed run, the chainage is fine-aligned to it (the scores before that
    alignment are returned too).

    Returns
    -------
    profile : pandas.DataFrame
        ``distance_m``, ``speed_kmh``, ``vertical_mm``, ``lateral_mm`` (versines are added by
        :func:`evaluate_profile`).
    alignment : dict or None
        The fine alignment's summary.
    scores_as_placed : dict or None
        Per-section scores against the reference before the fine alignment.
    """
    # chainage of pieces that were placed cannot be mixed with travelled distance of the rest
    pos, speed_kmh, vert, lat = _gather_estimates(pieces, referenced=placed, direction=direction)
    alignment_info = None
    scores_as_placed = None
    if placed and reference is not None and len(pos):
        scores_as_placed = _scores(_grid_profile(pos, speed_kmh, vert, lat), line, reference)
        pos, alignment_info = _fine_align(pos, vert, reference)
    return _grid_profile(pos, speed_kmh, vert, lat), alignment_info, scores_as_placed


def evaluate_profile(result: AnalysisResult, pieces: list[PieceAnalysis], line: Line | None,
                     reference: Reference | None, band_m, *, direction: str | None = None) -> None:
    """Versines, PSD, exceedances and (when referenced) section results of ``result.profile``, in place.

    Parameters
    ----------
    result : AnalysisResult
        Its ``profile`` gets the versine columns; ``psd``, ``exceedances`` and ``sections`` are
        set, with the measure set's channels and ride quality (``channels``, ``measures``,
        ``ride_exceedances``).  ``result.referenced`` says whether the profile is on the line's chainage.
    pieces : list of PieceAnalysis
        The run's pieces (their accelerations give the ride-quality channel).
    line : Line or None
        The run's line: its tolerance table applies even to a run that could not be placed; its
        curves and sections only to a referenced profile.
    reference : Reference or None
    band_m : (float, float)
    direction : {"up", "down"} or None
        A down run's lateral ride acceleration is flipped into the line's up frame.
    """
    profile = result.profile
    _add_versines(profile)
    result.psd = _run_psd(profile, band_m)
    tables = _tolerance_tables(line)
    extra = run_channels(pieces, profile, line=line, table=tables[0] if tables else None,
                         referenced=result.referenced, direction=direction, band_m=band_m, grid_m=GRID_M)
    result.exceedances, result.channels, result.measures = extra.exceedances, extra.frame, extra.summary()
    result.ride_exceedances = extra.ride_exceedances
    if result.referenced:
        result.sections = _section_results(profile, line, reference, result.exceedances, band_m)


def trim_edges(values: np.ndarray, grid_m: float, edge_m: float) -> np.ndarray:
    """Blank ``edge_m`` at both ends of every finite stretch of a gridded series.

    Parameters
    ----------
    values : ndarray, shape (k,)
        Values on a uniform grid of spacing ``grid_m`` (m); NaN separates stretches.
    grid_m, edge_m : float
        Grid spacing and length to blank at each stretch end, m.

    Returns
    -------
    ndarray, shape (k,)
        A copy with the stretch ends set to NaN.
    """
    out = np.array(values, dtype=float, copy=True)
    n_edge = int(round(edge_m / grid_m))
    if n_edge <= 0 or out.size == 0:
        return out
    for a, b in finite_runs(out):
        out[a: min(a + n_edge, b)] = np.nan
        out[max(b - n_edge, a): b] = np.nan
    return out


# --------------------------------------------------------------------------------------------
# assembly helpers


def _reference_curvature(reference: Reference | None):
    if reference is None or "curvature_1pm" not in reference.channels:
        return None
    return (np.asarray(reference.chainage_m, float), np.asarray(reference.channels["curvature_1pm"], float))


def _gather_estimates(pieces: list[PieceAnalysis], *, referenced: bool, direction: str | None):
    """Concatenate the per-piece channel estimates, ordered by position (chainage or distance).

    Returns
    -------
    pos, speed_kmh, vertical_mm, lateral_mm : ndarray, shape (k,)
        Empty arrays when nothing was estimated.
    """
    rows_pos, rows_speed, rows_v, rows_l = [], [], [], []
    for pa in pieces:
        piece, chainage = pa.piece, pa.chainage_m
        ev, el = pa.estimates["vertical"], pa.estimates["lateral"]
        pos = np.asarray(ev.distance_m, float)
        lat = np.interp(pos, el.distance_m, el.profile_mm, left=np.nan, right=np.nan)
        speed_mps = np.interp(pos, piece.distance_m, piece.speed_mps, left=np.nan, right=np.nan)
        if referenced and chainage is not None:
            # Map the sensor's travelled distance to chainage through the per-sample placement.
            pos = np.interp(pos, piece.distance_m, chainage)
            if direction == "down":
                # Stored in the line's 'up' frame: lateral + is to the right looking towards increasing
                # chainage, which is the left of a down train's running direction.
                lat = -lat
        rows_pos.append(pos)
        rows_speed.append(speed_mps * 3.6)
        rows_v.append(np.asarray(ev.profile_mm, float))
        rows_l.append(lat)
    if not rows_pos:
        empty = np.array([], float)
        return empty, empty, empty, empty
    pos = np.concatenate(rows_pos)
    keep = np.isfinite(pos)  # a sample the placement could not put on the chainage is dropped
    order = np.flatnonzero(keep)[np.argsort(pos[keep], kind="stable")]
    return (pos[order], np.concatenate(rows_speed)[order], np.concatenate(rows_v)[order],
            np.concatenate(rows_l)[order])


def _grid_profile(pos, speed_kmh, vert, lat) -> pd.DataFrame:
    """Put ordered estimates on one 0.25 m grid; stretches without estimates stay empty (NaN)."""
    if len(pos) == 0:
        return pd.DataFrame({c: np.array([], float) for c in PROFILE_COLUMNS})
    start = np.floor(pos[0] / GRID_M) * GRID_M
    grid = start + GRID_M * np.arange(int(np.floor((pos[-1] - start) / GRID_M)) + 1)

    def on_grid(values: np.ndarray) -> np.ndarray:
        # Interpolate finite stretches only, so stops (NaN) stay empty rather than being bridged.
        out = np.interp(grid, pos, np.where(np.isfinite(values), values, 0.0))
        finite = np.interp(grid, pos, np.isfinite(values).astype(float)) > 0.999
        gap = np.interp(grid, pos[1:], np.diff(pos), left=np.inf, right=np.inf)
        out[~finite | (gap > 4 * GRID_M)] = np.nan
        return out

    return pd.DataFrame(
        {
            "distance_m": grid,
            "speed_kmh": on_grid(speed_kmh),
            "vertical_mm": on_grid(vert),
            "lateral_mm": on_grid(lat),
        }
    )


def _fine_align(pos, vert, reference) -> tuple[np.ndarray, dict[str, Any]]:
    """Correct the placed chainage by cross-correlating the vertical estimate with the reference.

    Placement (GNSS + curvature) leaves errors of decimetres to a few metres, a large phase error at
    the 6 m band edge. Where a recording-car reference exists its waveform fixes the position, as a
    recording car's own runs are synchronised; the shift is bounded (a few metres per 300 m window)
    and reported, and it is a positional correction only: no spectral phase is borrowed.
    """
    finite = np.isfinite(pos)
    corrected, info = align_to_reference(pos[finite], vert[finite], reference, "vertical")
    out = pos.copy()
    out[finite] = corrected
    order_ok = bool(np.all(np.diff(out[finite]) >= 0))
    if not order_ok:
        # A correction that would fold the chainage back is not a position correction: keep placement.
        return pos, {**_json_info(info), "applied": False}
    return out, {**_json_info(info), "applied": info.get("n_used", 0) > 0}


def _json_info(info: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in info.items() if k != "windows"} | {"n_windows": len(info.get("windows", []))}


def _add_versines(profile: pd.DataFrame) -> None:
    for ch in CHANNELS:
        profile[f"{ch}_versine_mm"] = versine(profile[f"{ch}_mm"].to_numpy(), GRID_M, 10.0)


def _run_psd(profile: pd.DataFrame, band_m) -> dict[str, Any]:
    out = {}
    for ch in CHANNELS:
        values = profile[f"{ch}_mm"].to_numpy()
        if np.isfinite(values).sum() * GRID_M < 2 * band_m[1]:
            out[ch] = None
            continue
        out[ch] = profile_psd(values, GRID_M, band_m=tuple(band_m), kind=ch)
    return out


def _run_sd(profile: pd.DataFrame) -> dict[str, Any]:
    out = {}
    for ch in CHANNELS:
        segs = segment_sd(profile["distance_m"].to_numpy(), profile[f"{ch}_mm"].to_numpy(), 200.0)
        sds = [s["sd"] for s in segs if s.get("sd") is not None and np.isfinite(s["sd"])]
        out[f"{ch}_max_sd_mm"] = float(max(sds)) if sds else None
        out[f"{ch}_mean_sd_mm"] = float(np.mean(sds)) if sds else None
    return out


def _tolerance_tables(line: Any) -> list[Any]:
    """The line's tolerance table as a one-element list (empty without a line or a table)."""
    table = line.tolerance_table() if line is not None else None
    return [table] if table is not None else []


def _section_results(profile, line, reference, exceedances, band_m) -> list[SectionResult]:
    pos = profile["distance_m"].to_numpy()
    results = []
    level_rank = _level_ranks(_tolerance_tables(line))
    for code, from_code, to_code, start_m, end_m in line.sections():
        mask = (pos >= start_m) & (pos < end_m)
        if not mask.any():
            continue
        sec = SectionResult(code=code, from_station=from_code, to_station=to_code, start_m=start_m, end_m=end_m)
        valid = mask & np.isfinite(profile["vertical_mm"].to_numpy())
        sec.covered_m = float(valid.sum() * GRID_M)
        if sec.covered_m == 0.0:
            continue
        seg_v = segment_sd(pos[mask], profile["vertical_mm"].to_numpy()[mask], 200.0, start_m=start_m)
        seg_l = segment_sd(pos[mask], profile["lateral_mm"].to_numpy()[mask], 200.0, start_m=start_m)
        sec.sd_200m = [
            {
                "start_m": sv["start_m"],
                "end_m": sv["end_m"],
                "vertical_sd_mm": _finite_or_none(sv["sd"]),
                "lateral_sd_mm": _finite_or_none(sl["sd"]),
            }
            for sv, sl in zip(seg_v, seg_l)
        ]
        for ch in CHANNELS:
            values = profile[f"{ch}_mm"].to_numpy()[mask]
            vers = profile[f"{ch}_versine_mm"].to_numpy()[mask]
            sec.max_abs_versine_mm[ch] = _finite_or_none(np.nanmax(np.abs(vers)) if np.isfinite(vers).any() else None)
            if np.isfinite(values).sum() * GRID_M >= 2 * band_m[1]:
                sec.psd[ch] = profile_psd(values, GRID_M, band_m=tuple(band_m), kind=ch)
                sec.fra_class[ch] = sec.psd[ch].get("fra_class")
            else:
                sec.psd[ch] = None
                sec.fra_class[ch] = None
        sec.exceedances = [e for e in exceedances if start_m <= e.peak_m < end_m]
        if sec.exceedances:
            sec.worst_level = max(sec.exceedances, key=lambda e: level_rank.get(e.level, 0)).level
        if reference is not None:
                    sec.scores = {
                ch: score_against_reference(pos, profile[f"{ch}_mm"].to_numpy(), reference, ch, start_m, end_m)
                for ch in CHANNELS
            }
        results.append(sec)
    return results


def _scores(profile: pd.DataFrame, line, reference) -> dict[str, Any]:
    """Per-section scores against the reference for a profile on chainage (before fine alignment)."""
    pos = profile["distance_m"].to_numpy()
    out = {}
    for code, _a, _b, start_m, end_m in line.sections():
        if ((pos >= start_m) & (pos < end_m)).any():
            out[code] = {
                ch: score_against_reference(pos, profile[f"{ch}_mm"].to_numpy(), reference, ch, start_m, end_m)
                for ch in CHANNELS
            }
    return out


def _level_ranks(tables) -> dict[str, int]:
    """Severity rank of every level name (1 = least severe), from each table's ``level_order``."""
    ranks: dict[str, int] = {}
    for table in tables:
        for lvl in table.levels:
            ranks[lvl.name] = max(ranks.get(lvl.name, 0), table.rank(lvl.name) + 1)
    return ranks


def _finite_or_none(x) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None
