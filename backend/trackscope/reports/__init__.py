"""Exception reports (PDF for the track supervisor, CSV for tools) from plain report data.

:mod:`.data` (the plain input), :mod:`.build` (from an analysed run or a line's condition),
:mod:`.pdf` (ReportLab rendering), :mod:`.csv_export`. No database: the service stores the bytes.
"""

from .build import RunPart, exceptions_from, report_from_analysis, report_from_profile, report_from_runs
from .csv_export import render_csv
from .data import ReportChannel, ReportData, ReportError, ReportException, format_km
from .pdf import render_pdf

__all__ = ["RunPart", "ReportChannel", "ReportData", "ReportError", "ReportException", "exceptions_from", "format_km",
           "render_csv", "render_pdf", "report_from_analysis", "report_from_profile",
           "report_from_runs"]
