"""PDF exception report (ReportLab): header, tolerance table, exception list, distance plots.

ReportLab was chosen over matplotlib-in-a-PDF because its platypus layer paginates long tables
(repeated header rows) by itself and its vector graphics draw a 20 km, six-channel plot set in well
under a second with no raster images (small files, sharp print). The plots are drawn from a min/max
envelope per horizontal point of the plot, so a single-sample peak is never lost to decimation.
"""

from __future__ import annotations

import datetime as dt
import io
import math
import re
from typing import Any

import numpy as np
from reportlab.graphics.shapes import Drawing, Line, PolyLine, Rect, String
from reportlab.lib import colors
from reportlab.lib.pagesizes import A4, landscape
from reportlab.lib.styles import ParagraphStyle, getSampleStyleSheet
from reportlab.lib.units import mm
from reportlab.platypus import (
    PageBreak,
    Paragraph,
    SimpleDocTemplate,
    Spacer,
    Table,
    TableStyle,
)

from .data import ReportChannel, ReportData, format_km

__all__ = ["pdf_page_count", "render_pdf"]

PAGE = landscape(A4)
MARGIN = 12 * mm
#: Colours per level rank (least to most severe); more levels reuse the last.
LEVEL_COLOURS = [colors.HexColor("#d4a000"), colors.HexColor("#e06000"), colors.HexColor("#c00000"),
                 colors.HexColor("#800080")]
_STYLES = getSampleStyleSheet()
_SMALL = ParagraphStyle("small", parent=_STYLES["Normal"], fontSize=7.5, leading=9)
_WARN = ParagraphStyle("warn", parent=_STYLES["Normal"], fontSize=9, leading=11, textColor=colors.HexColor("#b00000"))
_CELL = ParagraphStyle("cell", parent=_STYLES["Normal"], fontSize=7, leading=8)


def _esc(text: Any) -> str:
    return str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _fmt(x, spec=".1f", empty="") -> str:
    return empty if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def _header(data: ReportData) -> list:
    story = [Paragraph(_esc(data.title), _STYLES["Title"])]
    rows = [
        ["Line", f"{data.line_code} {data.line_name}".strip(), "Direction", data.direction or "-"],
        ["Date" if data.kind == "run" else "Period", data.date or "-", "Vehicle", data.vehicle or "-"],
        ["Measure set", data.measure_set or "-", "Tolerance table",
         (data.tolerance or {}).get("name", "none (no limits: no exceptions)")],
    ]
    extra = [f"{k}: {v}" for k, v in (data.meta or {}).items() if v not in (None, "", [])]
    if extra:
        rows.append(["Details", Paragraph(_esc("; ".join(extra)), _SMALL), "Exceptions", str(len(data.exceptions))])
    else:
        rows.append(["", "", "Exceptions", str(len(data.exceptions))])
    t = Table(rows, colWidths=[30 * mm, 105 * mm, 32 * mm, 100 * mm])
    t.setStyle(TableStyle([("FONTSIZE", (0, 0), (-1, -1), 8.5), ("FONTNAME", (0, 0), (0, -1), "Helvetica-Bold"),
                           ("FONTNAME", (2, 0), (2, -1), "Helvetica-Bold"), ("VALIGN", (0, 0), (-1, -1), "TOP"),
                           ("GRID", (0, 0), (-1, -1), 0.3, colors.grey)]))
    story += [t, Spacer(1, 3 * mm)]
    tol = data.tolerance or {}
    if tol.get("illustrative"):
        story.append(Paragraph("ILLUSTRATIVE tolerance values: not an operator's or a standard's figures. "
                               "Do not use for maintenance decisions.", _WARN))
    ride = data.ride_thresholds or {}
    if ride and not ride.get("confirmed", False):
        story.append(Paragraph("Ride-quality thresholds UNCONFIRMED (defaults shipped by phone recorders as "
                               "EN 14363 limits, not checked against the standard): replace with your own.", _WARN))
    if tol:
        story.append(Paragraph(f"<b>Tolerances</b>: {_esc(tol.get('name', ''))} - source: {_esc(tol.get('source', ''))}",
                               _SMALL))
        # one row per (quantity, channel, speed band, track type); the levels side by side, least severe first
        groups: dict[tuple, list[str]] = {}
        for lv in tol.get("levels", []):
            band = lv.get("speed_band_kmh")
            key = (lv["kind"], lv["channel"], f"{band[0]:g}-{band[1]:g}" if band else "any", lv.get("applies_to", "any"))
            groups.setdefault(key, []).append(f"{lv['name']} {lv['limit_mm']:.2f} mm")
        if ride:
            for lv in ride.get("levels", []):
                groups.setdefault(("ride 0.4-10 Hz", lv["channel"], "any", "any"), []).append(
                    f"{lv['name']} {lv['limit_mps2']:.2f} m/s2")
        body = [["kind", "channel", "speed band km/h", "applies to", "levels (absolute value over the limit)"]]
        body += [[*key, " | ".join(levels)] for key, levels in groups.items()]
        tt = Table(body, repeatRows=1, hAlign="LEFT")
        tt.setStyle(TableStyle([("FONTSIZE", (0, 0), (-1, -1), 7), ("BACKGROUND", (0, 0), (-1, 0), colors.lightgrey),
                                ("GRID", (0, 0), (-1, -1), 0.25, colors.grey), ("TOPPADDING", (0, 0), (-1, -1), 1),
                                ("BOTTOMPADDING", (0, 0), (-1, -1), 1)]))
        story += [tt]
    if data.notes:
        story.append(Spacer(1, 2 * mm))
        story.append(Paragraph("<b>Notes</b>", _SMALL))
        for n in data.notes:
            story.append(Paragraph("- " + _esc(n), _SMALL))
    return story


