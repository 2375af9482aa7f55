"""Request and response bodies of the REST API (pydantic), so that the OpenAPI schema documents every field.

Distances in m (line chainage when a run is referenced), values in mm, speeds in km/h, times ISO-8601 UTC.
NaN is sent as null. Result objects that the science layers may extend (section results, PSDs, summaries)
allow extra fields; everything the service itself builds is closed.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from trackscope.auth.roles import Role

RunStatus = Literal["queued", "running", "done", "failed"]
Channel = Literal["vertical", "lateral"]
ChannelChoice = Literal["vertical", "lateral", "both"]
ProfileKind = Literal["profile", "versine"]


class Closed(BaseModel):
    """A body with exactly the declared fields."""

    model_config = ConfigDict(extra="forbid")


class Open(BaseModel):
    """A body whose producer may add fields (kept and passed through)."""

    model_config = ConfigDict(extra="allow")


# ---------------------------------------------------------------------------------------------- service / auth
class Health(Closed):
    status: Literal["ok", "degraded"]
    database: bool = Field(description="the database answered")
    version: str
    algorithm_version: str


class LoginIn(Closed):
    username: str = Field(max_length=100)
    password: str = Field(max_length=4096)


class LoginOut(Closed):
    username: str
    role: Role


class Me(Closed):
    username: str
    role: Role
    csrf_token: str | None = Field(description="the session's CSRF token (null for API keys)")


# ---------------------------------------------------------------------------------------------- runs
class RunUploadForm(Closed):
    """``multipart/form-data`` body of ``POST /api/v1/runs`` (parsed as a stream, documented here)."""

    file: bytes = Field(json_schema_extra={"format": "binary"},
                        description="run log v1 (.csv or .csv.gz), at most TRACKSCOPE_MAX_UPLOAD_MB")
    metadata: str | None = Field(None, description="metadata JSON object (log format v1 section 2), as text or "
                                                   "as a file part")


class ReferenceUploadForm(Closed):
    """``multipart/form-data`` body of ``POST /api/v1/lines/{code}/references``."""

    file: bytes = Field(json_schema_extra={"format": "binary"}, description="recording-car reference CSV (.csv[.gz])")


class RunCreated(Closed):
    id: int
    status: RunStatus
    status_url: str
    duplicate: bool = Field(description="the same file (SHA-256) was uploaded before; this is that run")
    metadata_differs: bool = Field(False, description="duplicate whose sent metadata differs from the stored run's "
                                                      "(nothing was changed: PATCH the run to correct it)")
    message: str | None = Field(None, description="human-readable note for duplicates")
    sha256: str


class RunSummary(Closed):
    id: int
    filename: str
    status: RunStatus
    stage: str | None = Field(description="parse | orient | distance | filter | sections while running")
    progress: float = Field(ge=0.0, le=1.0)
    line: str | None
    direction: str | None
    from_station: str | None
    to_station: str | None
    device: str | None
    train: str | None
    vehicle: str | None
    started_at: str | None
    started_at_utc_offset: str | None = Field(
        description='UTC offset the metadata\'s started_at was written in ("+09:00"); started_at itself is UTC')
    uploaded_at: str | None
    length_km: float | None
    warnings: list[str]
    error: str | None


class RunList(Closed):
    items: list[RunSummary]
    total: int


class AnalysisInfo(Closed):
    id: int
    algorithm_version: str
    started_at: str | None
    finished_at: str | None
    timings_s: dict[str, float]
    referenced: bool
    trigger: str
    parameters: dict[str, Any]


class RunDetail(RunSummary):
    metadata: dict[str, Any]
    sha256: str
    size_bytes: int
    attempts: int
    summary: dict[str, Any]
    analysis: AnalysisInfo | None
    sections: list[str]


class RunQueued(Closed):
    id: int
    status: RunStatus
    status_url: str


class ChannelSeries(Closed):
    value: list[float | None] = Field(description="values (bucket means when downsampled), mm")
    min: list[float | None] | None = Field(description="bucket minima when downsampled, else null")
    max: list[float | None] | None = Field(description="bucket maxima when downsampled, else null")


class Profile(Closed):
    from_m: float | None
    to_m: float | None
    kind: ProfileKind
    grid_m: float
    downsampled: bool
    n_points: int = Field(description="points in the range on the 0.25 m grid")
    distance_m: list[float]
    speed_kmh: list[float | None] | None
    channels: dict[Channel, ChannelSeries]


class ExceedanceOut(Closed):
    channel: str = Field(description='"vertical" or "lateral"')
    kind: str
    level: str
    threshold_mm: float
    start_m: float
    end_m: float
    peak_m: float
    peak_mm: float
    length_m: float
    section: str | None


class LineExceedance(ExceedanceOut):
    run_id: int


class PsdChannel(Open):
    freq_cpm: list[float]
    psd: list[float | None]
    unit: str
    fra_class: int | None = None
    class_curves: dict[str, Any]
    convention: str | None = None


class SectionResultOut(Open):
    """``SectionResult.to_dict()`` of the science layer plus the run id."""

    code: str
    from_station: str
    to_station: str
    start_m: float
    end_m: float
    covered_m: float
    run_id: int


# ---------------------------------------------------------------------------------------------- lines
class StationIn(Open):
    code: str
    name: str | None = None
    chainage_m: float
    lat_deg: float | None = None
    lon_deg: float | None = None


class LineDefinition(Open):
    """A line definition in the JSON form of docs/lines-references-curves.md (``trackscope-line-v1``);
    further keys (curves, speed limits, tolerances, gauge, ...) are checked by the line loader."""

    format: str | None = Field(None, description='"trackscope-line-v1"')
    code: str
    name: str | None = None
    stations: list[StationIn]
    curves: list[dict[str, Any]] | None = None
    speed_limits: list[dict[str, Any]] | None = None
    tolerances: dict[str, Any] | None = None


class StationOut(Closed):
    code: str
    name: str
    chainage_m: float
    lat_deg: float | None
    lon_deg: float | None


class LatestSection(Closed):
    run_id: int
    run_started_at: str | None
    run_recorded_at: str | None = Field(description="the recording's start (UTC); null when unknown: "
                                        "run_started_at is then the upload time")
    run_started_at_utc_offset: str | None = Field(description='UTC offset the recording gave ("+09:00")')
    worst_level: str | None
    sd_max_vertical_mm: float | None
    sd_max_lateral_mm: float | None
    fra_class: dict[str, Any]
    max_abs_versine_mm: dict[str, Any]
    n_exceedances: int


class SectionOut(Closed):
    code: str
    from_station: str
    to_station: str
    start_m: float
    end_m: float
    latest: LatestSection | None


class LineItem(Closed):
    code: str
    name: str
    length_m: float | None
    stations: list[StationOut]
    sections: list[SectionOut]


class LineDetail(LineItem):
    curves: list[dict[str, Any]]
    speed_limits: list[dict[str, Any]]
    tolerances: dict[str, Any] | None
    definition: dict[str, Any]


class SectionInfo(Closed):
    code: str
    from_station: str
    to_station: str
    start_m: float
    end_m: float
    line: str


class SectionHistoryItem(Closed):
    run_id: int
    run_started_at: str | None
    run_recorded_at: str | None = Field(description="the recording's start (UTC); null when unknown: "
                                        "run_started_at is then the upload time")
    run_started_at_utc_offset: str | None = Field(description='UTC offset the recording gave ("+09:00")')
    sd_max_vertical_mm: float | None
    sd_max_lateral_mm: float | None
    worst_peak_vertical_mm: float | None = Field(description="largest |10 m versine| of the section, mm")
    worst_peak_lateral_mm: float | None = Field(description="largest |10 m versine| of the section, mm")
    worst_level: str | None
    fra_class: dict[str, Any]


class ReferenceAvailability(Closed):
    available: bool
    id: int | None
    scores: dict[str, Any] | None


class SectionDetail(Closed):
    section: SectionInfo
    latest: SectionResultOut | None
    history: list[SectionHistoryItem]
    reference: ReferenceAvailability


# ---------------------------------------------------------------------------------------------- references
class ReferenceOut(Closed):
    id: int
    line: str
    filename: str
    sha256: str
    size_bytes: int
    is_current: bool
    uploaded_at: str | None
    n_points: int
    start_m: float | None
    end_m: float | None
    recorded_at: str | None


# ---------------------------------------------------------------------------------------------- vehicles
class VehicleIn(Closed):
    name: str = Field(min_length=1, max_length=100)
    params: dict[str, Any] = Field(description='VehicleParams fields, optionally "base": a preset name')


class VehicleOut(Closed):
    name: str
    preset: bool
    params: dict[str, Any]


class VehicleStored(VehicleOut):
    resolved: dict[str, Any] = Field(description="the complete parameter set the analyses will use")


# ---------------------------------------------------------------------------------------------- admin
class UserIn(Closed):
    username: str
    password: str
    role: Role = "viewer"


class UserCreated(Closed):
    id: int
    username: str
    role: Role


class UserOut(UserCreated):
    active: bool
    created_at: str | None


class ApiKeyIn(Closed):
    name: str
    role: Role = "engineer"
    device: str | None = Field(None, description="device code; runs uploaded with the key get this device")


class ApiKeyOut(Closed):
    id: int
    name: str
    prefix: str
    role: Role
    device: str | None
    created_at: str | None
    revoked_at: str | None
    last_used_at: str | None


class ApiKeyCreated(ApiKeyOut):
    key: str = Field(description="the key itself, shown only in this response")


class JobOut(Closed):
    id: int
    kind: str
    slot: str | None
    status: str
    started_at: str | None
    finished_at: str | None
    n_selected: int
    n_done: int
    n_failed: int
    n_skipped: int
    parallelism: int
    runs_per_min: float | None


class LaneLoad(Closed):
    active: int = Field(description="requests being served")
    waiting: int = Field(description="requests waiting for a slot")
    served: int = Field(description="requests served since start")
    shed: int = Field(description="requests answered 503 (queue full or expected wait too long)")
    served_p50_ms: float | None = Field(description="server-side arrival-to-answer time of served requests, median "
                                                    "over the window")
    served_p99_ms: float | None
    shed_p50_ms: float | None = Field(description="the same for requests answered 503")
    shed_p99_ms: float | None


class ServerLoad(Closed):
    lanes: dict[str, LaneLoad] = Field(description="admission lanes of this web process")
    clients_in_flight: int
    refused_429: int = Field(description="requests refused for their client's concurrency limit since start")
    validating: int = Field(description="uploads being inspected / validated now")
    db_pool_checked_out: int | None = Field(description="database connections in use (None: not pooled)")
    db_pool_size: int


class ErrorOut(Closed):
    detail: str


def multipart_body(model: type[BaseModel]) -> dict[str, Any]:
    """``openapi_extra`` documenting a route's ``multipart/form-data`` body by ``model`` (routes that parse
    the stream themselves take no body parameter, so FastAPI would not document it)."""
    return {"requestBody": {"required": True,
                            "content": {"multipart/form-data": {"schema": model.model_json_schema()}}}}


def err(description: str) -> dict[str, Any]:
    """An error response (``{"detail": "..."}``) for a route's ``responses``."""
    return {"model": ErrorOut, "description": description}


#: Error responses every authenticated route may give (documented once).
ERRORS = {401: err("no or invalid credentials"), 403: err("role or CSRF token missing"),
          422: err("invalid request (one message)")}
