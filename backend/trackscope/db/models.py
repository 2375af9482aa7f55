"""Typed SQLAlchemy 2 ORM of the service (one schema for SQLite and PostgreSQL).

Every schema change goes through an Alembic migration in ``migrations/versions``.

Large numeric arrays (profiles on the 0.25 m grid) are stored as little-endian float32 blobs
(:class:`ProfileArray`, one table for analyses and reference recordings) so that a range request slices
bytes instead of parsing JSON.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    CheckConstraint,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

#: Run / analysis states.
QUEUED, RUNNING, DONE, FAILED = "queued", "running", "done", "failed"
RUN_STATUSES = (QUEUED, RUNNING, DONE, FAILED)


def utcnow() -> dt.datetime:
    """Timezone-aware now (UTC)."""
    return dt.datetime.now(dt.timezone.utc)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON}


TS = DateTime(timezone=True)


# ---------------------------------------------------------------------------------------------- accounts
class User(Base):
    __tablename__ = "users"
    id: Mapped[int] = mapped_column(primary_key=True)
    username: Mapped[str] = mapped_column(String(100), unique=True)
    password_hash: Mapped[str] = mapped_column(String(255))
    role: Mapped[str] = mapped_column(String(20), default="viewer")
    active: Mapped[bool] = mapped_column(Boolean, default=True)
    created_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)


class LoginThrottle(Base):
    """Recent failed logins of one user name (``user:<name>``) or client address (``addr:<ip>``), shared by
    every web process (:mod:`trackscope.auth.throttle`). Times are Unix epoch seconds."""

    __tablename__ = "login_throttle"
    key: Mapped[str] = mapped_column(String(200), primary_key=True)
    failures: Mapped[int] = mapped_column(Integer, default=0)
    last_failure_epoch_s: Mapped[float] = mapped_column(Float, default=0.0)
    locked_until_epoch_s: Mapped[float] = mapped_column(Float, default=0.0)


class Session(Base):
    """A browser login; the cookie holds a random token, the table its SHA-256."""

    __tablename__ = "sessions"
    id: Mapped[int] = mapped_column(primary_key=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    csrf_token: Mapped[str] = mapped_column(String(64))
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    created_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)
    expires_at: Mapped[dt.datetime] = mapped_column(TS)
    user: Mapped[User] = relationship()


class Device(Base):
    """A data logger / phone (from API keys and run metadata)."""

    __tablename__ = "devices"
    id: Mapped[int] = mapped_column(primary_key=True)
    code: Mapped[str] = mapped_column(String(100), unique=True)
    description: Mapped[str | None] = mapped_column(String(255), nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)


class ApiKey(Base):
    """An API key (``ts_<prefix>_<secret>``); only the SHA-256 of the whole key is stored."""

    __tablename__ = "api_keys"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(100))
    prefix: Mapped[str] = mapped_column(String(16), index=True)
    key_hash: Mapped[str] = mapped_column(String(64), unique=True)
    role: Mapped[str] = mapped_column(String(20), default="engineer")
    device_id: Mapped[int | None] = mapped_column(ForeignKey("devices.id", ondelete="SET NULL"), nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)
    revoked_at: Mapped[dt.datetime | None] = mapped_column(TS, nullable=True)
    last_used_at: Mapped[dt.datetime | None] = mapped_column(TS, nullable=True)
    device: Mapped[Device | None] = relationship()


# ---------------------------------------------------------------------------------------------- lines
class Line(Base):
    __tablename__ = "lines"
    id: Mapped[int] = mapped_column(primary_key=True)
    code: Mapped[str] = mapped_column(String(50), unique=True)
    name: Mapped[str] = mapped_column(String(200), default="")
    length_m: Mapped[float | None] = mapped_column(Float, nullable=True)
    definition: Mapped[dict[str, Any]] = mapped_column(JSON)
    #: The line's tolerance tables (trackscope.track.tolerances data model) as JSON.
    tolerances: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    definition_sha256: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)
    updated_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)
    stations: Mapped[list[Station]] = relationship(
        back_populates="line", cascade="all, delete-orphan", order_by="Station.chainage_m"
    )
    sections: Mapped[list[TrackSection]] = relationship(
        back_populates="line", cascade="all, delete-orphan", order_by="TrackSection.start_m"
    )


class Station(Base):
    __tablename__ = "stations"
    __table_args__ = (UniqueConstraint("line_id", "code"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    line_id: Mapped[int] = mapped_column(ForeignKey("lines.id", ondelete="CASCADE"))
    code: Mapped[str] = mapped_column(String(50))
    name: Mapped[str] = mapped_column(String(200), default="")
    chainage_m: Mapped[float] = mapped_column(Float)
    lat_deg: Mapped[float | None] = mapped_column(Float, nullable=True)
    lon_deg: Mapped[float | None] = mapped_column(Float, nullable=True)
    line: Mapped[Line] = relationship(back_populates="stations")


class TrackSection(Base):
    """Station-to-station section of a line (code ``"<from>-<to>"`` in increasing chainage)."""

    __tablename__ = "sections"
    __table_args__ = (UniqueConstraint("line_id", "code"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    line_id: Mapped[int] = mapped_column(ForeignKey("lines.id", ondelete="CASCADE"))
    code: Mapped[str] = mapped_column(String(101))
    from_station: Mapped[str] = mapped_column(String(50))
    to_station: Mapped[str] = mapped_column(String(50))
    start_m: Mapped[float] = mapped_column(Float)
    end_m: Mapped[float] = mapped_column(Float)
    line: Mapped[Line] = relationship(back_populates="sections")


class Vehicle(Base):
    """A stored vehicle parameter set (presets live in code: trackscope.estimation.params.PRESETS)."""

    __tablename__ = "vehicles"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(100), unique=True)
    params: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)


class ReferenceRecording(Base):
    """A track-recording-car reference of a line; the newest is ``is_current``."""

    __tablename__ = "reference_recordings"
    id: Mapped[int] = mapped_column(primary_key=True)
    line_id: Mapped[int] = mapped_column(ForeignKey("lines.id", ondelete="CASCADE"), index=True)
    sha256: Mapped[str] = mapped_column(String(64))
    filename: Mapped[str] = mapped_column(String(255), default="")
    size_bytes: Mapped[int] = mapped_column(Integer, default=0)
    is_current: Mapped[bool] = mapped_column(Boolean, default=True)
    recorded_at: Mapped[str | None] = mapped_column(String(64), nullable=True)
    uploaded_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)
    n_points: Mapped[int] = mapped_column(Integer, default=0)
    start_m: Mapped[float | None] = mapped_column(Float, nullable=True)
    end_m: Mapped[float | None] = mapped_column(Float, nullable=True)
    info: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    line: Mapped[Line] = relationship()
    arrays: Mapped[list[ProfileArray]] = relationship(cascade="all, delete-orphan", passive_deletes=True)


# ---------------------------------------------------------------------------------------------- runs
class Run(Base):
    """One uploaded log. The raw file is kept unchanged under ``<data>/raw`` by its SHA-256.

    ``status`` is the truth about the analysis state; ``claim_token`` + ``heartbeat_at`` identify the
    worker that is analysing it, so that a killed worker's run is picked up again.
    ``current_analysis_id`` points at the analysis whose results are served.
    """

    __tablename__ = "runs"
    __table_args__ = (Index("ix_runs_status_heartbeat", "status", "heartbeat_at"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64), unique=True)
    #: SHA-256 of the decompressed, normalised log text (trackscope.api.content): the same recording
    #: re-gzipped or uncompressed is the same run. Null for runs stored before it was kept.
    content_sha256: Mapped[str | None] = mapped_column(String(64), unique=True, nullable=True)
    filename: Mapped[str] = mapped_column(String(255))
    size_bytes: Mapped[int] = mapped_column(Integer)
    metadata_json: Mapped[dict[str, Any]] = mapped_column("metadata", JSON, default=dict)
    line_code: Mapped[str | None] = mapped_column(String(50), index=True, nullable=True)
    direction: Mapped[str | None] = mapped_column(String(20), nullable=True)
    from_station: Mapped[str | None] = mapped_column(String(50), nullable=True)
    to_station: Mapped[str | None] = mapped_column(String(50), nullable=True)
    device_id: Mapped[int | None] = mapped_column(ForeignKey("devices.id", ondelete="SET NULL"), nullable=True)
    train: Mapped[str | None] = mapped_column(String(100), nullable=True)
    vehicle: Mapped[str | None] = mapped_column(String(100), nullable=True)
    started_at: Mapped[dt.datetime | None] = mapped_column(TS, nullable=True)
    uploaded_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)
    uploaded_by: Mapped[str | None] = mapped_column(String(100), nullable=True)
    status: Mapped[str] = mapped_column(String(20), default=QUEUED)
    stage: Mapped[str | None] = mapped_column(String(20), nullable=True)
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    claim_token: Mapped[str | None] = mapped_column(String(64), nullable=True)
    claimed_by: Mapped[str | None] = mapped_column(String(200), nullable=True)
    heartbeat_at: Mapped[dt.datetime | None] = mapped_column(TS, nullable=True)
    queued_at: Mapped[dt.datetime | None] = mapped_column(TS, nullable=True)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    current_analysis_id: Mapped[int | None] = mapped_column(
        ForeignKey("analyses.id", ondelete="SET NULL", use_alter=True), nullable=True
    )
    device: Mapped[Device | None] = relationship()
    current_analysis: Mapped[Analysis | None] = relationship(foreign_keys=[current_analysis_id])


class Analysis(Base):
    """One analysis of a run: algorithm version, parameters, input hash, status, timings, errors."""

    __tablename__ = "analyses"
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    algorithm_version: Mapped[str] = mapped_column(String(32))
    inputs_hash: Mapped[str] = mapped_column(String(64))
    parameters: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    #: done | failed | superseded
    status: Mapped[str] = mapped_column(String(20))
    trigger: Mapped[str] = mapped_column(String(20), default="upload")
    worker: Mapped[str | None] = mapped_column(String(200), nullable=True)
    reference_id: Mapped[int | None] = mapped_column(
        ForeignKey("reference_recordings.id", ondelete="SET NULL"), nullable=True
    )
    started_at: Mapped[dt.datetime | None] = mapped_column(TS, nullable=True)
    finished_at: Mapped[dt.datetime | None] = mapped_column(TS, nullable=True)
    timings_s: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    warnings: Mapped[list[Any]] = mapped_column(JSON, default=list)
    summary: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    psd: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    referenced: Mapped[bool] = mapped_column(Boolean, default=False)
    #: Profile grid: distance of point i is ``grid_start_m + i * grid_m`` (chainage when referenced).
    grid_start_m: Mapped[float | None] = mapped_column(Float, nullable=True)
    grid_m: Mapped[float | None] = mapped_column(Float, nullable=True)
    n_points: Mapped[int] = mapped_column(Integer, default=0)
    #: Running direction on the line ("up" = increasing chainage), as placed by the pipeline.
    direction: Mapped[str | None] = mapped_column(String(20), nullable=True)
    sections: Mapped[list[SectionResultRow]] = relationship(
        cascade="all, delete-orphan", passive_deletes=True, order_by="SectionResultRow.start_m"
    )
    exceedances: Mapped[list[ExceedanceRow]] = relationship(cascade="all, delete-orphan", passive_deletes=True)
    arrays: Mapped[list[ProfileArray]] = relationship(cascade="all, delete-orphan", passive_deletes=True)


class ProfileArray(Base):
    """One profile column of an analysis or of a reference recording (exactly one owner) as a little-endian
    blob on the owner's grid: float32 values, or ``distance_m`` as float64 when the grid is irregular."""

    __tablename__ = "profile_arrays"
    __table_args__ = (
        UniqueConstraint("analysis_id", "name"),
        UniqueConstraint("reference_id", "name"),
        CheckConstraint("(analysis_id IS NULL) <> (reference_id IS NULL)", name="one_owner"),
    )
    id: Mapped[int] = mapped_column(primary_key=True)
    analysis_id: Mapped[int | None] = mapped_column(ForeignKey("analyses.id", ondelete="CASCADE"), nullable=True)
    reference_id: Mapped[int | None] = mapped_column(
        ForeignKey("reference_recordings.id", ondelete="CASCADE"), nullable=True)
    #: spec section-3 column name (speed_kmh, vertical_mm, ...), an envelope level ``<column>:<stat>16``, or
    #: distance_m (float64) off-grid
    name: Mapped[str] = mapped_column(String(50))
    dtype: Mapped[str] = mapped_column(String(10), default="<f4")
    data: Mapped[bytes] = mapped_column(LargeBinary)


