"""From a log file to analysis-ready pieces: the one ingest entry the pipeline uses.

``prepare_run`` reads and validates the log (raising :class:`LogError` on the first
error), drops repeated timestamps, splits the run at time gaps of at least
:data:`~trackscope.ingest.validation.GAP_SPLIT_S`, resamples every piece onto a uniform
grid (linear interpolation after an anti-alias low-pass when the log is faster
than the grid), estimates the device orientation, rotates to vehicle axes and
fuses the GNSS speed with the longitudinal acceleration into speed and distance.

Distance across a gap: the gap carries no sensor data and is never filled in the
pieces. A gap shorter than 10 s (or without position fixes at both edges) is carried by
the Kalman smoother in :mod:`~trackscope.ingest.kinematics` from the GNSS speeds on both
sides; a longer one with fixes at both edges is bridged by the great-circle distance
between those fixes. Either way it is a placement with a larger uncertainty, and
``distance_m`` is continuous across pieces.

After the tilt, the device's heading about the vertical is checked against the GNSS speed
changes (:func:`~trackscope.ingest.orientation.estimate_yaw_offset`), the GNSS speed latency
is estimated (:func:`~trackscope.ingest.kinematics.estimate_gnss_lag`), and the fusion is
repeated with the measured GNSS scatter when the receiver is noisier than assumed.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any, BinaryIO, Callable

import numpy as np
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

from trackscope.ingest.kinematics import (
    GNSS_SIGMA_MPS,
    Kinematics,
    estimate_gnss_lag,
    fuse_speed_distance,
    speed_from_positions,
)
from trackscope.ingest.orientation import (
    MIN_YAW_OFFSET_DEG,
    Orientation,
    estimate_orientation,
    estimate_yaw_offset,
    to_vehicle_axes,
    with_yaw_offset,
)
from trackscope.ingest.limits import LOG_LIMITS, ReadLimits
from trackscope.ingest.reader import ACC_COLUMNS, GYRO_COLUMNS, LogError, RawLog
from trackscope.ingest.validation import ValidationReport, gnss_rows, load_and_validate, split_at_gaps
from trackscope.track.earth import G0_MPS2, haversine_m

#: Pieces shorter than this are dropped (too short to analyse), s.
MIN_PIECE_S = 2.0
#: Positions are interpolated between fixes at most this far apart, s.
MAX_FIX_INTERP_S = 10.0
#: Quiet (stationary) 1-s block: per-axis std of the vehicle-axis acceleration, m/s^2.
STATIONARY_STD_MPS2 = 0.01 * G0_MPS2

ProgressFn = Callable[[str, float], None]


@dataclass
class Piece:
    """One continuous, uniformly sampled stretch of a run.

    Attributes
    ----------
    t_s : numpy.ndarray, shape (n,)
        Time since the log's first sample, s (uniform step ``1 / fs_hz``).
    fs_hz : float
        Sample rate, Hz.
    acc_mps2 : numpy.ndarray, shape (n, 3)
        Kinematic acceleration in vehicle axes ``[lateral (right +), longitudinal
        (forward +), vertical (up +)]``, m/s^2.
    gyro_rps : numpy.ndarray, shape (n, 3)
        ``[roll (right side down +), pitch (nose up +), yaw (nose right +)]``, rad/s.
    speed_mps : numpy.ndarray, shape (n,)
        Fused speed, m/s (finite, >= 0).
    distance_m : numpy.ndarray, shape (n,)
        Distance travelled by the sensor since the log's first sample, m
        (non-decreasing, continuous across pieces).
    distance_sigma_m : numpy.ndarray, shape (n,)
        Standard deviation of ``distance_m``, m.
    moving : numpy.ndarray of bool, shape (n,)
        Train moving (speed >= 0.5 m/s) and speed trustworthy.
    lat_deg, lon_deg : numpy.ndarray, shape (n,)
        GNSS position interpolated between fixes at most 10 s apart; NaN elsewhere.
    speed_sigma_mps : numpy.ndarray, shape (n,)
        Standard deviation of ``speed_mps``, m/s.
    speed_valid : numpy.ndarray of bool, shape (n,)
        False deep inside GNSS outages longer than 60 s.
    line_first, line_last : int
        Log lines of the first and last raw sample in the piece.
    """

    t_s: np.ndarray
    fs_hz: float
    acc_mps2: np.ndarray
    gyro_rps: np.ndarray
    speed_mps: np.ndarray
    distance_m: np.ndarray
    distance_sigma_m: np.ndarray
    moving: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    speed_sigma_mps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    speed_valid: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    line_first: int = 0
    line_last: int = 0

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t_s.size)

    @property
    def duration_s(self) -> float:
        """Time covered, s."""
        return float(self.t_s[-1] - self.t_s[0]) if self.t_s.size else 0.0


@dataclass
class PreparedRun:
    """A validated, oriented run split into pieces.

    Attributes
    ----------
    pieces : list of Piece
    orientation : Orientation
    report : ValidationReport
    warnings : list of str
        Validation, orientation and speed-fusion warnings, in that order.
    summary : dict
        JSON-able figures (tilt, sample rates, distance and its uncertainty, stops,
        GNSS outages, timings).
    kinematics : Kinematics or None
        The fused speed/distance over all pieces (concatenated).
    """

    pieces: list[Piece]
    orientation: Orientation
    report: ValidationReport
    warnings: list[str] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    kinematics: Kinematics | None = None


def _resample(t: np.ndarray, x: np.ndarray, t_grid: np.ndarray, fs_in: float, fs_out: float) -> np.ndarray:
    """Columns of ``x`` (n, k) sampled at ``t`` -> ``t_grid``; anti-alias low-pass if downsampling."""
    x = np.asarray(x, dtype=np.float64)
    if fs_in > 1.2 * fs_out:
        sos = scipy.signal.butter(6, 0.45 * fs_out, fs=fs_in, output="sos")
        if x.shape[0] > 3 * 6 * 2 + 1:
            x = scipy.signal.sosfiltfilt(sos, x, axis=0)
    return np.column_stack([np.interp(t_grid, t, x[:, j]) for j in range(x.shape[1])])


def _interp_positions(t_grid: np.ndarray, t_fix: np.ndarray, lat: np.ndarray, lon: np.ndarray):
    lat_i = np.full(t_grid.size, np.nan)
    lon_i = np.full(t_grid.size, np.nan)
    if t_fix.size == 0:
        return lat_i, lon_i
    if t_fix.size == 1:
        near = np.abs(t_grid - t_fix[0]) <= 0.5
        lat_i[near], lon_i[near] = lat[0], lon[0]
        return lat_i, lon_i
    j = np.searchsorted(t_fix, t_grid)
    inside = (j > 0) & (j < t_fix.size)
    jj = np.clip(j, 1, t_fix.size - 1)
    span = t_fix[jj] - t_fix[jj - 1]
    ok = inside & (span <= MAX_FIX_INTERP_S)
    ok |= np.isin(t_grid, t_fix)
    lat_i[ok] = np.interp(t_grid[ok], t_fix, lat)
    lon_i[ok] = np.interp(t_grid[ok], t_fix, lon)
    return lat_i, lon_i


#: A quiet block whose mean longitudinal acceleration departs from that of the other quiet blocks by
#: more than this is a smooth start or stop, not a standstill, m/s^2. (Compared with the other quiet
#: blocks rather than with zero, so that a gradient's share of gravity does not count as motion.)
STATIONARY_MAX_LONG_ACC_MPS2 = 0.2


def _stationary(acc_mps2: np.ndarray, bounds: list[tuple[int, int]], fs_hz: float) -> np.ndarray:
    """Samples in quiet 1-s blocks: every axis std below :data:`STATIONARY_STD_MPS2` and no steady
    longitudinal acceleration (a smooth 0.6 m/s^2 departure has almost no spread, but it moves)."""
    out = np.zeros(acc_mps2.shape[0], dtype=bool)
    block = max(int(round(fs_hz)), 1)
    candidates = []
    for a, b in bounds:
        nb = (b - a) // block
        if nb == 0:
            continue
        blocks = acc_mps2[a: a + nb * block].reshape(nb, block, 3)
        quiet = blocks.std(axis=1).max(axis=1) < STATIONARY_STD_MPS2
        candidates.append((a, nb, quiet, blocks[:, :, 1].mean(axis=1)))
    means = np.concatenate([m[q] for _a, _nb, q, m in candidates]) if candidates else np.array([])
    if means.size == 0:
        return out
    ref = float(np.median(means))
    for a, nb, quiet, mean_long in candidates:
        keep = quiet & (np.abs(mean_long - ref) <= STATIONARY_MAX_LONG_ACC_MPS2)
        out[a: a + nb * block] = np.repeat(keep, block)
    return out


#: Gaps at least this long are bridged with the GNSS positions on both sides (when there), s.
POSITION_BRIDGE_MIN_S = 10.0
#: A bridging fix must lie within this time of the gap's edge, s.
BRIDGE_FIX_MAX_S = 2.0
#: Position noise of one fix, m, and relative chord-vs-path uncertainty of a bridge.
BRIDGE_POSITION_SIGMA_M = 3.0
BRIDGE_RELATIVE_SIGMA = 0.02


#: Re-fuse when the GNSS speed scatter exceeds this multiple of the assumed sigma.
GNSS_SCATTER_REFIT = 1.5


def _gnss_scatter(t, speed_mps, g_t, g_v) -> float | None:
    """Robust scatter (1.4826 MAD) of moving GNSS speed fixes around the fused speed, m/s."""
    inside = (g_t >= t[0]) & (g_t <= t[-1]) & (g_v > 1.0)
    if np.count_nonzero(inside) < 20:
        return None
    r = g_v[inside] - np.interp(g_t[inside], t, speed_mps)
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


def _fuse_with_position_bridges(t, acc_lon, g_t, g_v, g_sigma, stationary, bounds, t_pos, lat, lon):
    """Fuse speed/distance; across long gaps with fixes on both sides, place the next pieces by position.

    Short gaps are carried by the GNSS speeds inside one fusion (see kinematics). For a gap of at
    least :data:`POSITION_BRIDGE_MIN_S` with a position fix within :data:`BRIDGE_FIX_MAX_S` of both
    edges, the run is fused in separate groups and the later group is offset by the great-circle
    distance between those two fixes (minus the travel between each fix and its edge). The
    chord is a lower bound of the path on a curve; its uncertainty is taken as
    ``hypot(sqrt(2) * 3 m, 2 % of the chord)``, added in quadrature to the later distances.

    Returns
    -------
    kinematics : Kinematics
        Concatenated over all samples.
    bridges : list of dict
        ``{"t0_s", "t1_s", "gap_s", "chord_m", "sigma_m"}`` per position bridge.
    """
    cuts = []
    for (a0, a1), (b0, _) in zip(bounds[:-1], bounds[1:]):
        ta, tb = t[a1 - 1], t[b0]
        if tb - ta < POSITION_BRIDGE_MIN_S or t_pos.size == 0:
            continue
        ia = np.searchsorted(t_pos, ta, side="right") - 1
        ib = np.searchsorted(t_pos, tb, side="left")
        if ia < 0 or ib >= t_pos.size:
            continue
        if ta - t_pos[ia] <= BRIDGE_FIX_MAX_S and t_pos[ib] - tb <= BRIDGE_FIX_MAX_S:
            cuts.append((a1, int(ia), int(ib)))
    if not cuts:
        return fuse_speed_distance(t, acc_lon, g_t, g_v, gnss_sigma_mps=g_sigma, stationary=stationary), []
    edges = [0] + [c[0] for c in cuts] + [t.size]
    parts = []
    for i0, i1 in zip(edges[:-1], edges[1:]):
        sel = (g_t >= t[i0] - 0.5) & (g_t <= t[i1 - 1] + 0.5)
        parts.append(fuse_speed_distance(t[i0:i1], acc_lon[i0:i1], g_t[sel], g_v[sel],
                                         gnss_sigma_mps=np.asarray(g_sigma)[sel],
                                         stationary=stationary[i0:i1]))
    dist = [parts[0].distance_m]
    sig2 = [parts[0].distance_sigma_m ** 2]
    bridges = []
    for k, (a1, ia, ib) in enumerate(cuts):
        prev, cur = parts[k], parts[k + 1]
        i_prev0, i_cur0 = edges[k], edges[k + 1]
        t_prev, t_cur = t[i_prev0:a1], t[i_cur0:edges[k + 2]]
        chord = float(haversine_m(lat[ia], lon[ia], lat[ib], lon[ib]))
        # travel from the last fix to the end of the earlier group, and from the start of the later one
        after = prev.distance_m[-1] - np.interp(t_pos[ia], t_prev, prev.distance_m)
        before = np.interp(t_pos[ib], t_cur, cur.distance_m)
        jump = max(chord - after - before, 0.0)
        s_bridge = float(np.hypot(np.sqrt(2.0) * BRIDGE_POSITION_SIGMA_M, BRIDGE_RELATIVE_SIGMA * chord))
        offset = dist[-1][-1] + jump
        dist.append(offset + cur.distance_m)
        sig2.append(sig2[-1][-1] + s_bridge ** 2 + cur.distance_sigma_m ** 2)
        bridges.append({"t0_s": float(t_prev[-1]), "t1_s": float(t_cur[0]),
                        "gap_s": float(t_cur[0] - t_prev[-1]), "chord_m": round(chord, 2),
                        "jump_m": round(float(jump), 2), "sigma_m": round(s_bridge, 2)})
    cat = lambda name: np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
    kin = Kinematics(
        speed_mps=cat("speed_mps"), distance_m=np.maximum.accumulate(np.concatenate(dist)),
        distance_sigma_m=np.sqrt(np.concatenate(sig2)), speed_sigma_mps=cat("speed_sigma_mps"),
        moving=cat("moving"), speed_valid=cat("speed_valid"), bias_mps2=cat("bias_mps2"),
        stops=[s_ for p in parts for s_ in p.stops], outages=[o for p in parts for o in p.outages],
        warnings=list(dict.fromkeys(w for p in parts for w in p.warnings)),
    )
    return kin, bridges


def prepare_run(
    source: str | os.PathLike | bytes | BinaryIO,
    metadata: dict | None = None,
    *,
    fs_hz: float = 100.0,
    name: str | None = None,
    progress: ProgressFn | None = None,
    limits: ReadLimits = LOG_LIMITS,
) -> PreparedRun:
    """Read, validate, orient and fuse a log into analysis-ready pieces.

    Parameters
    ----------
    source : str, os.PathLike, bytes or binary file-like
        The log (log v1, plain or gzip); a ``str`` is a path.
    metadata : dict, optional
        Metadata (log-format-v1 section 2); ``sensor.axes`` and
        ``sensor.acc_convention`` are used here.
    fs_hz : float
        Sample rate of the output grid, Hz (50-1000).
    name : str, optional
        Name used in messages.
    progress : callable(stage, fraction), optional
        Called with stages ``"parse"``, ``"orient"``, ``"distance"`` and fractions 0..1.
    limits : ReadLimits, optional
        Caps on the decompressed text and rows (:func:`trackscope.ingest.reader.read_log`).

    Returns
    -------
    PreparedRun

    Raises
    ------
    LogError
        The first validation error, or no piece long enough to analyse.
    """
    timings: dict[str, float] = {}
    t_start = time.perf_counter()

    def tell(stage: str, frac: float) -> None:
        if progress is not None:
            progress(stage, frac)

    if not 50.0 <= float(fs_hz) <= 1000.0:
        raise ValueError(f"fs_hz {fs_hz} outside 50-1000 Hz")
    tell("parse", 0.0)
    raw, report = load_and_validate(source, metadata, name=name, limits=limits)
    timings["parse"] = time.perf_counter() - t_start
    tell("parse", 1.0)
    warnings = list(report.warnings)

    tell("orient", 0.0)
    t0 = time.perf_counter()
    rows = _unique_samples(raw)
    grid = _uniform_pieces(rows, float(report.facts["fs_hz"]), fs_hz, warnings)
    gnss = _gnss_speed_fixes(rows, report.facts.get("speed_source") or "speed_mps")
    sensor = (metadata or {}).get("sensor") if isinstance(metadata, dict) else None
    orientation, acc_v, gyro_v = _orient(grid, gnss, fs_hz, sensor, warnings)
    timings["orient"] = time.perf_counter() - t0
    tell("orient", 1.0)

    tell("distance", 0.0)
    t0 = time.perf_counter()
    motion = _speed_and_distance(grid, gnss, acc_v, fs_hz, warnings)
    kin = motion.kinematics
    lat_i, lon_i = _interp_positions(grid.t, gnss.t_pos, gnss.lat, gnss.lon)
    timings["distance"] = time.perf_counter() - t0
    tell("distance", 1.0)

    t = grid.t
    pieces = []
    for (a, b), (l0, l1) in zip(grid.bounds, grid.lines):
        pieces.append(Piece(
            t_s=t[a:b], fs_hz=float(fs_hz), acc_mps2=acc_v[a:b], gyro_rps=gyro_v[a:b],
            speed_mps=kin.speed_mps[a:b], distance_m=kin.distance_m[a:b],
            distance_sigma_m=kin.distance_sigma_m[a:b], moving=kin.moving[a:b],
            lat_deg=lat_i[a:b], lon_deg=lon_i[a:b], speed_sigma_mps=kin.speed_sigma_mps[a:b],
            speed_valid=kin.speed_valid[a:b], line_first=l0, line_last=l1,
        ))
    timings["total"] = time.perf_counter() - t_start
    summary = _summary(raw, report, pieces, orientation, gnss, motion, fs_hz, timings)
    return PreparedRun(pieces=pieces, orientation=orientation, report=report, warnings=warnings,
                       summary=summary, kinematics=kin)


@dataclass
class _Samples:
    """The log's rows with strictly increasing time (a repeated time stamp keeps its first row)."""

    t: np.ndarray
    line_no: np.ndarray
    acc_g: np.ndarray          # (n, 3), device axes
    gyro_rps: np.ndarray       # (n, 3), device axes
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    speed_mps: np.ndarray


