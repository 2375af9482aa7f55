"""Track-recording-car (TRV) reference recordings: import, band-limited restoration, scoring.

A reference is a recording of one line by a track recording car, on the line's chainage: any of
left/right longitudinal-level versine, left/right alignment versine, gauge, cross-level and
curvature (CSV format in ``docs/lines-references-curves.md``). On import the centreline versines
are formed, the design curve's chord offset is removed from the alignment versine, and the true
waveform is restored band-limited (section 5.2.1.6, :func:`trackscope.track.versine.restore_from_versine`,
6–60 m). Everything is stored in the line's **up frame**:

* vertical ``+`` = rail higher (Japanese 高低: + = crest), centreline = mean of the two rails;
* lateral ``+`` = displaced to the right looking towards increasing chainage. Japanese alignment
  (通り) is ``+`` *outward from the gauge* for each rail, i.e. ``+`` = left for the left rail and
  ``+`` = right for the right rail, so the centreline lateral is ``(right - left) / 2``
  (``# alignment_sign: right`` in the file header says the values are already ``+`` = right);
* cross-level ``+`` = left rail higher (the sign of the cant in a right-hand curve);
* curvature ``+`` = bending right.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trackscope.ingest.limits import REFERENCE_LIMITS, ReadLimits
from trackscope.ingest.reader import MAX_LINE_BYTES, LogError, line_blocks, open_text
from trackscope.track import stats
from trackscope.track.curving import curve_versine_mm  # the same formula the simulator uses
from trackscope.track.filters import bandpass_distance, resample_to_grid
from trackscope.track.line import Line
from trackscope.track.versine import restore_from_versine

__all__ = ["ReferenceError", "Reference", "REFERENCE_LIMITS", "load_reference", "score_against_reference",
           "align_to_reference"]

DEFAULT_GRID_M = 0.25
DEFAULT_BAND_M = (6.0, 60.0)

#: Accepted column names -> stored channel names (left/right per rail, Japanese signs converted).
_ALIASES = {
    "chainage_m": "chainage_m", "distance_m": "chainage_m", "km_m": "chainage_m",
    "left_level_versine_mm": "left_level_versine_mm", "level_left_mm": "left_level_versine_mm",
    "right_level_versine_mm": "right_level_versine_mm", "level_right_mm": "right_level_versine_mm",
    "left_alignment_versine_mm": "left_alignment_versine_mm", "alignment_left_mm": "left_alignment_versine_mm",
    "right_alignment_versine_mm": "right_alignment_versine_mm", "alignment_right_mm": "right_alignment_versine_mm",
    "gauge_mm": "gauge_mm", "cross_level_mm": "cross_level_mm", "curvature_1pm": "curvature_1pm",
    "vertical_mm": "vertical_mm", "lateral_mm": "lateral_mm",
}


class ReferenceError(ValueError):  # noqa: A001 -- the project's name for it
    """An invalid reference recording (one-line human-readable message)."""


@dataclass
class Reference:
    """A recording-car reference of one line on a uniform chainage grid (up frame).

    Attributes
    ----------
    line_code : str
    chainage_m : ndarray, shape (k,)
        Uniform grid, m.
    grid_m : float
        Grid step, m.
    channels : dict of str to ndarray (k,)
        As imported (``left_level_versine_mm``, ``right_alignment_versine_mm`` (+ = right),
        ``gauge_mm``, ``cross_level_mm``, ``curvature_1pm`` ...) plus the derived centreline
        ``vertical_versine_mm``, ``lateral_versine_mm`` (curve component removed) and the restored
        true waveforms ``vertical_mm``, ``lateral_mm`` (6–60 m) and per rail
        ``vertical_left_mm`` ... ``lateral_right_mm``.
    source : dict
        Header metadata (``source``, ``recorded_at``, ``position_reference`` ...), the restoration
        band and chord, and warnings.
    """

    line_code: str
    chainage_m: np.ndarray
    grid_m: float
    channels: dict[str, np.ndarray] = field(default_factory=dict)
    source: dict[str, Any] = field(default_factory=dict)

    def at(self, channel: str, chainage_m) -> np.ndarray:
        """Channel values at arbitrary chainages (linear interpolation; NaN outside)."""
        ch = self.channels[_channel_name(channel)]
        return np.interp(np.asarray(chainage_m, dtype=float), self.chainage_m, ch, left=np.nan, right=np.nan)

    def to_frame(self) -> pd.DataFrame:
        """All channels as a DataFrame with a ``chainage_m`` column."""
        return pd.DataFrame({"chainage_m": self.chainage_m, **self.channels})

    def summary(self) -> dict[str, Any]:
        """JSON-able description (no arrays)."""
        return {
            "line_code": self.line_code,
            "start_m": float(self.chainage_m[0]),
            "end_m": float(self.chainage_m[-1]),
            "grid_m": float(self.grid_m),
            "channels": sorted(self.channels),
            "source": {k: v for k, v in self.source.items() if isinstance(v, (str, int, float, bool, list, type(None)))},
        }


def _channel_name(channel: str) -> str:
    if channel in ("vertical", "lateral"):
        return f"{channel}_mm"
    if channel in ("vertical_versine", "lateral_versine"):
        return f"{channel}_mm"
    return channel


def _open_source(source):
    """A path, bytes or binary stream for :func:`trackscope.ingest.reader.open_text`."""
    if isinstance(source, (str, Path)) and not (isinstance(source, str) and "\n" in source):
        p = Path(source)
        if not p.is_file():
            raise ReferenceError(f"reference: file not found: {p}")
        return p
    if isinstance(source, str):
        return source.encode("utf-8")
    if isinstance(source, (bytes, bytearray, memoryview)):
        return bytes(source)
    if isinstance(source, io.TextIOBase):
        return source.read().encode("utf-8")  # already held as text by the caller
    if hasattr(source, "read"):
        return source
    raise ReferenceError(f"reference: cannot read from {type(source).__name__}")


def _read_prelude(stream) -> tuple[dict[str, str], list[str]]:
    """``# key: value`` comments (keys lower-cased) and the header's column names."""
    meta: dict[str, str] = {}
    first = True
    while True:
        raw = stream.readline(MAX_LINE_BYTES + 1)
        if not raw:
            raise ReferenceError("reference: no header line")
        if len(raw) > MAX_LINE_BYTES:
            raise ReferenceError(f"reference: a line is longer than {MAX_LINE_BYTES // 1024} KiB")
        if first and raw.startswith(b"\xef\xbb\xbf"):
            raw = raw[3:]
        first = False
        try:
            s = raw.decode("utf-8").strip()
        except UnicodeDecodeError:
            raise ReferenceError("reference: not UTF-8 text") from None
        if not s:
            continue
        if s.startswith("#"):
            kv = s[1:].split(":", 1)
            if len(kv) == 2:
                meta[kv[0].strip().lower()] = kv[1].strip()
            continue
        return meta, [c.strip().lower() for c in next(csv.reader([s], skipinitialspace=True))]