class SectionResultRow(Base):
    """Per-section result of one analysis (SectionResult.to_dict() + indexed headline figures)."""

    __tablename__ = "section_results"
    __table_args__ = (
        UniqueConstraint("analysis_id", "section_code"),
        Index("ix_section_results_line_section", "line_code", "section_code"),
    )
    id: Mapped[int] = mapped_column(primary_key=True)
    analysis_id: Mapped[int] = mapped_column(ForeignKey("analyses.id", ondelete="CASCADE"))
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    line_code: Mapped[str | None] = mapped_column(String(50), nullable=True)
    section_code: Mapped[str] = mapped_column(String(101))
    start_m: Mapped[float] = mapped_column(Float)
    end_m: Mapped[float] = mapped_column(Float)
    covered_m: Mapped[float] = mapped_column(Float, default=0.0)
    sd_max_vertical_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    sd_max_lateral_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    worst_peak_vertical_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    worst_peak_lateral_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    worst_level: Mapped[str | None] = mapped_column(String(50), nullable=True)
    n_exceedances: Mapped[int] = mapped_column(Integer, default=0)
    fra_class: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    max_abs_versine_mm: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    scores: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    #: Full SectionResult.to_dict() (sd_200m, psd, exceedances, ...).
    data: Mapped[dict[str, Any]] = mapped_column(JSON)