@dataclass
class _Grid:
    """The pieces between time gaps, resampled onto one uniform grid each and concatenated."""

    t: np.ndarray
    acc_g: np.ndarray
    gyro_rps: np.ndarray
    bounds: list[tuple[int, int]]   # sample ranges of the pieces in the concatenation
    lines: list[tuple[int, int]]    # first and last log line of each piece


@dataclass
class _GnssFixes:
    """The speed measurements (from speed_mps or from the positions) and the position fixes."""

    source: str                # "speed_mps" or "positions"
    t: np.ndarray
    speed_mps: np.ndarray
    sigma_mps: np.ndarray
    t_pos: np.ndarray
    lat: np.ndarray
    lon: np.ndarray


@dataclass
class _Motion:
    """Fused speed and distance with what the fusion used."""

    kinematics: Kinematics
    bridges: list[dict[str, Any]]
    lag_s: float
    lag_info: dict[str, Any]
    scatter_mps: float | None
    sigma_mps: np.ndarray      # the GNSS speed sigma finally used


def _unique_samples(raw: RawLog) -> _Samples:
    df = raw.frame
    t_all = df["t_s"].to_numpy()
    keep = np.concatenate([[True], np.diff(t_all) > 0])  # repeated timestamps: keep the first
    lat, lon, spd = (df[c].to_numpy()[keep] for c in ("lat_deg", "lon_deg", "speed_mps"))
    return _Samples(t=t_all[keep], line_no=raw.line_no[keep], acc_g=df[list(ACC_COLUMNS)].to_numpy()[keep],
                    gyro_rps=df[list(GYRO_COLUMNS)].to_numpy()[keep], lat_deg=lat, lon_deg=lon, speed_mps=spd)