def _read_csv(source, limits: ReadLimits = REFERENCE_LIMITS
              ) -> tuple[dict[str, str], list[str], dict[str, np.ndarray]]:
    """Stream a reference CSV: header comments, column names, and the known columns as floats.

    Only the columns of :data:`_ALIASES` are kept (as float64; NaN for empty cells); the text is
    parsed a block at a time, so memory is bounded by ``limits`` whatever the compression ratio.
    """
    parts: dict[str, list[np.ndarray]] = {}
    n_rows = 0
    try:
        with open_text(_open_source(source), limits, what="the reference") as (stream, _name):
            meta, names = _read_prelude(stream)
            known = [c for c in dict.fromkeys(names) if c in _ALIASES]
            parts = {c: [] for c in known}
            for block in line_blocks(stream, 1):
                n_rows = _parse_block(block, names, known, parts, n_rows)
                if n_rows > limits.max_rows:
                    raise ReferenceError(f"reference: more than {limits.max_rows:,} data rows: refused "
                                         f"({limits.max_rows * DEFAULT_GRID_M / 1000:g} km at {DEFAULT_GRID_M} m)")
    except LogError as exc:
        raise ReferenceError(f"reference: {exc}") from None
    return meta, names, {c: np.concatenate(v) if v else np.zeros(0) for c, v in parts.items()}