def _exception_table(data: ReportData) -> list:
    story = [Spacer(1, 3 * mm), Paragraph(f"Exception list ({len(data.exceptions)})", _STYLES["Heading2"])]
    if not data.exceptions:
        return story + [Paragraph("No exceedance of any level of the tolerance table.", _STYLES["Normal"])]
    head = ["#", "km+m", "lat", "lon", "nearest station", "section", "channel", "measure", "level",
            "peak", "limit", "length m", "speed km/h", "confidence"] + (["source"] if any(e.source for e in data.exceptions) else [])
    rows = [head]
    urgent_rows = []
    for i, e in enumerate(data.exceptions, start=1):
        unit = "m/s2" if e.unit == "m/s^2" else e.unit
        row = [str(i), e.location, _fmt(e.lat_deg, ".6f"), _fmt(e.lon_deg, ".6f"),
               Paragraph(_esc(e.nearest_station), _CELL), e.section, e.channel, e.measure, e.level,
               f"{e.peak_value:+.2f} {unit}", f"{e.threshold:.2f}", f"{e.length_m:.1f}", _fmt(e.speed_kmh, ".0f"),
               e.confidence]
        if len(head) > len(row):
            row.append(Paragraph(_esc(e.source), _CELL))
        rows.append(row)
        if e.urgent:
            urgent_rows.append(i)
    widths = [8, 17, 20, 20, 38, 16, 15, 19, 22, 24, 13, 13, 14, 17] + ([25] if len(head) == 15 else [])
    t = Table(rows, colWidths=[w * mm for w in widths], repeatRows=1)
    style = [("FONTSIZE", (0, 0), (-1, -1), 7), ("BACKGROUND", (0, 0), (-1, 0), colors.lightgrey),
             ("GRID", (0, 0), (-1, -1), 0.25, colors.grey), ("VALIGN", (0, 0), (-1, -1), "MIDDLE"),
             ("TOPPADDING", (0, 0), (-1, -1), 1), ("BOTTOMPADDING", (0, 0), (-1, -1), 1)]
    for r in urgent_rows:
        style += [("BACKGROUND", (0, r), (-1, r), colors.HexColor("#ffd8d8")), ("FONTNAME", (0, r), (-1, r), "Helvetica-Bold")]
    t.setStyle(TableStyle(style))
    return story + [t, Paragraph("Shaded rows: most severe level of the table (urgent). Positions: chainage of the "
                                 "peak; lat/lon from the line's centreline.", _SMALL)]