def _uniform_pieces(rows: _Samples, fs_in: float, fs_hz: float, warnings: list[str]) -> _Grid:
    """Split at the time gaps, drop pieces shorter than :data:`MIN_PIECE_S`, resample the rest."""
    t_raw, line_no = rows.t, rows.line_no
    grids, acc_parts, gyro_parts, lines = [], [], [], []
    dropped = []
    for a, b in split_at_gaps(t_raw):
        if t_raw[b - 1] - t_raw[a] < MIN_PIECE_S:
            dropped.append((int(line_no[a]), float(t_raw[b - 1] - t_raw[a])))
            continue
        n_out = int(np.floor((t_raw[b - 1] - t_raw[a]) * fs_hz + 1e-9)) + 1
        tg = t_raw[a] + np.arange(n_out) / fs_hz
        grids.append(tg)
        acc_parts.append(_resample(t_raw[a:b], rows.acc_g[a:b], tg, fs_in, fs_hz))
        gyro_parts.append(_resample(t_raw[a:b], rows.gyro_rps[a:b], tg, fs_in, fs_hz))
        lines.append((int(line_no[a]), int(line_no[b - 1])))
    if dropped:
        msgs = ", ".join(f"line {ln_} ({d:.1f} s)" for ln_, d in dropped[:3])
        more = f" and {len(dropped) - 3} more" if len(dropped) > 3 else ""
        warnings.append(f"{len(dropped)} piece(s) shorter than {MIN_PIECE_S:.0f} s between gaps are "
                        f"not analysed: {msgs}{more}")
    if not grids:
        raise LogError(f"no stretch of at least {MIN_PIECE_S:.0f} s without a time gap: nothing to analyse")
    sizes = [g.size for g in grids]
    bounds = list(zip(np.cumsum([0] + sizes[:-1]).tolist(), np.cumsum(sizes).tolist()))
    return _Grid(t=np.concatenate(grids), acc_g=np.concatenate(acc_parts), gyro_rps=np.concatenate(gyro_parts),
                 bounds=bounds, lines=lines)