def _parse_block(block: bytes, names: list[str], known: list[str], parts: dict[str, list[np.ndarray]],
                 n_rows: int) -> int:
    """Parse one block of data lines into ``parts``; returns the data rows read so far."""
    kw = dict(header=None, names=_unique(names), usecols=known, comment="#", skipinitialspace=True,
              encoding="utf-8")
    try:
        df = pd.read_csv(io.BytesIO(block), dtype={c: np.float64 for c in known}, **kw)
    except UnicodeDecodeError:
        raise ReferenceError("reference: not UTF-8 text") from None
    except pd.errors.EmptyDataError:
        return n_rows
    except pd.errors.ParserError as exc:
        raise ReferenceError(f"reference: unreadable CSV ({exc})") from None
    except (ValueError, TypeError, OverflowError):
        # slow path, only for a failed file: which row of which column is not a number
        text = pd.read_csv(io.BytesIO(block), dtype=str, **kw)
        for c in known:
            v = pd.to_numeric(text[c], errors="coerce").to_numpy(dtype=float)
            bad = text[c].notna().to_numpy() & ~np.isfinite(v)
            if bad.any():
                raise ReferenceError(f"reference: column {c!r} has a non-numeric value on data row "
                                     f"{n_rows + int(np.flatnonzero(bad)[0]) + 1}") from None
        raise ReferenceError("reference: unreadable CSV (a value could not be read as a number)") from None
    for c in known:
        v = df[c].to_numpy(dtype=float)
        if np.isinf(v).any():
            raise ReferenceError(f"reference: column {c!r} has a non-numeric value on data row "
                                 f"{n_rows + int(np.flatnonzero(np.isinf(v))[0]) + 1}")
        parts[c].append(v)
    return n_rows + len(df)


def _unique(names: list[str]) -> list[str]:
    """Column names for pandas: a repeated name keeps its first column, later ones are renamed."""
    seen: set[str] = set()
    out = []
    for i, n in enumerate(names):
        out.append(n if n not in seen else f"_dup{i}")
        seen.add(n)
    return out