class ExceedanceRow(Base):
    __tablename__ = "exceedances"
    id: Mapped[int] = mapped_column(primary_key=True)
    analysis_id: Mapped[int] = mapped_column(ForeignKey("analyses.id", ondelete="CASCADE"), index=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    section_code: Mapped[str | None] = mapped_column(String(101), nullable=True)
    channel: Mapped[str] = mapped_column(String(20))
    kind: Mapped[str] = mapped_column(String(50))
    level: Mapped[str] = mapped_column(String(50))
    threshold_mm: Mapped[float] = mapped_column(Float)
    start_m: Mapped[float] = mapped_column(Float)
    end_m: Mapped[float] = mapped_column(Float)
    peak_m: Mapped[float] = mapped_column(Float)
    peak_mm: Mapped[float] = mapped_column(Float)
    length_m: Mapped[float] = mapped_column(Float)


# ---------------------------------------------------------------------------------------------- jobs
class JobRecord(Base):
    """Outcome of a (nightly or manual) re-analysis job; ``slot`` makes the nightly job run once."""

    __tablename__ = "jobs"
    id: Mapped[int] = mapped_column(primary_key=True)
    kind: Mapped[str] = mapped_column(String(30))
    slot: Mapped[str | None] = mapped_column(String(64), unique=True, nullable=True)
    status: Mapped[str] = mapped_column(String(20), default=RUNNING)
    started_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)
    finished_at: Mapped[dt.datetime | None] = mapped_column(TS, nullable=True)
    n_selected: Mapped[int] = mapped_column(Integer, default=0)
    n_done: Mapped[int] = mapped_column(Integer, default=0)
    n_failed: Mapped[int] = mapped_column(Integer, default=0)
    n_skipped: Mapped[int] = mapped_column(Integer, default=0)
    parallelism: Mapped[int] = mapped_column(Integer, default=1)
    runs_per_min: Mapped[float | None] = mapped_column(Float, nullable=True)
    details: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)