def _gnss_speed_fixes(rows: _Samples, source: str) -> _GnssFixes:
    pos_fix, spd_fix, _ = gnss_rows(rows.t, rows.lat_deg, rows.lon_deg, rows.speed_mps)
    t_pos, lat_f, lon_f = rows.t[pos_fix], rows.lat_deg[pos_fix], rows.lon_deg[pos_fix]
    if source == "positions":
        g_t, g_v, g_sigma = speed_from_positions(t_pos, lat_f, lon_f)
    else:
        g_t, g_v = rows.t[spd_fix], rows.speed_mps[spd_fix]
        g_sigma = np.full(g_t.size, GNSS_SIGMA_MPS)
    return _GnssFixes(source=source, t=g_t, speed_mps=g_v, sigma_mps=g_sigma, t_pos=t_pos, lat=lat_f, lon=lon_f)


def _orient(grid: _Grid, gnss: _GnssFixes, fs_hz: float, sensor, warnings: list[str]):
    """Device -> vehicle axes: tilt from gravity, then the heading offset from acceleration vs
    GNSS speed changes (applied when significant). Returns (orientation, acc_mps2, gyro_rps)."""
    t, g_t, g_v = grid.t, gnss.t, gnss.speed_mps
    # Preliminary per-sample speed (nearest fix within 2 s) for the stopped periods.
    speed_hint = np.full(t.size, np.nan)
    if g_t.size:
        j = np.clip(np.searchsorted(g_t, t), 0, g_t.size - 1)
        jm = np.clip(j - 1, 0, g_t.size - 1)
        jn = np.where(np.abs(g_t[jm] - t) < np.abs(g_t[j] - t), jm, j)
        near = np.abs(g_t[jn] - t) <= 2.0
        speed_hint[near] = g_v[jn[near]]
    orientation = estimate_orientation(grid.acc_g, grid.gyro_rps, fs_hz, sensor, speed_hint)
    warnings.extend(orientation.warnings)
    acc_v, gyro_v = to_vehicle_axes(grid.acc_g, grid.gyro_rps, orientation)
    if gnss.source != "positions":
        yaw = estimate_yaw_offset(acc_v, t, g_t, g_v, yaw_rate_rps=gyro_v[:, 2])
        psi = yaw["yaw_offset_deg"]
        yaw["applied"] = bool(yaw["trusted"] and abs(psi) >= max(MIN_YAW_OFFSET_DEG, 3 * yaw["sigma_deg"]))
        if yaw["applied"]:
            orientation = with_yaw_offset(orientation, psi)
            acc_v, gyro_v = to_vehicle_axes(grid.acc_g, grid.gyro_rps, orientation)
            if abs(psi) > 10.0:
                warnings.append(
                    f"the device's forward axis is {abs(psi):.0f}° {'left' if psi > 0 else 'right'} of the "
                    "running direction given by sensor.axes (from acceleration vs GNSS speed changes): "
                    "corrected; check sensor.axes")
        orientation.yaw = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in yaw.items()}
    return orientation, acc_v, gyro_v