def load_reference(source, line_code: str | None = None, *, line: Line | None = None, band_m=DEFAULT_BAND_M,
                   chord_m: float | None = None, limits: ReadLimits = REFERENCE_LIMITS) -> Reference:
    """Import a recording-car reference (documented CSV, plain or gzip).

    Parameters
    ----------
    source : path, bytes, str (CSV text) or file-like
    line_code : str, optional
        Line code; overrides ``# line:`` in the header (one of the two is required).
    line : Line, optional
        Its design curvature is used for the curve component of the alignment when the file has
        no ``curvature_1pm`` column.
    band_m : (float, float)
        Restoration band, m (default 6–60 m).
    chord_m : float, optional
        Versine chord, m (default ``# chord_m:`` in the header, else 10 m).
    limits : ReadLimits, optional
        Caps on the decompressed text and the rows, applied while streaming
        (default :data:`REFERENCE_LIMITS`).

    Returns
    -------
    Reference

    Raises
    ------
    ReferenceError
        Missing chainage or channels, non-numeric values, chainage not increasing, a grid too
        coarse for the band, a file beyond ``limits``.
    """
    meta, names, columns = _read_csv(source, limits)
    code = line_code or meta.get("line")
    if not code:
        raise ReferenceError("reference: the line code is missing (give line_code or a '# line:' header)")
    cols = {_ALIASES[c]: c for c in columns}
    unknown = [c for c in names if c not in _ALIASES]
    if "chainage_m" not in cols:
        raise ReferenceError("reference: a 'chainage_m' column is required")
    chans = [k for k in cols if k != "chainage_m"]
    if not chans:
        raise ReferenceError("reference: no known channel column (see the documented format)")
    data = {k: columns[c] for k, c in cols.items()}
    ch = data.pop("chainage_m")
    if len(ch) < 10 or not np.all(np.isfinite(ch)):
        raise ReferenceError("reference: chainage_m must be finite and have at least 10 rows")
    offset = float(meta.get("chainage_offset_m", 0.0) or 0.0)
    ch = ch + offset
    if np.any(np.diff(ch) <= 0):
        raise ReferenceError("reference: chainage_m must be strictly increasing")
    warnings: list[str] = []
    if unknown:
        warnings.append(f"ignored columns: {', '.join(unknown)}")
    step = float(np.median(np.diff(ch)))
    chord = float(chord_m or meta.get("chord_m", 10.0))
    grid = float(meta.get("grid_m", 0.0) or 0.0) or (step if abs(step - DEFAULT_GRID_M) > 1e-6 else DEFAULT_GRID_M)
    if grid > min(band_m) / 4:
        raise ReferenceError(f"reference: grid {grid} m is too coarse for the {min(band_m):g} m band edge")
    uniform = np.allclose(np.diff(ch), step, rtol=1e-3, atol=1e-6) and abs(step - grid) < 1e-9
    if uniform:
        g = ch
        vals = data
    else:
        g, arr = resample_to_grid(ch, np.column_stack([data[k] for k in data]), grid, max_gap_m=2.0)
        vals = {k: arr[:, i] for i, k in enumerate(data)}
        warnings.append(f"resampled from a {step:g} m step onto a {grid:g} m grid")
    sign_conv = meta.get("alignment_sign", "outward").lower()
    if sign_conv not in ("outward", "right"):
        raise ReferenceError("reference: '# alignment_sign:' must be 'outward' (Japanese) or 'right'")
    channels: dict[str, np.ndarray] = {}
    for k in ("left_level_versine_mm", "right_level_versine_mm", "gauge_mm", "cross_level_mm", "curvature_1pm"):
        if k in vals:
            channels[k] = vals[k]
    # alignment per rail in the + right frame
    for side, s_out in (("left", -1.0), ("right", 1.0)):
        k = f"{side}_alignment_versine_mm"
        if k in vals:
            channels[k] = vals[k] * (s_out if sign_conv == "outward" else 1.0)
    if "cross_level_mm" in vals and meta.get("cross_level_sign", "left_high").lower() not in ("left_high",):
        channels["cross_level_mm"] = -vals["cross_level_mm"]

    def _centre(a, b):
        if a in channels and b in channels:
            return 0.5 * (channels[a] + channels[b])
        return channels.get(a, channels.get(b))

    v_vers = _centre("left_level_versine_mm", "right_level_versine_mm")
    l_vers = _centre("left_alignment_versine_mm", "right_alignment_versine_mm")
    kap = channels.get("curvature_1pm")
    if kap is None and line is not None:
        kap = line.curvature_at(g)
    if l_vers is not None:
        if kap is not None:
            cv = curve_versine_mm(kap, grid, chord)
            l_vers = l_vers - cv
            for side in ("left", "right"):
                k = f"{side}_alignment_versine_mm"
                if k in channels:
                    channels[f"{side}_alignment_versine_nocurve_mm"] = channels[k] - cv
        else:
            warnings.append("no curvature: the curve component stays in the alignment versine "
                            "(only the band limit of the restoration suppresses it)")
    if v_vers is not None:
        channels["vertical_versine_mm"] = v_vers
        channels["vertical_mm"] = restore_from_versine(v_vers, grid, chord, tuple(band_m))
        for side in ("left", "right"):
            k = f"{side}_level_versine_mm"
            if k in channels:
                channels[f"vertical_{side}_mm"] = restore_from_versine(channels[k], grid, chord, tuple(band_m))
    elif "vertical_mm" in vals:
        channels["vertical_mm"] = vals["vertical_mm"]
    if l_vers is not None:
        channels["lateral_versine_mm"] = l_vers
        channels["lateral_mm"] = restore_from_versine(l_vers, grid, chord, tuple(band_m))
        for side in ("left", "right"):
            k = f"{side}_alignment_versine_nocurve_mm" if kap is not None else f"{side}_alignment_versine_mm"
            if k in channels:
                channels[f"lateral_{side}_mm"] = restore_from_versine(channels[k], grid, chord, tuple(band_m))
    elif "lateral_mm" in vals:
        channels["lateral_mm"] = vals["lateral_mm"]
    if "vertical_mm" not in channels and "lateral_mm" not in channels:
        warnings.append("no level or alignment channel: the reference can only be used for curvature")
    src = dict(meta)
    src.update({"restoration_band_m": list(band_m), "chord_m": chord, "alignment_sign": sign_conv,
                "warnings": warnings})
    return Reference(line_code=str(code), chainage_m=np.asarray(g, dtype=float), grid_m=grid,
                     channels=channels, source=src)