def _envelope(x: np.ndarray, y: np.ndarray, a: float, b: float, n_bins: int):
    """Min/max envelope of y over n_bins equal bins of [a, b): list of polyline runs [(x, y), ...]."""
    m = (x >= a) & (x < b) & np.isfinite(y)
    if not m.any():
        return []
    xs, ys = x[m], y[m]
    k = np.clip(((xs - a) / (b - a) * n_bins).astype(np.int64), 0, n_bins - 1)
    lo = np.full(n_bins, np.inf)
    hi = np.full(n_bins, -np.inf)
    np.minimum.at(lo, k, ys)
    np.maximum.at(hi, k, ys)
    has = np.isfinite(lo)
    runs, cur = [], []
    centre = a + (np.arange(n_bins) + 0.5) * (b - a) / n_bins
    for i in range(n_bins):
        if not has[i]:
            if cur:
                runs.append(cur)
                cur = []
            continue
        cur.append((centre[i], lo[i]))
        if hi[i] != lo[i]:
            cur.append((centre[i], hi[i]))
    if cur:
        runs.append(cur)
    return runs


def _strip(d: Drawing, ch: ReportChannel, a: float, b: float, x0: float, y0: float, w: float, h: float,
           exceptions, stations) -> None:
    seg = (ch.distance_m >= a) & (ch.distance_m < b) & np.isfinite(ch.values)
    peak = float(np.max(np.abs(ch.values[seg]))) if seg.any() else 0.0
    lim_max = max((lv["value"] for lv in ch.limits), default=0.0)
    yr = max(peak, lim_max * 1.1, 1e-3) * 1.08
    ymap = lambda v: y0 + h / 2 + (v / yr) * (h / 2)  # noqa: E731
    xmap = lambda v: x0 + (v - a) / (b - a) * w  # noqa: E731
    d.add(Rect(x0, y0, w, h, strokeColor=colors.grey, strokeWidth=0.4, fillColor=None))
    d.add(Line(x0, ymap(0), x0 + w, ymap(0), strokeColor=colors.lightgrey, strokeWidth=0.3))
    for km in np.arange(math.ceil(a / 100.0) * 100.0, b, 100.0):
        d.add(Line(xmap(km), y0, xmap(km), y0 + h, strokeColor=colors.HexColor("#eeeeee"), strokeWidth=0.3))
    for s in stations:
        if a <= s["chainage_m"] < b:
            d.add(Line(xmap(s["chainage_m"]), y0, xmap(s["chainage_m"]), y0 + h, strokeColor=colors.blue,
                       strokeWidth=0.4, strokeDashArray=[1, 2]))
    for lv in ch.limits:
        col = LEVEL_COLOURS[min(int(lv.get("rank", 0)), len(LEVEL_COLOURS) - 1)]
        for sgn in (1, -1):
            yy = ymap(sgn * lv["value"])
            if y0 <= yy <= y0 + h:
                d.add(Line(x0, yy, x0 + w, yy, strokeColor=col, strokeWidth=0.5, strokeDashArray=[3, 2]))
    for run in _envelope(ch.distance_m, ch.values, a, b, int(w)):
        pts = []
        for xv, yv in run:
            pts += [xmap(xv), ymap(yv)]
        if len(pts) == 2:
            pts += pts
        d.add(PolyLine(pts, strokeColor=colors.black, strokeWidth=0.45))
    for e in exceptions:
        if e.channel == ch.channel and a <= e.peak_m < b and _belongs(e, ch):
            xx = xmap(e.peak_m)
            d.add(Line(xx, y0 + h - 5, xx, y0 + h, strokeColor=colors.red, strokeWidth=1.2))
    d.add(String(x0 + 2, y0 + h - 8, f"{ch.label} [{ch.unit}]", fontSize=7, fontName="Helvetica-Bold"))
    d.add(String(x0 + w - 2, y0 + h - 8, f"+-{yr:.2f}", fontSize=6, textAnchor="end", fillColor=colors.grey))