def _speed_and_distance(grid: _Grid, gnss: _GnssFixes, acc_v: np.ndarray, fs_hz: float,
                        warnings: list[str]) -> _Motion:
    """GNSS latency, then the Kalman fusion of GNSS speed and longitudinal acceleration (again with
    the measured scatter when the receiver is noisier than assumed)."""
    t, g_t, g_v, g_sigma = grid.t, gnss.t, gnss.speed_mps, gnss.sigma_mps
    stationary = _stationary(acc_v, grid.bounds, fs_hz)
    lag_s, lag_info = 0.0, {"lag_s": 0.0}
    if gnss.source != "positions":
        # Phones log a fix after the speed it reports; a lag left in shifts distance by lag × speed.
        lag_s, lag_info = estimate_gnss_lag(t, acc_v[:, 1], g_t, g_v)
    kin, bridges = _fuse_with_position_bridges(
        t, acc_v[:, 1], g_t - lag_s, g_v, g_sigma, stationary, grid.bounds, gnss.t_pos, gnss.lat, gnss.lon)
    scatter = _gnss_scatter(t, kin.speed_mps, g_t - lag_s, g_v)
    if gnss.source != "positions" and scatter is not None and scatter > GNSS_SCATTER_REFIT * GNSS_SIGMA_MPS:
        # A noisier receiver than assumed: fuse again with its measured scatter, so that the
        # speed is smoothed more and the stated distance uncertainty is not too small.
        used = min(scatter, 2.0)
        g_sigma = np.full(g_t.size, used)
        kin, bridges = _fuse_with_position_bridges(
            t, acc_v[:, 1], g_t - lag_s, g_v, g_sigma, stationary, grid.bounds, gnss.t_pos, gnss.lat, gnss.lon)
        warnings.append(f"the GNSS speed scatters by {scatter:.2f} m/s around the fused speed, more than "
                        f"the {GNSS_SIGMA_MPS:.1f} m/s assumed: fused again with {used:.2f} m/s")
    warnings.extend(kin.warnings)
    return _Motion(kinematics=kin, bridges=bridges, lag_s=float(lag_s), lag_info=lag_info, scatter_mps=scatter,
                   sigma_mps=g_sigma)