# ---------------------------------------------------------------------------------------------- reports / alerts
class AnalysisMeasures(Base):
    """The measure set's summary of one analysis (issue 12): resolution statement, EN 13848-6 200 m SDs,
    notes, ride-quality thresholds and exceedances. The channels themselves (EN D1/D2, FRA MCOs, ride
    quality) are :class:`ProfileArray` rows of the analysis named after their columns."""

    __tablename__ = "analysis_measures"
    analysis_id: Mapped[int] = mapped_column(ForeignKey("analyses.id", ondelete="CASCADE"), primary_key=True)
    measure_set: Mapped[str] = mapped_column(String(20))
    #: ``AnalysisResult.measures`` (JSON) plus ``columns``: the stored channel columns.
    data: Mapped[dict[str, Any]] = mapped_column(JSON)


class ReportRow(Base):
    """A generated exception report (PDF + CSV in the blob store) of a run or of a line over a period.

    ``key`` identifies it (``run:<id>``, ``line:<code>:<from>:<to>``); a newer generation replaces the row's
    files. ``inputs_digest`` says what it was built from, so a stale one is rebuilt on request.
    """

    __tablename__ = "reports"
    id: Mapped[int] = mapped_column(primary_key=True)
    key: Mapped[str] = mapped_column(String(255), unique=True)
    kind: Mapped[str] = mapped_column(String(10))
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True, nullable=True)
    analysis_id: Mapped[int | None] = mapped_column(ForeignKey("analyses.id", ondelete="SET NULL"), nullable=True)
    line_code: Mapped[str | None] = mapped_column(String(50), index=True, nullable=True)
    period_from: Mapped[str | None] = mapped_column(String(32), nullable=True)
    period_to: Mapped[str | None] = mapped_column(String(32), nullable=True)
    inputs_digest: Mapped[str] = mapped_column(String(64))
    report_version: Mapped[str] = mapped_column(String(16))
    trigger: Mapped[str] = mapped_column(String(20), default="request")
    pdf_sha256: Mapped[str] = mapped_column(String(64))
    csv_sha256: Mapped[str] = mapped_column(String(64))
    pdf_bytes: Mapped[int] = mapped_column(Integer, default=0)
    n_pages: Mapped[int] = mapped_column(Integer, default=0)
    n_exceptions: Mapped[int] = mapped_column(Integer, default=0)
    n_urgent: Mapped[int] = mapped_column(Integer, default=0)
    #: title, measure set, illustrative, sources (runs per section), notes
    summary: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    timings_s: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)


