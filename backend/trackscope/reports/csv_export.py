"""Exception list as CSV (one row per exception, the PDF's columns plus the stretch)."""

from __future__ import annotations

import csv
import io

from .data import ReportData

__all__ = ["CSV_COLUMNS", "render_csv"]

CSV_COLUMNS = ("location_kmm", "peak_m", "start_m", "end_m", "length_m", "lat_deg", "lon_deg", "nearest_station",
               "section", "channel", "measure", "level", "peak_value", "threshold", "unit", "speed_kmh",
               "confidence", "urgent", "source")


def render_csv(data: ReportData) -> str:
    """The exception list as CSV text.

    A ``# key: value`` comment block first names the line, date, measure set and tolerance table (and
    says ``illustrative: true`` when the limits are not a standard's or an operator's); then the
    header :data:`CSV_COLUMNS` and one row per exception. Empty cells where a value is unknown.

    Parameters
    ----------
    data : ReportData

    Returns
    -------
    str
    """
    buf = io.StringIO()
    tol = data.tolerance or {}
    for key, value in (("report", data.title), ("line", data.line_code), ("direction", data.direction),
                       ("date", data.date), ("vehicle", data.vehicle), ("measure_set", data.measure_set),
                       ("tolerance_table", tol.get("name", "")), ("illustrative", str(data.illustrative).lower())):
        buf.write(f"# {key}: {str(value).replace(chr(10), ' ')}\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for e in data.exceptions:
        w.writerow([e.location, f"{e.peak_m:.2f}", f"{e.start_m:.2f}", f"{e.end_m:.2f}", f"{e.length_m:.2f}",
                    "" if e.lat_deg is None else f"{e.lat_deg:.7f}", "" if e.lon_deg is None else f"{e.lon_deg:.7f}",
                    e.nearest_station, e.section, e.channel, e.measure, e.level, f"{e.peak_value:.3f}",
                    f"{e.threshold:.3f}", e.unit, "" if e.speed_kmh is None else f"{e.speed_kmh:.1f}",
                    e.confidence, str(e.urgent).lower(), e.source])
    return buf.getvalue()