def _summary(raw: RawLog, report: ValidationReport, pieces: list[Piece], orientation: Orientation,
             gnss: _GnssFixes, motion: _Motion, fs_hz: float, timings: dict[str, float]) -> dict[str, Any]:
    """The JSON-able figures of :attr:`PreparedRun.summary`."""
    kin, g_sigma, scatter = motion.kinematics, motion.sigma_mps, motion.scatter_mps
    total_m = float(kin.distance_m[-1])
    return {
        "source_name": raw.source_name,
        "fs_in_hz": float(report.facts["fs_hz"]),
        "fs_hz": float(fs_hz),
        "n_rows": raw.n_rows,
        "duration_s": report.facts.get("duration_s"),
        "n_pieces": len(pieces),
        "pieces": [{"t0_s": float(p.t_s[0]), "t1_s": float(p.t_s[-1]), "line_first": p.line_first,
                    "line_last": p.line_last, "distance0_m": float(p.distance_m[0]),
                    "distance1_m": float(p.distance_m[-1])} for p in pieces],
        "orientation": orientation.to_dict(),
        "speed_source": gnss.source,
        "gnss_lag_s": motion.lag_s,
        "gnss_speed_scatter_mps": None if scatter is None else round(scatter, 4),
        "gnss_speed_sigma_used_mps": round(float(np.max(g_sigma)) if np.size(g_sigma) else GNSS_SIGMA_MPS, 4),
        "position_bridges": motion.bridges,
        "gnss_lag": motion.lag_info,
        "n_fix": report.facts.get("n_fix"),
        "distance_total_m": round(total_m, 3),
        "distance_sigma_end_m": round(float(kin.distance_sigma_m[-1]), 3),
        "distance_sigma_max_m": round(float(kin.distance_sigma_m.max()), 3),
        "distance_sigma_per_km_m": round(float(kin.distance_sigma_m[-1]) / max(total_m / 1000.0, 1e-9), 3)
        if total_m > 0 else None,
        "max_speed_mps": round(float(kin.speed_mps.max()), 3),
        "moving_fraction": round(float(kin.moving.mean()), 4),
        "stops": [{"t0_s": a, "t1_s": b} for a, b in kin.stops],
        "gnss_outages": [{"t0_s": a, "t1_s": b} for a, b in kin.outages],
        "acc_bias_mps2": {"mean": round(float(kin.bias_mps2.mean()), 4),
                          "max_abs": round(float(np.abs(kin.bias_mps2).max()), 4)},
        "timings_s": {k: round(v, 4) for k, v in timings.items()},
    }


__all__ = ["Piece", "PreparedRun", "prepare_run", "RawLog", "LogError"]