def _finite_or_none(x: float):
    return float(x) if x is not None and math.isfinite(x) else None


def score_against_reference(chainage_m, estimate_mm, reference: Reference, channel: str, start_m: float,
                            end_m: float, *, band_m=DEFAULT_BAND_M, min_points: int = 40) -> dict[str, Any]:
    """Score an in-service estimate against the reference over a chainage range (Tables 5.3–5.6).

    The reference channel is interpolated onto the estimate's chainages; for the restored
    waveforms (``vertical``/``lateral``) it is first passed through the same zero-phase
    Butterworth band-pass as the estimates (:func:`trackscope.track.filters.bandpass_distance`),
    so both sides carry the same filter.

    Parameters
    ----------
    chainage_m : array_like, shape (n,)
        Chainage of the estimate's points, m (up frame; NaN = not placed).
    estimate_mm : array_like, shape (n,)
        Estimate, mm, in the up frame (lateral + = right looking towards increasing chainage).
    reference : Reference
    channel : str
        ``"vertical"``, ``"lateral"``, ``"vertical_versine"``, ``"lateral_versine"`` or a stored
        channel name.
    start_m, end_m : float
        Chainage range (start inclusive, end exclusive), m.
    band_m : (float, float)
        Band of the estimate, m.
    min_points : int
        Fewer valid pairs than this give ``None`` metrics.

    Returns
    -------
    dict
        ``{"rmsd_pct", "cc", "rmse_mm", "n"}`` (``None`` where undefined), RMSD in % of the
        reference's RMS (eq. 3.17), CC Pearson (eq. 3.18–3.19), RMSE in mm (eq. 3.16).
    """
    name = _channel_name(channel)
    if name not in reference.channels:
        return {"rmsd_pct": None, "cc": None, "rmse_mm": None, "n": 0}
    ref_vals = reference.channels[name]
    if name in ("vertical_mm", "lateral_mm"):
        cache = reference.__dict__.setdefault("_bandpassed", {})  # per-object cache, not a field
        key = (name, tuple(band_m))
        if key not in cache:
            cache[key] = bandpass_distance(ref_vals, reference.grid_m, tuple(band_m))
        ref_vals = cache[key]
    c = np.asarray(chainage_m, dtype=float)
    e = np.asarray(estimate_mm, dtype=float)
    m = np.isfinite(c) & (c >= start_m) & (c < end_m)
    r = np.interp(c[m], reference.chainage_m, ref_vals, left=np.nan, right=np.nan)
    est = e[m]
    ok = np.isfinite(r) & np.isfinite(est)
    n = int(ok.sum())
    if n < min_points:
        return {"rmsd_pct": None, "cc": None, "rmse_mm": None, "n": n}
    r, est = r[ok], est[ok]
    return {
        "rmsd_pct": _finite_or_none(stats.rmsd_pct(r, est)),
        "cc": _finite_or_none(stats.cc(r, est)),
        "rmse_mm": _finite_or_none(stats.rmse(r, est)),
        "n": n,
    }


