"""Build :class:`~trackscope.reports.data.ReportData` from an analysed run or from a line's condition.

Both builders go through the same measure code as the pipeline (:mod:`trackscope.track.measures`),
so a report shows exactly the exceedances the analysis stored, in the line's measure set.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np
import pandas as pd

from trackscope.channels import RIDE_COLUMNS
from trackscope.track.line import LineError
from trackscope.track.en13848 import measure_resolution
from trackscope.track.measures import MEASURE_SETS, compute_measures
from trackscope.track.ride import RIDE_KIND, RideExceedance, ride_thresholds

from .data import ReportChannel, ReportData, ReportException

__all__ = ["RunPart", "channel_meta", "exceptions_from", "report_from_analysis", "report_from_profile", "report_from_runs"]

#: Tolerance kind -> measure of the resolution statement.
_KIND_MEASURE = {"versine_10m": "versine_10m", "mco_31ft": "mco_31ft", "mco_62ft": "mco_62ft",
                 "d1_peak": "D1", "d2_peak": "D2", "sd_200m": "D1"}


def _limits(table, channel: str, kind: str) -> list[dict[str, Any]]:
    out, seen = [], set()
    if table is None:
        return out
    for lv in table.levels_for(channel, kind):
        key = (lv.name, lv.limit_mm)
        if key in seen:
            continue
        seen.add(key)
        band = f" ({lv.speed_band_kmh[0]:g}-{lv.speed_band_kmh[1]:g} km/h)" if lv.speed_band_kmh else ""
        where = "" if lv.applies_to == "any" else f" [{lv.applies_to}]"
        out.append({"level": f"{lv.name}{band}{where}", "value": float(lv.limit_mm), "rank": table.rank(lv.name)})
    return out


def _nearest_station(line, chainage_m: float) -> str:
    if line is None or not math.isfinite(chainage_m):
        return ""
    st = min(line.stations, key=lambda s: abs(s.chainage_m - chainage_m))
    off = chainage_m - st.chainage_m
    return f"{st.code} {st.name} ({off:+.0f} m)"


def _section(line, chainage_m: float) -> str:
    if line is None:
        return ""
    secs = line.sections()
    for s in secs:
        if s.start_m <= chainage_m < s.end_m:
            return s.code
    return secs[-1].code if secs and chainage_m == secs[-1].end_m else ""


def _positions(line, chainage_m: np.ndarray):
    if line is None or chainage_m.size == 0:
        return None
    try:
        return line.position_at(chainage_m)
    except LineError:  # stations without positions and no alignment: no lat/lon to print
        return None


@functools.lru_cache(maxsize=4096)
def _confidence(measure: str, band_m: tuple, speed_kmh: float | None, channel: str) -> str:
    # the statement depends on the speed only through v / f_max, v / f_min: 1 km/h steps are plenty
    return measure_resolution(measure, band_m, speed_kmh, kind=channel).confidence


def exceptions_from(exceedances: Iterable[Any], *, line=None, referenced=True, table=None, ride=None,
                    profile: pd.DataFrame | None = None, band_m=(6.0, 60.0), source: str = "") -> list[ReportException]:
    """Report rows from track exceedances and ride exceedances.

    Parameters
    ----------
    exceedances : iterable of Exceedance or RideExceedance (or their ``to_dict()``)
    line : Line, optional
        Stations, sections and positions (only when ``referenced``).
    referenced : bool
        Positions are line chainage.
    table : ToleranceTable, optional
        For the urgent flag (the table's most severe level).
    ride : RideThresholds, optional
        For the urgent flag of ride exceedances.
    profile : DataFrame, optional
        ``distance_m`` and ``speed_kmh`` for the speed at the peak.
    band_m : (float, float)
        The estimate's band (confidence statement).
    source : str

    Returns
    -------
    list of ReportException
        Ordered by chainage.
    """
    rows = [e.to_dict() if hasattr(e, "to_dict") else dict(e) for e in exceedances]
    placed = line if referenced else None
    peaks = np.array([float(r["peak_m"]) for r in rows], dtype=float)
    speeds = np.full(peaks.shape, np.nan)
    if profile is not None and len(profile) and peaks.size and "speed_kmh" in profile:
        speeds = np.interp(peaks, profile["distance_m"].to_numpy(float), profile["speed_kmh"].to_numpy(float),
                           left=np.nan, right=np.nan)
    pos = _positions(placed, peaks)
    top_table = table.level_order[-1] if table is not None and table.level_order else None
    top_ride = ride.level_order[-1] if ride is not None else None
    out = []
    for i, r in enumerate(rows):
        is_ride = r.get("kind") == RIDE_KIND or "peak_mps2" in r
        speed = float(speeds[i]) if np.isfinite(speeds[i]) else None
        if is_ride:
            confidence = "measured"  # model-free: the acceleration itself
        else:
            confidence = _confidence(_KIND_MEASURE.get(r["kind"], "versine_10m"), tuple(band_m),
                                     None if speed is None else round(speed), r["channel"])
        lat = lon = None
        if pos is not None:
            lat, lon = float(pos[0][i]), float(pos[1][i])
        out.append(ReportException(
            peak_m=float(r["peak_m"]), start_m=float(r["start_m"]), end_m=float(r["end_m"]), channel=r["channel"],
            measure=r["kind"], level=r["level"],
            peak_value=float(r["peak_mps2"] if is_ride else r["peak_mm"]),
            threshold=float(r["threshold_mps2"] if is_ride else r["threshold_mm"]),
            unit="m/s^2" if is_ride else "mm", speed_kmh=speed, lat_deg=lat, lon_deg=lon,
            nearest_station=_nearest_station(placed, float(r["peak_m"])),
            section=_section(placed, float(r["peak_m"])), confidence=confidence,
            urgent=(r["level"] == top_ride) if is_ride else (r["level"] == top_table), source=source))
    out.sort(key=lambda e: (e.peak_m, e.channel, e.measure))
    return out


def channel_meta(measure_set: str, table, ride, resolution: list[dict]) -> list[dict[str, Any]]:
    """What each plotted channel of a measure set is: label, unit, limits, resolution note.

    Parameters
    ----------
    measure_set : str
    table : ToleranceTable or None
        The line's limits.
    ride : RideThresholds
    resolution : list of dict
        The resolution statement (``AnalysisResult.measures["resolution"]``).

    Returns
    -------
    list of dict
        ``column, label, unit, channel, kind, limits, note``: the measure set's channels, then the two
        ride-quality channels; ``limits`` = ``{"level", "value", "rank"}`` (lines at +-value).
    """
    notes = {r["column"]: r["note"] for r in resolution}
    out = [{"column": spec.column, "label": spec.label, "unit": spec.unit, "channel": spec.channel,
            "kind": spec.kind, "limits": _limits(table, spec.channel, spec.kind), "note": notes.get(spec.column, "")}
           for spec in MEASURE_SETS[measure_set]]
    for channel, column in RIDE_COLUMNS.items():
        lim = [{"level": lv["name"], "value": float(lv["limit_mps2"]), "rank": ride.level_order.index(lv["name"])}
               for lv in ride.levels if lv["channel"] == channel]
        out.append({"column": column, "label": f"ride {channel} 0.4-10 Hz", "unit": "m/s^2", "channel": channel,
                    "kind": RIDE_KIND, "limits": lim,
                    "note": "car-body acceleration, model-free" + ("" if ride.confirmed else "; thresholds UNCONFIRMED")})
    return out


def _channels(frame: pd.DataFrame, measure_set: str, table, ride, resolution: list[dict]) -> list[ReportChannel]:
    dist = frame["distance_m"].to_numpy(float)
    out = []
    for c in channel_meta(measure_set, table, ride, resolution):
        if c["column"] not in frame:
            continue
        values = frame[c["column"]].to_numpy(float)
        if c["kind"] == RIDE_KIND and not np.isfinite(values).any():
            continue
        out.append(ReportChannel(c["column"], c["label"], c["unit"], c["channel"], dist, values, c["limits"],
                                 c["note"], kind=c["kind"]))
    return out


def _stations(line) -> list[dict[str, Any]]:
    return [] if line is None else [{"code": s.code, "name": s.name, "chainage_m": float(s.chainage_m)}
                                    for s in line.stations]


def report_from_analysis(result, *, line=None, metadata: dict | None = None, run_id: Any = None,
                         title: str | None = None) -> ReportData:
    """Exception report of one analysed run.

    Parameters
    ----------
    result : trackscope.pipeline.AnalysisResult
    line : Line, optional
        The line the run was analysed on.
    metadata : dict, optional
        Run metadata (spec section 2): date, direction, vehicle, device.
    run_id : optional
        Printed in the header.
    title : str, optional

    Returns
    -------
    ReportData
    """
    meta = dict(metadata or {})
    summary = result.summary or {}
    table = line.tolerance_table() if line is not None else None
    ride = ride_thresholds((getattr(line, "measures", None) or {}).get("ride_thresholds"))
    band_m = tuple((summary.get("options") or {}).get("band_m") or (6.0, 60.0))
    measures = result.measures or {}
    measure_set = measures.get("measure_set") or (line.measure_set() if line is not None else "jp-versine")
    frame = result.channels if result.channels is not None else pd.DataFrame({"distance_m": []})
    exc = exceptions_from(list(result.exceedances) + list(result.ride_exceedances), line=line,
                          referenced=result.referenced, table=table, ride=ride, profile=result.profile, band_m=band_m)
    notes = []
    if not result.referenced:
        notes.append("positions are distance travelled from the log start, not line chainage")
    notes += [r["note"] for r in measures.get("resolution", [])]
    notes += list(measures.get("notes", [])) + list(result.warnings)
    date = str(meta.get("started_at") or meta.get("start_time") or meta.get("date") or meta.get("recorded_at") or "")
    vehicle = meta.get("vehicle")
    vehicle = vehicle if isinstance(vehicle, str) else str(summary.get("vehicle") or "")
    return ReportData(
        kind="run", title=title or f"Track exception report{'' if run_id is None else f' - run {run_id}'}",
        line_code=getattr(line, "code", "") or "", line_name=getattr(line, "name", "") or "",
        direction=str(summary.get("direction") or meta.get("direction") or ""), date=date, vehicle=vehicle,
        measure_set=measure_set, tolerance=None if table is None else table.to_dict(),
        ride_thresholds=ride.to_dict(), exceptions=exc, channels=_channels(frame, measure_set, table, ride,
                                                                           measures.get("resolution", [])),
        stations=_stations(line), notes=notes,
        meta={"run_id": run_id, "algorithm_version": summary.get("algorithm_version"),
              "device": (meta.get("device") or {}).get("model") if isinstance(meta.get("device"), dict) else meta.get("device"),
              "band_m": list(band_m), "referenced": bool(result.referenced)})


def report_from_profile(profile: pd.DataFrame, *, line, period: str = "", title: str | None = None,
                        extra_exceptions: Iterable[ReportException] = (), band_m=(6.0, 60.0),
                        source_note: str = "", ride_frame: pd.DataFrame | None = None) -> ReportData:
    """Exception report of a line's condition (e.g. the fused condition, log-format spec section 4).

    Parameters
    ----------
    profile : DataFrame
        ``distance_m`` (chainage, uniform grid), ``vertical_mm``, ``lateral_mm`` and optionally
        ``speed_kmh`` (NaN when unknown: then the line speed is used for speed-banded rows).
    line : Line
    period : str
        ``"2026-09-01 .. 2026-12-01"``.
    title : str, optional
    extra_exceptions : iterable of ReportException
        Rows from elsewhere (e.g. ride exceedances of the period's runs, each with its ``source``).
    band_m : (float, float)
        Band of the profile, m.
    source_note : str
        What the profile is (``"fused condition of 12 runs"``), printed in the header.
    ride_frame : DataFrame, optional
        ``distance_m`` + ride columns to plot (e.g. the latest run's).

    Returns
    -------
    ReportData
    """
    pos = profile["distance_m"].to_numpy(float)
    speed = profile["speed_kmh"].to_numpy(float) if "speed_kmh" in profile else np.full(pos.shape, np.nan)
    line_speed = np.asarray(line.speed_limit_at(pos), float) if pos.size else pos
    speed = np.where(np.isfinite(speed), speed, line_speed)
    table = line.tolerance_table()
    ride = ride_thresholds((line.measures or {}).get("ride_thresholds"))
    m = compute_measures(pos, profile["vertical_mm"].to_numpy(float), profile["lateral_mm"].to_numpy(float), speed,
                         measure_set=line.measure_set(), table=table, analysed_band_m=band_m,
                         in_curve=np.abs(np.asarray(line.curvature_at(pos), float)) > 0 if pos.size else None,
                         line_speed_kmh=line_speed)
    frame = pd.DataFrame({"distance_m": pos, **m.channels})
    if ride_frame is not None:
        for col in RIDE_COLUMNS.values():
            if col in ride_frame:
                frame[col] = np.interp(pos, ride_frame["distance_m"].to_numpy(float), ride_frame[col].to_numpy(float),
                                       left=np.nan, right=np.nan)
    prof = pd.DataFrame({"distance_m": pos, "speed_kmh": speed})
    exc = exceptions_from(m.exceedances, line=line, referenced=True, table=table, ride=ride, profile=prof, band_m=band_m)
    exc = sorted(exc + list(extra_exceptions), key=lambda e: (e.peak_m, e.channel, e.measure))
    notes = ([source_note] if source_note else []) + [r["note"] for r in m.resolution] + m.notes
    return ReportData(kind="line", title=title or f"Line condition report - {line.code}", line_code=line.code,
                      line_name=line.name, direction="both (up frame)", date=period, vehicle="",
                      measure_set=m.measure_set, tolerance=None if table is None else table.to_dict(),
                      ride_thresholds=ride.to_dict(), exceptions=exc,
                      channels=_channels(frame, m.measure_set, table, ride, m.resolution),
                      stations=_stations(line), notes=notes, meta={"band_m": list(band_m), "referenced": True})


@dataclass
class RunPart:
    """The stretch of a line that a line report takes from one analysed run (e.g. the newest run of a
    section).

    Attributes
    ----------
    start_m, end_m : float
        Chainage range taken from this run, m.
    source : str
        Printed in the exception rows' ``source`` column (e.g. ``"run 12 2026-12-01"``).
    frame : pandas.DataFrame
        The run's channels on its grid: ``distance_m`` (chainage), ``speed_kmh``, the measure set's
        columns (mm) and the ride columns (m/s^2) -- as the analysis stored them.
    measure_set : str
        The set the run was analysed with.
    exceedances : list
        The run's stored exceedances (``Exceedance`` or its ``to_dict()``), in its measure set.
    ride_exceedances : list
        Its ride exceedances (``RideExceedance`` or ``to_dict()``).
    resolution : list of dict
        Its resolution statement (``AnalysisResult.measures["resolution"]``).
    """

    start_m: float
    end_m: float
    source: str
    frame: pd.DataFrame
    measure_set: str
    exceedances: list = field(default_factory=list)
    ride_exceedances: list = field(default_factory=list)
    resolution: list = field(default_factory=list)


def report_from_runs(parts: Iterable[RunPart], *, line, period: str = "", title: str | None = None,
                     band_m=(6.0, 60.0), grid_m: float = 0.25, notes: Iterable[str] = ()) -> ReportData:
    """Exception report of a line assembled from several runs, each over its own stretch.

    Nothing is filtered again: each stretch shows the channels and exceedances its run's analysis
    computed on the run's continuous profile, so the joins between runs create no artefacts (a
    band-pass or chord over a stitched profile would turn the step at a join into a false defect).
    A part analysed with another measure set than the line's current one contributes only its ride
    channels, and a note says so.

    Parameters
    ----------
    parts : iterable of RunPart
        Non-overlapping stretches.
    line : Line
    period : str
        ``"2026-09-01 .. 2026-12-01"``.
    title : str, optional
    band_m : (float, float)
        The estimates' band, m.
    grid_m : float
        Grid of the assembled channels, m.
    notes : iterable of str
        Printed under the header (e.g. which run each section comes from).

    Returns
    -------
    ReportData
    """
    parts = sorted(parts, key=lambda p: p.start_m)
    measure_set = line.measure_set()
    table = line.tolerance_table()
    ride = ride_thresholds((line.measures or {}).get("ride_thresholds"))
    grid = np.arange(float(line.start_m), float(line.end_m) + grid_m / 2, grid_m)
    set_columns = [spec.column for spec in MEASURE_SETS[measure_set]]
    columns = ["speed_kmh", *set_columns, *RIDE_COLUMNS.values()]
    frame = pd.DataFrame({"distance_m": grid, **{c: np.full(grid.shape, np.nan) for c in columns}})
    exc: list[ReportException] = []
    out_notes = list(notes)
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        inside = (grid >= part.start_m) & ((grid <= part.end_m) if last else (grid < part.end_m))
        src = part.frame["distance_m"].to_numpy(float)
        same_set = part.measure_set == measure_set
        if not same_set:
            out_notes.append(f"{part.source} was analysed with the {part.measure_set} measure set: its "
                             f"{measure_set} channels are missing until it is re-analysed")
        for c in columns:
            if c in part.frame and (same_set or c not in set_columns) and src.size:
                frame.loc[inside, c] = np.interp(grid[inside], src, part.frame[c].to_numpy(float),
                                                 left=np.nan, right=np.nan)

        def _within(rows):
            out = []
            for r in rows:
                peak = float(r["peak_m"] if isinstance(r, dict) else r.peak_m)
                if part.start_m <= peak and (peak <= part.end_m if last else peak < part.end_m):
                    out.append(r)
            return out

        rows = (_within(part.exceedances) if same_set else []) + _within(part.ride_exceedances)
        exc += exceptions_from(rows, line=line, referenced=True, table=table, ride=ride, profile=part.frame,
                               band_m=band_m, source=part.source)
        for r in part.resolution:
            if r.get("note") and r["note"] not in out_notes and same_set:
                out_notes.append(r["note"])
    exc.sort(key=lambda e: (e.peak_m, e.channel, e.measure))
    resolution = next((p.resolution for p in parts if p.measure_set == measure_set), [])
    return ReportData(kind="line", title=title or f"Line condition report - {line.code}", line_code=line.code,
                      line_name=line.name, direction="both (up frame)", date=period, vehicle="",
                      measure_set=measure_set, tolerance=None if table is None else table.to_dict(),
                      ride_thresholds=ride.to_dict(), exceptions=exc,
                      channels=_channels(frame, measure_set, table, ride, resolution),
                      stations=_stations(line), notes=out_notes,
                      meta={"band_m": list(band_m), "referenced": True, "n_runs": len({p.source for p in parts})})


def ride_rows_to_exceedances(rows: Iterable[dict]) -> list[RideExceedance]:
    """Ride exceedances from their ``to_dict()`` form (as stored in a run's summary)."""
    return [RideExceedance(r["channel"], r["level"], float(r["threshold_mps2"]), float(r["start_m"]),
                           float(r["end_m"]), float(r["peak_m"]), float(r["peak_mps2"])) for r in rows]
