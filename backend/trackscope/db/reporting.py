"""Storage of reports and alerts (issue 12): an analysis' measure-set channels, generated report files,
alert configuration and records, and the read-backs the report builders need.

Callers own the transaction (as in :mod:`trackscope.db.repo`), except :class:`DbAlertStore`, which
commits each record on its own so that a crash mid-dispatch keeps what was sent.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import Any, Callable
from urllib.parse import urlsplit

import numpy as np
import pandas as pd
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from trackscope.alerts import AlertConfig, AlertEvent, AlertRecord
from trackscope.db import arrays, blobstore, repo
from trackscope.db import models as m
from trackscope.db.session import session_scope
from trackscope.pipeline import PROFILE_COLUMNS, AnalysisResult
from trackscope.reports import ReportData, RunPart
from trackscope.track.measures import MEASURE_SETS

#: Bump when the report layout or content changes: stored reports of another version are rebuilt.
REPORT_VERSION = "1"
A = m.ProfileArray


# ---------------------------------------------------------------------------------------------- analysis extras
def analysis_extras(result: AnalysisResult, grid_regular: bool) -> tuple[list[m.ProfileArray], m.AnalysisMeasures | None]:
    """Rows that keep what an analysis computed beyond the spec's profile columns.

    Parameters
    ----------
    result : AnalysisResult
        Its ``channels`` frame (on the profile's grid) and ``measures`` summary.
    grid_regular : bool
        The profile grid is regular: a 4 m envelope level is stored too (long-range reads).

    Returns
    -------
    arrays : list of ProfileArray
        One float32 blob per channel column (EN D1/D2, FRA MCOs, 10 m versines are already profile
        columns, ride quality), plus its envelope level.
    measures : AnalysisMeasures or None
        The measure-set summary with the list of stored ``columns``.
    """
    frame = result.channels
    if frame is None or not len(result.measures or {}):
        return [], None
    out, columns = [], []
    for col in frame.columns:
        if col == "distance_m" or col in PROFILE_COLUMNS:
            continue
        values = frame[col].to_numpy(float)
        out.append(m.ProfileArray(name=col, data=arrays.encode(values)))
        if grid_regular and values.size:
            for stat, level in zip(("mean", "min", "max"), arrays.envelope_level(values)):
                out.append(m.ProfileArray(name=f"{col}:{stat}{arrays.LEVEL}", data=arrays.encode(level)))
        columns.append(col)
    data = repo.jsonable(result.measures)
    data["columns"] = columns
    return out, m.AnalysisMeasures(measure_set=str(data.get("measure_set") or ""), data=data)


def analysis_frame(db: Session, an: m.Analysis, names: list[str]) -> pd.DataFrame:
    """``distance_m`` and the named stored columns of an analysis (NaN for a column not stored)."""
    rows = dict(db.execute(select(A.name, A.data).where(A.analysis_id == an.id,
                                                        A.name.in_([*names, "distance_m"]))).all())
    if "distance_m" in rows:
        dist = arrays.decode(rows["distance_m"], "<f8").astype(float)
    else:
        dist = (an.grid_start_m or 0.0) + (an.grid_m or 0.25) * np.arange(an.n_points, dtype=float)
    data = {"distance_m": dist}
    for n in names:
        if n != "distance_m":
            data[n] = arrays.decode(rows[n]).astype(float) if n in rows else np.full(dist.size, np.nan)
    return pd.DataFrame(data)


def analysis_measures(db: Session, an: m.Analysis) -> dict[str, Any]:
    """The stored measure-set summary of an analysis ({} for analyses made before issue 12)."""
    row = db.get(m.AnalysisMeasures, an.id)
    return dict(row.data) if row is not None else {}


def stored_result(db: Session, an: m.Analysis) -> AnalysisResult:
    """An :class:`~trackscope.pipeline.AnalysisResult` read back from the database, with what the report
    builders use: profile, channels, measures, exceedances and ride exceedances (as dicts), summary,
    warnings. Sections and PSD are left empty."""
    measures = analysis_measures(db, an)
    # the jp-versine set's channels are the profile's versine columns, stored with the profile
    columns = list(dict.fromkeys(measure_set_columns(measures.get("measure_set", "")) + list(measures.get("columns") or [])))
    profile = analysis_frame(db, an, [c for c in PROFILE_COLUMNS if c != "distance_m"])
    channels = analysis_frame(db, an, columns) if measures else None
    exceedances = [{"channel": e.channel, "kind": e.kind, "level": e.level, "threshold_mm": e.threshold_mm,
                    "start_m": e.start_m, "end_m": e.end_m, "peak_m": e.peak_m, "peak_mm": e.peak_mm}
                   for e in sorted(an.exceedances, key=lambda e: e.start_m)]
    return AnalysisResult(profile=profile, referenced=bool(an.referenced), exceedances=exceedances,
                          warnings=[str(w) for w in an.warnings or []], summary=dict(an.summary or {}),
                          timings_s=dict(an.timings_s or {}), channels=channels, measures=measures,
                          ride_exceedances=list(measures.get("ride_exceedances") or []))


def measure_set_columns(measure_set: str) -> list[str]:
    """The channel columns of a measure set (in plotting order)."""
    return [s.column for s in MEASURE_SETS.get(measure_set, [])]


def line_row(db: Session, code: str | None) -> m.Line | None:
    """The stored line with this code, or None."""
    return db.scalar(select(m.Line).where(m.Line.code == code)) if code else None


# ---------------------------------------------------------------------------------------------- which run where
def _newest_first():
    return func.coalesce(m.Run.started_at, m.Run.uploaded_at).desc(), m.Run.id.desc()


def newest_by_section(db: Session, line_code: str, *, since: dt.datetime | None = None,
                      until: dt.datetime | None = None, exclude_run: int | None = None
                      ) -> dict[str, tuple[m.SectionResultRow, m.Run]]:
    """Per section of the line, the current result of the newest run covering it (the section's condition).

    Parameters
    ----------
    since, until : datetime, optional
        Only runs recorded (else uploaded) in ``[since, until)``.
    exclude_run : int, optional
        Leave this run out (the condition "before" it).
    """
    when = func.coalesce(m.Run.started_at, m.Run.uploaded_at)
    q = (select(m.SectionResultRow, m.Run).join(m.Run, m.Run.current_analysis_id == m.SectionResultRow.analysis_id)
         .where(m.SectionResultRow.line_code == line_code).order_by(*_newest_first()))
    if since is not None:
        q = q.where(when >= since)
    if until is not None:
        q = q.where(when < until)
    if exclude_run is not None:
        q = q.where(m.Run.id != exclude_run)
    out: dict[str, tuple[m.SectionResultRow, m.Run]] = {}
    for r, run in db.execute(q).all():
        out.setdefault(r.section_code, (r, run))
    return out


def section_levels_for_alerts(db: Session, run: m.Run, an: m.Analysis) -> tuple[dict[str, str | None],
                                                                                   dict[str, str | None]]:
    """Section conditions this analysis sets, and those before it, for the sections where ``run`` is the
    newest run (only there does the analysis change what the line shows).

    Returns
    -------
    (now, before) : dict, dict
        Section code -> worst level (None = within every level).
    """
    if not run.line_code:
        return {}, {}
    newest = newest_by_section(db, run.line_code)
    others = newest_by_section(db, run.line_code, exclude_run=run.id)
    now, before = {}, {}
    for code, (r, newest_run) in newest.items():
        if newest_run.id != run.id or r.analysis_id != an.id:
            continue
        now[code] = r.worst_level
        before[code] = others[code][0].worst_level if code in others else None
    return now, before


def run_label(run: m.Run) -> str:
    when = run.started_at or run.uploaded_at
    return f"run {run.id}" + (f" {when:%Y-%m-%d}" if when else "")


@dataclass
class LineCondition:
    """What a line report is built from: a continuous profile on the line's chainage (the fused condition of
    log-format spec section 4) or stretches of the newest runs.

    Exactly one of ``profile`` / ``parts`` is set. ``digest`` changes whenever the inputs do (the stored
    report is then rebuilt); ``notes`` say where the data come from.
    """

    digest: str
    notes: list[str]
    parts: list[RunPart] | None = None
    profile: pd.DataFrame | None = None
    ride_frame: pd.DataFrame | None = None
    source_note: str = ""


#: Providers of a fused line condition, tried in order before the newest-run-per-section fallback:
#: ``provider(db, line_row, since, until) -> LineCondition | None``. The fusion feature registers its
#: own (``LINE_CONDITION_PROVIDERS.append(...)``); None means "no fused condition for this line/period".
LINE_CONDITION_PROVIDERS: list[Callable[[Session, m.Line, dt.datetime | None, dt.datetime | None],
                                        LineCondition | None]] = []


def line_condition(db: Session, line: m.Line, since: dt.datetime | None, until: dt.datetime | None
                   ) -> LineCondition | None:
    """The line's condition over a period: a registered fused condition, else the newest run per section.

    Returns None when no analysed run covers any section in the period.
    """
    for provider in LINE_CONDITION_PROVIDERS:
        cond = provider(db, line, since, until)
        if cond is not None:
            return cond
    return newest_runs_condition(db, line, since, until)


def newest_runs_condition(db: Session, line: m.Line, since: dt.datetime | None, until: dt.datetime | None
                          ) -> LineCondition | None:
    """:class:`LineCondition` from the newest run of each section in the period (stored channels)."""
    newest = newest_by_section(db, line.code, since=since, until=until)
    if not newest:
        return None
    parts, notes, used = [], [], []
    frames: dict[int, tuple[pd.DataFrame, dict[str, Any]]] = {}
    for sec in line.sections:
        if sec.code not in newest:
            notes.append(f"section {sec.code}: no analysed run in the period")
            continue
        r, run = newest[sec.code]
        an = db.get(m.Analysis, r.analysis_id)
        if an.id not in frames:
            measures = analysis_measures(db, an)
            names = list(dict.fromkeys(["speed_kmh", *measure_set_columns(measures.get("measure_set", "")),
                                        *measures.get("columns", [])]))
            frames[an.id] = (analysis_frame(db, an, names), measures)
        frame, measures = frames[an.id]
        exceedances = [{"channel": e.channel, "kind": e.kind, "level": e.level, "threshold_mm": e.threshold_mm,
                        "start_m": e.start_m, "end_m": e.end_m, "peak_m": e.peak_m, "peak_mm": e.peak_mm}
                       for e in an.exceedances]
        band = (an.parameters or {}).get("band_m") or (6.0, 60.0)
        parts.append(RunPart(start_m=sec.start_m, end_m=sec.end_m, source=run_label(run), frame=frame,
                             measure_set=measures.get("measure_set") or "jp-versine", exceedances=exceedances,
                             ride_exceedances=list(measures.get("ride_exceedances") or []),
                             resolution=list(measures.get("resolution") or [])))
        notes.append(f"section {sec.code}: {run_label(run)} (band {band[0]:g}-{band[1]:g} m)")
        used.append((sec.code, an.id))
    digest = repo.sha256_json({"kind": "newest-per-section", "line": line.definition_sha256, "used": used,
                               "version": REPORT_VERSION})
    return LineCondition(digest=digest, notes=["newest run per section (no fused condition)", *notes], parts=parts)


# ---------------------------------------------------------------------------------------------- reports
def run_report_key(run_id: int) -> str:
    return f"run:{run_id}"


def line_report_key(line_code: str, period_from: str | None, period_to: str | None) -> str:
    return f"line:{line_code}:{period_from or ''}:{period_to or ''}"


def run_report_digest(an: m.Analysis, line: m.Line | None) -> str:
    """What a run's report depends on: the analysis, the line definition and the report version."""
    return repo.sha256_json({"analysis": an.id, "line": line.definition_sha256 if line else None,
                             "version": REPORT_VERSION})


def get_report(db: Session, key: str) -> m.ReportRow | None:
    return db.scalar(select(m.ReportRow).where(m.ReportRow.key == key))


def save_report(db: Session, key: str, *, kind: str, pdf: bytes, csv_text: str, n_pages: int, data: ReportData,
                digest: str, trigger: str, timings_s: dict[str, float], run_id: int | None = None,
                analysis_id: int | None = None, line_code: str | None = None, period_from: str | None = None,
                period_to: str | None = None) -> tuple[m.ReportRow, list[str]]:
    """Store the files (blob store, by SHA-256) and insert or update the report row.

    Returns
    -------
    (row, unused) : (ReportRow, list of str)
        ``unused``: digests of the files the row referred to before; the caller removes those no
        other row uses after the commit (:func:`discard_unused`).
    """
    pdf_sha, _, _ = blobstore.put_bytes(pdf)
    csv_sha, _, _ = blobstore.put_bytes(csv_text.encode("utf-8"))
    row = get_report(db, key)
    old = []
    if row is None:
        row = m.ReportRow(key=key)
        db.add(row)
    else:
        old = [s for s in (row.pdf_sha256, row.csv_sha256) if s not in (pdf_sha, csv_sha)]
    row.kind, row.run_id, row.analysis_id, row.line_code = kind, run_id, analysis_id, line_code
    row.period_from, row.period_to = period_from, period_to
    row.inputs_digest, row.report_version, row.trigger = digest, REPORT_VERSION, trigger
    row.pdf_sha256, row.csv_sha256, row.pdf_bytes, row.n_pages = pdf_sha, csv_sha, len(pdf), int(n_pages)
    row.n_exceptions = len(data.exceptions)
    row.n_urgent = sum(1 for e in data.exceptions if e.urgent)
    row.summary = repo.jsonable({"title": data.title, "measure_set": data.measure_set, "illustrative": data.illustrative,
                                 "date": data.date, "notes": data.notes[:50],
                                 "tolerance_table": (data.tolerance or {}).get("name")})
    row.timings_s = repo.jsonable(timings_s)
    row.created_at = m.utcnow()
    db.flush()
    return row, old


def prune_line_reports(db: Session, line_code: str, keep: int) -> list[str]:
    """Delete all but the ``keep`` newest stored period reports of a line (the all-runs report is always
    kept), so that requests for ever new periods cannot fill the disk. Returns the digests of their files
    (for :func:`discard_unused` after the flush)."""
    rows = list(db.scalars(select(m.ReportRow).where(
        m.ReportRow.kind == "line", m.ReportRow.line_code == line_code,
        m.ReportRow.key != line_report_key(line_code, None, None)).order_by(m.ReportRow.created_at.desc(),
                                                                             m.ReportRow.id.desc())))
    out = []
    for row in rows[keep:]:
        out += [row.pdf_sha256, row.csv_sha256]
        db.delete(row)
    db.flush()
    return out


def discard_unused(db: Session, digests: list[str]) -> None:
    """Remove report files no report row, run or reference refers to any more."""
    for sha in digests:
        used = db.scalar(select(func.count()).select_from(m.ReportRow).where(
            (m.ReportRow.pdf_sha256 == sha) | (m.ReportRow.csv_sha256 == sha)))
        used = used or db.scalar(select(func.count()).select_from(m.Run).where(m.Run.sha256 == sha))
        used = used or db.scalar(select(func.count()).select_from(m.ReferenceRecording)
                                 .where(m.ReferenceRecording.sha256 == sha))
        if not used:
            blobstore.discard(sha)


# ---------------------------------------------------------------------------------------------- measure set
def set_line_measures(db: Session, line: m.Line, spec: dict[str, Any]) -> tuple[m.Line, bool]:
    """Replace the ``measures`` object of a stored line definition (``{}``: infer the set from the tolerance
    table) through the line loader, which checks it.

    Returns
    -------
    (row, changed) : (Line, bool)
        ``changed``: the definition differs (its runs' analyses are then out of date).

    Raises
    ------
    ValueError
        The loader refuses the measures (one line).
    """
    definition = dict(line.definition or {})
    if spec:
        definition["measures"] = dict(spec)
    else:
        definition.pop("measures", None)
    return repo.upsert_line(db, definition)


def done_runs_of_line(db: Session, code: str) -> list[int]:
    """Ids of the line's runs with results (what a changed line definition makes stale)."""
    return list(db.scalars(select(m.Run.id).where(m.Run.line_code == code, m.Run.status == m.DONE).order_by(m.Run.id)))


# ---------------------------------------------------------------------------------------------- alerts
def alert_config(db: Session, line: m.Line) -> AlertConfig | None:
    """The line's alert configuration, or None when an admin has set none."""
    row = db.scalar(select(m.AlertConfigRow).where(m.AlertConfigRow.line_id == line.id))
    return AlertConfig.from_dict(row.config) if row is not None else None


def set_alert_config(db: Session, line: m.Line, config: AlertConfig, by: str | None) -> m.AlertConfigRow:
    row = db.scalar(select(m.AlertConfigRow).where(m.AlertConfigRow.line_id == line.id))
    if row is None:
        row = m.AlertConfigRow(line_id=line.id, config={})
        db.add(row)
    row.config = config.to_dict()
    row.updated_at = m.utcnow()
    row.updated_by = by
    db.flush()
    return row


class DbAlertStore:
    """:class:`trackscope.alerts.AlertStore` on the ``alert_records`` table (one commit per record)."""

    def __init__(self, url: str | None = None, *, run_id: int | None = None, analysis_id: int | None = None):
        self.url, self.run_id, self.analysis_id = url, run_id, analysis_id

    def already_alerted(self, event: AlertEvent, dedup_m: float) -> bool:
        R = m.AlertRecordRow
        with session_scope(self.url) as db:
            n = db.scalar(select(func.count()).select_from(R).where(
                R.line_code == event.line_code, R.kind == event.kind, R.channel == event.channel,
                R.measure == event.measure, R.level == event.level, R.status == "sent",
                R.location_m >= event.location_m - dedup_m, R.location_m <= event.location_m + dedup_m))
        return bool(n)

    def add(self, record: AlertRecord) -> None:
        ev = record.event
        with session_scope(self.url) as db:
            db.add(m.AlertRecordRow(
                line_code=ev["line_code"], run_id=self.run_id, analysis_id=self.analysis_id, kind=ev["kind"],
                channel=ev["channel"], measure=ev["measure"], level=ev["level"], location_m=float(ev["location_m"]),
                text=ev["text"], fields=repo.jsonable(ev.get("fields") or {}), target=record.target[:500],
                status=record.status, attempts=record.attempts, error=record.error or None,
                latency_s=record.latency_s))


def _iso(t: dt.datetime | None) -> str | None:
    if t is None:
        return None
    return (t if t.tzinfo else t.replace(tzinfo=dt.timezone.utc)).isoformat()


def redact_target(target: str) -> str:
    """``https://hooks.example.org/services/T0/B0/secret`` -> ``https://hooks.example.org/...`` (webhook paths
    carry the credential); ``mailto:`` targets unchanged."""
    if target.startswith("mailto:"):
        return target
    parts = urlsplit(target)
    return f"{parts.scheme}://{parts.hostname or ''}{f':{parts.port}' if parts.port else ''}/..."


def alert_record_dict(r: m.AlertRecordRow) -> dict[str, Any]:
    """An alert record as the API and the CLI show it (target redacted)."""
    return {"id": r.id, "line": r.line_code, "run_id": r.run_id, "kind": r.kind, "channel": r.channel,
            "measure": r.measure, "level": r.level, "location_m": r.location_m, "text": r.text,
            "fields": r.fields or {}, "target": redact_target(r.target), "status": r.status, "attempts": r.attempts,
            "error": r.error, "created_at": _iso(r.created_at), "latency_s": r.latency_s}