def align_to_reference(chainage_m, estimate_mm, reference: Reference, channel: str = "vertical", *,
                       window_m: float = 300.0, search_m: float = 4.0, min_cc: float = 0.6,
                       band_m=DEFAULT_BAND_M) -> tuple[np.ndarray, dict[str, Any]]:
    """Fine chainage correction of an estimated profile by cross-correlation with the reference.

    After placement (GNSS + curvature, a few decimetres) the remaining chainage error still costs
    accuracy at the short wavelengths (0.35 m is a 0.37 rad phase error at 6 m). Where a
    recording-car reference exists, the estimated profile itself can be aligned with it: in
    windows of ``window_m`` the shift (within ±``search_m``) that maximises the normalised
    cross-correlation is found (parabolic sub-sample refinement); windows correlating less than
    ``min_cc`` are ignored; the shifts are median-filtered over 3 windows and interpolated.

    Use it for the overlay and for localising defects; scores computed after this alignment
    measure shape agreement, not placement (report ``info["shift_rms_m"]`` alongside).

    Parameters
    ----------
    chainage_m : array_like, shape (n,)
        Chainage of the estimate's points, m (up frame, non-decreasing where finite).
    estimate_mm : array_like, shape (n,)
        Estimated profile, mm (up frame).
    reference : Reference
    channel : str
        Reference channel to align with (default ``"vertical"``: its sign does not depend on the
        running direction).
    window_m, search_m, min_cc : float
    band_m : (float, float)

    Returns
    -------
    corrected_chainage_m : ndarray, shape (n,)
    info : dict
        ``windows`` (list of ``{"chainage_m", "shift_m", "cc"}``), ``n_used``, ``shift_rms_m``,
        ``shift_max_m``.
    """
    c = np.asarray(chainage_m, dtype=float)
    e = np.asarray(estimate_mm, dtype=float)
    name = _channel_name(channel)
    info: dict[str, Any] = {"windows": [], "n_used": 0, "shift_rms_m": None, "shift_max_m": None}
    if name not in reference.channels:
        return c.copy(), info
    ref = reference.channels[name]
    if name in ("vertical_mm", "lateral_mm"):
        ref = bandpass_distance(ref, reference.grid_m, tuple(band_m))
    ok = np.isfinite(c) & np.isfinite(e)
    if ok.sum() < 100:
        return c.copy(), info
    step = reference.grid_m
    lo, hi = float(c[ok].min()), float(c[ok].max())
    order = np.argsort(c[ok])
    cs, es = c[ok][order], e[ok][order]
    nlag = int(round(search_m / step))
    centres, shifts = [], []
    start = lo
    while start + window_m <= hi:
        g = np.arange(start, start + window_m, step)
        est_w = np.interp(g, cs, es)
        # the estimate at chainage g truly belongs at g + s: compare est(g) with ref(g + s)
        best = []
        for k in range(-nlag, nlag + 1):
            r = np.interp(g + k * step, reference.chainage_m, ref, left=np.nan, right=np.nan)
            m = np.isfinite(r)
            if m.sum() < 0.8 * len(g):
                best.append(-1.0)
                continue
            a, b = est_w[m] - est_w[m].mean(), r[m] - r[m].mean()
            den = math.sqrt(float(np.dot(a, a) * np.dot(b, b)))
            best.append(float(np.dot(a, b) / den) if den > 0 else -1.0)
        best = np.asarray(best)
        i = int(np.argmax(best))
        cc_w = float(best[i])
        shift = float("nan")
        if 0 < i < len(best) - 1 and cc_w >= min_cc:
            y0, y1, y2 = best[i - 1], best[i], best[i + 1]
            den = y0 - 2 * y1 + y2
            shift = (i - nlag + (0.5 * (y0 - y2) / den if den != 0 else 0.0)) * step
        info["windows"].append({"chainage_m": start + window_m / 2, "shift_m": None if not math.isfinite(shift) else shift,
                                "cc": cc_w})
        if math.isfinite(shift):
            centres.append(start + window_m / 2)
            shifts.append(shift)
        start += window_m / 2  # half-overlapping windows
    if len(shifts) < 2:
        return c.copy(), info
    sh = np.asarray(shifts)
    med = np.array([np.median(sh[max(0, j - 1): j + 2]) for j in range(len(sh))])
    corr = np.interp(c, np.asarray(centres), med)
    out = c + np.where(np.isfinite(c), corr, 0.0)
    info.update(n_used=len(shifts), shift_rms_m=float(np.sqrt(np.mean(med**2))), shift_max_m=float(np.max(np.abs(med))))
    return out, info
