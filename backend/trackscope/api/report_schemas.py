"""Request and response bodies of the report, channel, map, measure-set and alert routes (issue 12).

Same conventions as :mod:`trackscope.api.schemas`: chainage in m, track values in mm, ride quality in
m/s^2, times ISO-8601 UTC, NaN as null.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field

from trackscope.api.schemas import Closed, Open

MeasureSetName = Literal["jp-versine", "en13848", "fra"]
Url = Annotated[str, Field(max_length=500)]
Address = Annotated[str, Field(max_length=254)]
LevelName = Annotated[str, Field(min_length=1, max_length=50)]


# ---------------------------------------------------------------------------------------------- reports
class ReportInfo(Closed):
    kind: Literal["run", "line"]
    run_id: int | None
    line: str | None
    period_from: str | None = Field(description="first day of a line report's period (null: open)")
    period_to: str | None = Field(description="last day of a line report's period, inclusive (null: open)")
    created_at: str | None
    trigger: str = Field(description="upload | manual | nightly | request: what generated it")
    report_version: str
    title: str
    measure_set: str
    illustrative: bool = Field(description="limits shown are not a standard's or an operator's confirmed figures")
    tolerance_table: str | None
    n_pages: int
    n_exceptions: int
    n_urgent: int = Field(description="exceptions at the most severe level of their table")
    pdf_bytes: int
    pdf_url: str
    csv_url: str
    timings_s: dict[str, float] = Field(description="build, pdf, csv: seconds spent generating it")
    notes: list[str]


# ---------------------------------------------------------------------------------------------- channels
class ChannelColumn(Closed):
    column: str
    label: str
    unit: str = Field(description='"mm" for the measure set, "m/s^2" for ride quality')
    channel: str = Field(description='"vertical" or "lateral"')
    kind: str = Field(description="tolerance kind it is compared with (versine_10m, d1_peak, mco_31ft, ride_0.4-10Hz)")
    value: list[float | None]
    min: list[float | None] | None
    max: list[float | None] | None
    limits: list[dict[str, Any]] = Field(description="{level, value, rank}: +-value lines of the line's table "
                                                     "(rank 0 = least severe)")
    note: str = Field(description="what the car-body sensor resolves of this measure at the run's speed")


class Channels(Closed):
    measure_set: str
    from_m: float | None
    to_m: float | None
    grid_m: float
    downsampled: bool
    n_points: int
    distance_m: list[float]
    columns: list[ChannelColumn]
    resolution: list[dict[str, Any]]
    ride_thresholds: dict[str, Any] | None
    notes: list[str]


class MeasureSetInfo(Closed):
    name: MeasureSetName
    channels: list[dict[str, str]]


class LineMeasures(Closed):
    line: str
    set: MeasureSetName = Field(description="the set reports, exceedances and pages follow")
    inferred: bool = Field(description="the line names no set: inferred from its tolerance table")
    ride_thresholds: dict[str, Any] | None = Field(description="the line's ride thresholds (null: the defaults)")
    fra_class_spectrum: int | None
    sets: list[MeasureSetInfo]
    requeued: list[int] = Field(default_factory=list, description="runs queued for re-analysis by this change")


class LineMeasuresIn(Closed):
    set: MeasureSetName | None = Field(None, description="null: infer from the tolerance table")
    ride_thresholds: dict[str, Any] | None = Field(None, description="ride thresholds table (track.ride format)")
    fra_class_spectrum: int | None = Field(None, ge=1, le=6)
    reanalyze: bool = Field(True, description="queue the line's analysed runs for re-analysis now (else the "
                                              "nightly job does it)")


# ---------------------------------------------------------------------------------------------- map
class GeometryStation(Closed):
    code: str
    name: str
    chainage_m: float
    lat_deg: float | None
    lon_deg: float | None
    x_m: float
    y_m: float


class LineGeometry(Closed):
    line: str
    name: str
    source: Literal["alignment", "stations", "schematic"] = Field(
        description="alignment polyline of the definition; stations' positions joined by the design curvature; "
                    "or a schematic from the curves alone (no coordinates)")
    georeferenced: bool
    step_m: float
    chainage_m: list[float]
    lat_deg: list[float] | None
    lon_deg: list[float] | None
    x_m: list[float] = Field(description="east of the first point, m (schematic: along the start heading)")
    y_m: list[float] = Field(description="north of the first point, m")
    stations: list[GeometryStation]
    tile_url: str | None = Field(description="configured {z}/{x}/{y} tile URL (TRACKSCOPE_MAP_TILE_URL) or null")
    tile_attribution: str


# ---------------------------------------------------------------------------------------------- alerts
class AlertConfigBody(Closed):
    """A line's alerting (trackscope.alerts.AlertConfig)."""

    enabled: bool = True
    webhook_urls: list[Url] = Field(default_factory=list, max_length=20,
                                    description="incoming-webhook URLs (Slack/Mattermost/Teams compatible JSON)")
    email_to: list[Address] = Field(default_factory=list, max_length=50,
                                    description="recipients (needs TRACKSCOPE_SMTP_HOST)")
    urgent_levels: list[LevelName] | None = Field(None, max_length=50,
                                                  description="levels that alert; null: each table's most severe")
    section_levels: list[LevelName] = Field(default_factory=list, max_length=50,
                                            description="a section whose condition rises to one of these alerts")
    dedup_m: float = Field(20.0, description="same line/channel/measure/level within this distance: not again, m")
    max_attempts: int = Field(4, description="tries per target")
    backoff_s: float = Field(1.0, description="wait before the 2nd try, doubled each time, s")
    timeout_s: float = Field(5.0, description="per webhook request, s")


class AlertConfigOut(Closed):
    line: str
    configured: bool
    config: AlertConfigBody
    updated_at: str | None
    updated_by: str | None
    smtp_configured: bool = Field(description="an SMTP server is configured (e-mail targets can be reached)")


class AlertRecordOut(Closed):
    id: int
    line: str
    run_id: int | None
    kind: str = Field(description="exceedance | section_condition | test")
    channel: str
    measure: str
    level: str
    location_m: float
    text: str
    fields: dict[str, Any]
    target: str = Field(description="the webhook's scheme://host/... (path hidden: it is often the secret) or mailto:")
    status: Literal["sent", "failed"]
    attempts: int
    error: str | None
    created_at: str | None
    latency_s: float | None = Field(description="from the end of the analysis to the outcome, s")


class AlertRecordList(Open):
    items: list[AlertRecordOut]
    total: int