def _belongs(e, ch: ReportChannel) -> bool:
    """An exception is marked on the strip of the quantity it was found on (SD segments on D1)."""
    return e.measure == ch.kind or (e.measure == "sd_200m" and ch.kind == "d1_peak")


def _plot_pages(data: ReportData, km_per_page: float) -> list:
    extent = data.extent_m()
    if extent is None or not data.channels:
        return [Paragraph("No analysed distance to plot.", _STYLES["Normal"])]
    step = km_per_page * 1000.0
    a0 = math.floor(extent[0] / 100.0) * 100.0  # pages start where the data starts (to 100 m), not at a page multiple
    story = []
    w_pt = PAGE[0] - 2 * MARGIN
    h_avail = PAGE[1] - 2 * MARGIN - 14  # the frame's own padding (6 pt top and bottom) and a margin
    n = len(data.channels)
    gap = 6.0
    title_h = 16.0
    strip_h = (h_avail - 18 - title_h - gap * n) / n
    a = a0
    while a < extent[1]:
        b = a + step
        d = Drawing(w_pt, h_avail)
        for i, ch in enumerate(data.channels):
            y0 = h_avail - title_h - (i + 1) * (strip_h + gap)
            _strip(d, ch, a, b, 0, y0, w_pt, strip_h, data.exceptions, data.stations)
        for t in np.arange(a, b + 1e-6, 250.0 if km_per_page <= 2 else 500.0):
            x = (t - a) / (b - a) * w_pt
            d.add(String(x, 4, format_km(t), fontSize=6.5, textAnchor="middle"))
        for s in data.stations:
            if a <= s["chainage_m"] < b:
                d.add(String((s["chainage_m"] - a) / (b - a) * w_pt + 2, h_avail - title_h - 6, s["code"],
                              fontSize=6.5, fillColor=colors.blue))
        d.add(String(0, h_avail - 11, f"Continuous distance plot {format_km(a)} - {format_km(b)}  "
                     f"({data.line_code} {data.direction}, {data.date})", fontSize=10, fontName="Helvetica-Bold"))
        story += [PageBreak(), d]
        a = b
    return story


def render_pdf(data: ReportData, *, km_per_page: float = 2.0) -> bytes:
    """Render the report to PDF bytes.

    Parameters
    ----------
    data : ReportData
    km_per_page : float
        Chainage per plot page, km.

    Returns
    -------
    bytes
        The PDF document.
    """
    if not (0.1 <= km_per_page <= 50):
        raise ValueError("km_per_page must be between 0.1 and 50")
    buf = io.BytesIO()
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")

    def footer(canvas, doc):
        canvas.saveState()
        canvas.setFont("Helvetica", 7)
        canvas.drawString(MARGIN, 6 * mm, f"TrackScope - {data.line_code} - {data.date} - generated {stamp}")
        canvas.drawRightString(PAGE[0] - MARGIN, 6 * mm, f"page {doc.page}")
        canvas.restoreState()

    doc = SimpleDocTemplate(buf, pagesize=PAGE, leftMargin=MARGIN, rightMargin=MARGIN, topMargin=MARGIN,
                            bottomMargin=MARGIN, title=data.title, author="TrackScope",
                            subject=f"{data.line_code} {data.date}")
    story = _header(data) + _exception_table(data) + _plot_pages(data, km_per_page)
    doc.build(story, onFirstPage=footer, onLaterPages=footer)
    return buf.getvalue()


_PAGES_COUNT = re.compile(rb"/Count (\d+)[^>]*/Type /Pages|/Type /Pages[^>]*/Count (\d+)")


def pdf_page_count(pdf: bytes) -> int:
    """Number of pages of a PDF written by :func:`render_pdf` (from its uncompressed page tree).

    ReportLab writes one flat ``/Type /Pages`` dictionary whose ``/Count`` is the page count; this reads
    it without a PDF parser (the service stores the count with the report).

    Parameters
    ----------
    pdf : bytes

    Returns
    -------
    int
        0 when no page tree is found.
    """
    counts = [int(a or b) for a, b in _PAGES_COUNT.findall(pdf)]
    return max(counts, default=0)
