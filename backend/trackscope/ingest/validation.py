"""Validating run logs (log format v1): is the content a usable recording?

``validate_log`` checks a parsed :class:`~trackscope.ingest.reader.RawLog` (sample rate, time
order, units, the metadata's sensor object against gravity, GNSS) and returns a
:class:`ValidationReport` with errors, warnings and facts.  ``load_and_validate`` reads
(:func:`trackscope.ingest.reader.read_log`) and validates, and raises the first error, so that
nothing half-parsed is passed on.  Every check and message is listed in docs/ingest.md.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, BinaryIO

import numpy as np
import pandas as pd

from trackscope.ingest.orientation import check_sensor_metadata, gravity_check
from trackscope.ingest.limits import LOG_LIMITS, ReadLimits
from trackscope.ingest.reader import (
    ACC_COLUMNS,
    GYRO_COLUMNS,
    OPTIONAL_COLUMNS,
    REQUIRED_COLUMNS,
    LogError,
    RawLog,
    read_log,
)
from trackscope.track.earth import haversine_m
from trackscope.track.runs import mask_runs

#: Accepted nominal sample rates, Hz.
MIN_FS_HZ = 50.0
MAX_FS_HZ = 1000.0
#: A time step at least this long splits the run into separately analysed pieces, s.
GAP_SPLIT_S = 0.5
#: The log must hold at least this much sampled time (sum of pieces), s.
MIN_DURATION_S = 10.0
#: GNSS: a time without fixes longer than this is reported as an outage, s.
GNSS_OUTAGE_WARN_S = 5.0
#: GNSS outages up to this long are bridged on acceleration alone, s.
GNSS_OUTAGE_MAX_S = 60.0
#: Below this GNSS / fused speed the train counts as stopped, m/s.
STOP_SPEED_MPS = 0.5
#: A stop longer than this is reported, s.
LONG_STOP_S = 120.0
#: GNSS speeds above this are treated as invalid, m/s (540 km/h).
MAX_SPEED_MPS = 150.0


@dataclass
class ValidationReport:
    """Verdict on a log.

    Attributes
    ----------
    errors : list of str
        Reasons the log cannot be analysed (empty = usable).
    warnings : list of str
        Suspicious but usable features (clipping, long stops, GNSS outages, gaps...).
    facts : dict
        JSON-able figures: ``fs_hz``, ``duration_s``, ``n_rows``, ``n_fix``,
        ``has_speed``, ``has_positions``, ``speed_source``, ``gaps``, ``n_pieces``,
        ``gravity_g``, ``acc_convention``, ...
    """

    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    facts: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when there is no error."""
        return not self.errors

    def raise_for_errors(self) -> None:
        """Raise :class:`LogError` with the first error, if any."""
        if self.errors:
            raise LogError(self.errors[0])

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form ``{"ok", "errors", "warnings", "facts"}``."""
        return {"ok": self.ok, "errors": list(self.errors), "warnings": list(self.warnings),
                "facts": dict(self.facts)}


def split_at_gaps(t_s: np.ndarray, gap_s: float = GAP_SPLIT_S) -> list[tuple[int, int]]:
    """Index ranges ``[i0, i1)`` of the stretches between time gaps of at least ``gap_s``.

    Parameters
    ----------
    t_s : numpy.ndarray, shape (n,)
        Non-decreasing sample times, s.
    gap_s : float
        Gap threshold, s.

    Returns
    -------
    list of (int, int)
    """
    if len(t_s) == 0:
        return []
    cuts = np.flatnonzero(np.diff(t_s) >= gap_s) + 1
    bounds = np.concatenate([[0], cuts, [len(t_s)]])
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]


def _fmt_s(seconds: float) -> str:
    if seconds >= 120:
        return f"{seconds / 60:.1f} min"
    return f"{seconds:.1f} s"


def _list_some(items: list[str], n: int = 3) -> str:
    if len(items) <= n:
        return "; ".join(items)
    return "; ".join(items[:n]) + f"; and {len(items) - n} more"


def _vibration_g(acc: np.ndarray, fs_hz: float) -> float:
    """Median over 1-s blocks of the std of |acc|, g (a moving train vibrates, a parked one barely)."""
    block = max(int(round(fs_hz)), 1)
    nb = acc.shape[0] // block
    if nb == 0:
        return float(np.linalg.norm(acc, axis=1).std())
    norm = np.linalg.norm(acc[: nb * block], axis=1).reshape(nb, block)
    return float(np.median(norm.std(axis=1)))


#: Median block std of |acc| above which the accelerometer shows a running train, g.
MOVING_VIBRATION_G = 0.01


def validate_log(raw: RawLog, metadata: dict | None = None) -> ValidationReport:
    """Check a parsed log's content.

    Parameters
    ----------
    raw : RawLog
        From :func:`read_log`.
    metadata : dict, optional
        Metadata (log-format-v1 section 2); its ``sensor`` object is checked against the data.

    Returns
    -------
    ValidationReport
        ``errors`` (the log cannot be analysed), ``warnings`` (usable but suspicious)
        and ``facts``.  Never raises for bad content.

    Notes
    -----
    The checks, in order (a failed one stops the rest where they would be meaningless):
    required cells finite, time order and sample rate, gaps and duration, units and clipping,
    the metadata's sensor object against gravity, GNSS.
    """
    rep = ValidationReport(warnings=list(raw.warnings))
    df, ln = raw.frame, raw.line_no
    rep.facts.update(n_rows=int(len(df)), source_name=raw.source_name, comments=dict(raw.comments))
    if not _check_required_cells(df, ln, rep):
        return rep
    timing = _check_time(df["time_s"].to_numpy(), ln, rep)
    if timing is None:
        return rep
    t, fs = timing
    _check_pieces(t, ln, rep)
    acc = df[list(ACC_COLUMNS)].to_numpy()
    _check_units(acc, df, ln, rep)
    _check_sensor(metadata, acc, rep)
    _validate_gnss(df, ln, t, acc, fs, rep)
    return rep


def _check_required_cells(df: pd.DataFrame, ln: np.ndarray, rep: ValidationReport) -> bool:
    """Every required cell finite and at least two rows; False when the log is unusable."""
    bad_cols = []
    for c in REQUIRED_COLUMNS:
        v = df[c].to_numpy()
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.argmax(bad))
            what = "has no value (empty or NaN)" if np.isnan(v[i]) else "is infinite"
            cnt = int(bad.sum())
            more = f" ({cnt} cells)" if cnt > 1 else ""
            bad_cols.append(f"{c} {what} at line {ln[i]}{more}")
    if bad_cols:
        rep.errors.append(bad_cols[0] + ("" if len(bad_cols) == 1 else f"; also {len(bad_cols) - 1} other column(s)"))
        return False
    if len(df) < 2:
        rep.errors.append(f"only {len(df)} data row: not a recording")
        return False
    return True


def _check_time(t: np.ndarray, ln: np.ndarray, rep: ValidationReport) -> tuple[np.ndarray, float] | None:
    """Time order, repeated stamps, nominal rate and jitter; returns (t, fs_hz) or None when unusable."""
    err, warn, facts = rep.errors, rep.warnings, rep.facts
    n = t.size
    dt = np.diff(t)
    dec = np.flatnonzero(dt < 0)
    if dec.size:
        i = int(dec[0]) + 1
        err.append(f"time_s decreases at line {ln[i]} (from {t[i - 1]:.6g} to {t[i]:.6g})"
                   + (f"; {dec.size} times in all" if dec.size > 1 else ""))
        return None
    dup = np.flatnonzero(dt == 0)
    if dup.size:
        first = int(ln[int(dup[0]) + 1])
        if dup.size > 0.01 * n:
            err.append(f"time_s repeats on {dup.size} lines (first at line {first}): "
                       "the time column does not identify the samples")
            return None
        warn.append(f"time_s repeats on {dup.size} line(s) (first at line {first}): "
                    "the repeated samples are dropped")
    pos = dt[dt > 0]
    if pos.size == 0:
        err.append("time_s never increases: not a recording")
        return None
    fs = float(1.0 / np.median(pos))
    facts["fs_hz"] = round(fs, 3)
    if fs < MIN_FS_HZ:
        hint = ""
        for factor, unit in ((1e3, "milliseconds"), (1e6, "microseconds"), (1e9, "nanoseconds")):
            if MIN_FS_HZ <= fs * factor <= MAX_FS_HZ:
                hint = f" (time_s looks like {unit}: that would be {fs * factor:.4g} Hz in seconds)"
                break
        err.append(f"sample rate {fs:.3g} Hz is below the {MIN_FS_HZ:.0f} Hz minimum{hint}")
    elif fs > MAX_FS_HZ:
        err.append(f"sample rate {fs:.4g} Hz is above the {MAX_FS_HZ:.0f} Hz maximum")
    nominal = 1.0 / fs
    inner = pos[pos < GAP_SPLIT_S]
    if inner.size:
        facts["jitter_p99_ms"] = round(float(np.percentile(np.abs(inner - nominal), 99)) * 1e3, 3)
        irregular = float(np.mean(np.abs(inner - nominal) > 0.5 * nominal))
        if irregular > 0.05:
            warn.append(f"irregular sampling: {irregular * 100:.0f} % of the intervals differ from "
                        f"the nominal {nominal * 1e3:.1f} ms by more than half (resampled)")
    return t, fs


def _check_pieces(t: np.ndarray, ln: np.ndarray, rep: ValidationReport) -> None:
    """Time gaps (they split the run) and the sampled duration."""
    err, warn, facts = rep.errors, rep.warnings, rep.facts
    pieces = split_at_gaps(t)
    gaps = [(int(b), float(t[b] - t[b - 1])) for (_, b) in pieces[:-1]]
    facts["gaps"] = [{"line": int(ln[b]), "t_s": float(t[b - 1] - t[0]), "gap_s": round(g, 3)} for b, g in gaps]
    facts["n_pieces"] = len(pieces)
    sampled = float(sum(t[b - 1] - t[a] for a, b in pieces))
    facts["duration_s"] = round(float(t[-1] - t[0]), 3)
    facts["sampled_s"] = round(sampled, 3)
    if gaps:
        msgs = [f"{_fmt_s(g)} at line {ln[b]}" for b, g in gaps]
        warn.append(f"time gap{'s' if len(gaps) > 1 else ''} of {_list_some(msgs)}: the run is analysed "
                    f"in {len(pieces)} separate pieces (gaps are never filled with invented data)")
    if sampled < MIN_DURATION_S and not err:
        err.append(f"the log covers only {sampled:.1f} s of samples; at least {MIN_DURATION_S:.0f} s are needed")


def _check_units(acc: np.ndarray, df: pd.DataFrame, ln: np.ndarray, rep: ValidationReport) -> None:
    """Acceleration in g with gravity, rates in rad/s, clipped sensors."""
    err, warn, facts = rep.errors, rep.warnings, rep.facts
    n = len(df)
    gyro = df[list(GYRO_COLUMNS)].to_numpy()
    norm = np.linalg.norm(acc, axis=1)
    med = float(np.median(norm))
    facts["gravity_g"] = round(med, 4)
    if 5.0 <= med <= 15.0:
        err.append(f"values look like m/s², not g (median |acc| = {med:.2f}; log v1 wants g, "
                   "about 1.0 at rest)")
    elif med < 0.3:
        err.append(f"the acceleration looks gravity-free (median |acc| = {med:.3f} g): log v1 needs the "
                   "raw accelerometer, gravity included")
    elif not 0.8 <= med <= 1.25:
        err.append(f"median |acc| is {med:.2f} g, where a log in g reads about 1 g (gravity): "
                   "check the acceleration units")
    gyro_p99 = float(np.percentile(np.abs(gyro), 99))
    facts["gyro_p99_rps"] = round(gyro_p99, 4)
    if gyro_p99 > 3.0:
        warn.append(f"angular rates up to {gyro_p99:.1f} rad/s (99th percentile): they look like deg/s, "
                    "not rad/s")
    for c, values in [(c, df[c].to_numpy()) for c in ACC_COLUMNS + GYRO_COLUMNS]:
        for ext in (values.max(), values.min()):
            if abs(ext) < (1.02 if c in ACC_COLUMNS else 1.0):
                continue  # a clipped sensor sits at a range limit, never near zero
            hit = values == ext
            cnt = int(hit.sum())
            if cnt >= 3 and cnt >= 1e-4 * n:
                unit = "g" if c in ACC_COLUMNS else "rad/s"
                warn.append(f"{c} looks clipped at {ext:+.3f} {unit} on {cnt} samples "
                            f"(first at line {ln[int(np.argmax(hit))]})")


def _check_sensor(metadata: dict | None, acc: np.ndarray, rep: ValidationReport) -> None:
    """The metadata's sensor object, and its axes/convention against the measured gravity."""
    err, facts = rep.errors, rep.facts
    sensor = None
    if metadata is not None:
        if not isinstance(metadata, dict):
            err.append("metadata must be a JSON object")
        else:
            sensor = metadata.get("sensor")
    try:
        m_axes, declared = check_sensor_metadata(sensor)
    except LogError as exc:
        err.append(str(exc))
        return
    if not err:
        conv, gerr = gravity_check(acc.mean(axis=0), m_axes, declared)
        err.extend(gerr)
        facts["acc_convention"] = conv
        facts["acc_convention_inferred"] = declared is None