class AlertConfigRow(Base):
    """A line's alert configuration (``trackscope.alerts.AlertConfig`` as JSON), set by an admin."""

    __tablename__ = "alert_configs"
    id: Mapped[int] = mapped_column(primary_key=True)
    line_id: Mapped[int] = mapped_column(ForeignKey("lines.id", ondelete="CASCADE"), unique=True)
    config: Mapped[dict[str, Any]] = mapped_column(JSON)
    updated_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)
    updated_by: Mapped[str | None] = mapped_column(String(100), nullable=True)


class AlertRecordRow(Base):
    """One alert sent (or not) to one target: the event, the outcome, attempts, latency.

    Deduplication reads the ``sent`` rows of the same line, kind, channel, measure and level near the
    event's location; rows outlive the run they came from (``run_id`` set NULL on delete).
    """

    __tablename__ = "alert_records"
    __table_args__ = (Index("ix_alert_records_dedup", "line_code", "kind", "channel", "measure", "level"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    line_code: Mapped[str] = mapped_column(String(50))
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="SET NULL"), index=True, nullable=True)
    analysis_id: Mapped[int | None] = mapped_column(ForeignKey("analyses.id", ondelete="SET NULL"), nullable=True)
    kind: Mapped[str] = mapped_column(String(30))
    channel: Mapped[str] = mapped_column(String(20))
    measure: Mapped[str] = mapped_column(String(50))
    level: Mapped[str] = mapped_column(String(50))
    location_m: Mapped[float] = mapped_column(Float)
    text: Mapped[str] = mapped_column(Text)
    fields: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    target: Mapped[str] = mapped_column(String(500))
    #: sent | failed
    status: Mapped[str] = mapped_column(String(20))
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)
    latency_s: Mapped[float | None] = mapped_column(Float, nullable=True)