#: A GNSS row repeating the previous fix row's values within this time is a stale copy, s.
STALE_FIX_S = 0.5


def gnss_rows(t_s: np.ndarray, lat_deg: np.ndarray, lon_deg: np.ndarray, speed_mps: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which rows carry a usable GNSS position / speed.

    Some loggers copy the last fix onto every row; a row whose lat, lon and speed all equal
    those of the previous GNSS row less than :data:`STALE_FIX_S` earlier is such a copy and is
    not a new fix. Speeds that are negative (spec: invalid) or above :data:`MAX_SPEED_MPS`
    are not usable.

    Parameters
    ----------
    t_s, lat_deg, lon_deg, speed_mps : numpy.ndarray, shape (n,)

    Returns
    -------
    position_fix, speed_fix, stale : numpy.ndarray of bool, shape (n,)
    """
    any_gnss = np.isfinite(lat_deg) | np.isfinite(lon_deg) | np.isfinite(speed_mps)
    idx = np.flatnonzero(any_gnss)
    stale = np.zeros(t_s.size, dtype=bool)
    if idx.size > 1:
        same = np.ones(idx.size - 1, dtype=bool)
        for v in (lat_deg, lon_deg, speed_mps):
            a, b = v[idx[1:]], v[idx[:-1]]
            same &= (a == b) | (np.isnan(a) & np.isnan(b))
        same &= (t_s[idx[1:]] - t_s[idx[:-1]]) < STALE_FIX_S
        stale[idx[1:][same]] = True
    pos = np.isfinite(lat_deg) & np.isfinite(lon_deg) & ~stale
    with np.errstate(invalid="ignore"):
        spd = np.isfinite(speed_mps) & (speed_mps >= 0) & (speed_mps <= MAX_SPEED_MPS) & ~stale
    return pos, spd, stale


def _validate_gnss(df: pd.DataFrame, ln: np.ndarray, t: np.ndarray, acc: np.ndarray, fs: float,
                   rep: ValidationReport) -> None:
    err, warn, facts = rep.errors, rep.warnings, rep.facts
    lat, lon, spd = (df[c].to_numpy() for c in OPTIONAL_COLUMNS)
    for c, v, lim in (("lat_deg", lat, 90.0), ("lon_deg", lon, 180.0)):
        bad = np.abs(v) > lim  # NaN compares False: no fix is not out of range
        if bad.any():
            i = int(np.argmax(bad))
            err.append(f"{c} {v[i]:g} is out of range at line {ln[i]}")
            return
    if np.isinf(spd).any():
        i = int(np.argmax(np.isinf(spd)))
        err.append(f"speed_mps is infinite at line {ln[i]}")
        return
    one_sided = np.isfinite(lat) != np.isfinite(lon)
    if one_sided.any():
        i = int(np.argmax(one_sided))
        warn.append(f"{int(one_sided.sum())} fix(es) with only one of lat_deg/lon_deg (first at line {ln[i]}) "
                    "are ignored")
    pos_fix, spd_ok, stale = gnss_rows(t, lat, lon, spd)
    too_fast = np.isfinite(spd) & (spd > MAX_SPEED_MPS)
    if too_fast.any():
        warn.append(f"{int(too_fast.sum())} GNSS speed(s) above {MAX_SPEED_MPS:.0f} m/s are ignored "
                    f"(first at line {ln[int(np.argmax(too_fast))]})")
    if stale.any():
        warn.append(f"GNSS values are repeated on {int(stale.sum())} rows less than {STALE_FIX_S} s after "
                    f"the same values (first at line {ln[int(np.argmax(stale))]}): only rows where they "
                    "change are used as fixes")
    n_pos, n_spd = int(pos_fix.sum()), int(spd_ok.sum())
    facts["n_fix"] = int((pos_fix | spd_ok).sum())
    facts["n_position_fix"] = n_pos
    facts["n_speed_fix"] = n_spd
    facts["has_positions"] = n_pos >= 2
    facts["has_speed"] = n_spd >= 2
    if n_spd < 2 and n_pos < 2:
        err.append("no GNSS speed and no distance reference: cannot place the run")
        facts["speed_source"] = None
        return

    moved_m = 0.0
    if n_pos >= 2:
        moved_m = float(np.max(haversine_m(lat[pos_fix][0], lon[pos_fix][0], lat[pos_fix], lon[pos_fix])))
    facts["max_displacement_m"] = round(moved_m, 1)
    source = "speed_mps" if n_spd >= 2 else "positions"
    if n_spd >= 2:
        vmax = float(spd[spd_ok].max())
        facts["max_gnss_speed_mps"] = round(vmax, 3)
        if vmax < STOP_SPEED_MPS:
            if moved_m > 200.0:
                warn.append(f"GNSS speed is {vmax:.2f} m/s or less on every fix although the positions "
                            f"move {moved_m / 1000:.2f} km: speed_mps is ignored and the speed is taken "
                            "from the positions")
                source = "positions"
            elif n_pos < 2 and _vibration_g(acc, fs) > MOVING_VIBRATION_G:
                err.append("GNSS speed is 0 on every fix but the accelerometer shows a moving train: "
                           "speed_mps looks broken and there are no positions to place the run")
                facts["speed_source"] = None
                return
            else:
                err.append(f"the train never moves (GNSS speed {vmax:.2f} m/s or less throughout): "
                           "nothing to analyse")
                facts["speed_source"] = None
                return
    elif moved_m < 50.0:
        err.append(f"the train never moves (GNSS positions stay within {moved_m:.0f} m): nothing to analyse")
        facts["speed_source"] = None
        return
    facts["speed_source"] = source

    fix = spd_ok if source == "speed_mps" else pos_fix
    tf = t[fix]
    _gnss_outages(t, tf, ln, rep)
    if tf.size >= 2:
        facts["gnss_interval_s"] = round(float(np.median(np.diff(tf))), 3)
    if source == "speed_mps" and n_pos >= 10:
        _check_speed_against_positions(t, lat, lon, spd, pos_fix & spd_ok, rep)
    if source == "speed_mps":
        _long_stops(t, tf, spd[spd_ok], ln, rep)


def _gnss_outages(t: np.ndarray, t_fix: np.ndarray, ln: np.ndarray, rep: ValidationReport) -> None:
    """Times without a usable fix while the IMU data continue."""
    edges = np.concatenate([[t[0]], t_fix, [t[-1]]])
    idx = np.flatnonzero(np.diff(edges) > GNSS_OUTAGE_WARN_S)
    outages = []
    for k in idx:
        t0, t1 = float(edges[k]), float(edges[k + 1])
        line = int(ln[np.searchsorted(t, t0)])
        outages.append({"t0_s": t0 - t[0], "t1_s": t1 - t[0], "duration_s": t1 - t0, "line": line})
    rep.facts["gnss_outages"] = outages
    short = [o for o in outages if o["duration_s"] <= GNSS_OUTAGE_MAX_S]
    long_ = [o for o in outages if o["duration_s"] > GNSS_OUTAGE_MAX_S]
    if short:
        msgs = [f"{_fmt_s(o['duration_s'])} from line {o['line']}" for o in short]
        rep.warnings.append(f"GNSS outage{'s' if len(short) > 1 else ''} of {_list_some(msgs)}: the speed is "
                            "carried on acceleration alone")
    if long_:
        msgs = [f"{_fmt_s(o['duration_s'])} from line {o['line']}" for o in long_]
        rep.warnings.append(f"GNSS outage{'s' if len(long_) > 1 else ''} of {_list_some(msgs)} exceed"
                            f"{'' if len(long_) > 1 else 's'} {GNSS_OUTAGE_MAX_S:.0f} s: only the first and last "
                            f"{GNSS_OUTAGE_MAX_S / 2:.0f} s are analysed on acceleration alone")


def _long_stops(t: np.ndarray, t_fix: np.ndarray, speed_fix: np.ndarray, ln: np.ndarray,
                rep: ValidationReport) -> None:
    """Stops longer than :data:`LONG_STOP_S`, from the GNSS speed of the fixes."""
    stops = []
    for a, b in mask_runs(speed_fix < STOP_SPEED_MPS):
        t0 = t_fix[a - 1] if a > 0 else t[0]
        t1 = t_fix[b] if b < t_fix.size else t[-1]
        if t1 - t0 > LONG_STOP_S:
            stops.append((float(t0), float(t1)))
    if stops:
        msgs = [f"{_fmt_s(t1 - t0)} at line {ln[np.searchsorted(t, t0)]}" for t0, t1 in stops]
        rep.warnings.append(f"long stop{'s' if len(stops) > 1 else ''} of {_list_some(msgs)} "
                            "(not analysed)")
    rep.facts["long_stops"] = [{"t0_s": a - t[0], "t1_s": b - t[0]} for a, b in stops]


def _check_speed_against_positions(t, lat, lon, spd, both, rep: ValidationReport) -> None:
    """Compare speed_mps with the speed implied by the positions (catches km/h and broken columns)."""
    tb, la, lo, vb = t[both], lat[both], lon[both], spd[both]
    if tb.size < 10:
        return
    w = 5  # chord over 5 fix intervals: position noise matters less
    d = haversine_m(la[:-w], lo[:-w], la[w:], lo[w:])
    dur = tb[w:] - tb[:-w]
    v_pos = d / np.where(dur > 0, dur, np.nan)
    c = np.concatenate([[0.0], np.cumsum(vb)])
    v_gnss = (c[w + 1:] - c[: c.size - w - 1]) / (w + 1)  # mean of the w + 1 fixes of each chord
    moving = np.isfinite(v_pos) & (v_pos > 3.0) & (dur < 5 * w)
    if np.count_nonzero(moving) < 5:
        return
    ratio = float(np.median(v_gnss[moving] / v_pos[moving]))
    rep.facts["speed_to_position_ratio"] = round(ratio, 4)
    if 3.2 <= ratio <= 4.0:
        rep.errors.append(f"speed_mps looks like km/h, not m/s ({ratio:.2f} × the speed implied by the "
                          "positions)")
    elif abs(ratio - 1.0) > 0.2:
        rep.warnings.append(f"speed_mps is {ratio:.2f} × the speed implied by the positions: check the GNSS "
                            "speed column")


def load_and_validate(
    source: str | os.PathLike | bytes | BinaryIO,
    metadata: dict | None = None,
    *,
    name: str | None = None,
    limits: ReadLimits = LOG_LIMITS,
) -> tuple[RawLog, ValidationReport]:
    """Read and validate a log; raise on the first error.

    Parameters
    ----------
    source : str, os.PathLike, bytes or binary file-like
        See :func:`read_log`.
    metadata : dict, optional
        Metadata (log-format-v1 section 2).
    name : str, optional
        Name used in messages.
    limits : ReadLimits, optional
        Caps on the decompressed text and rows (:func:`trackscope.ingest.reader.read_log`).

    Returns
    -------
    raw : RawLog
    report : ValidationReport
        With no errors (warnings and facts only).

    Raises
    ------
    LogError
        The first reading or validation error.
    """
    raw = read_log(source, name=name, limits=limits)
    report = validate_log(raw, metadata)
    report.raise_for_errors()
    return raw, report
