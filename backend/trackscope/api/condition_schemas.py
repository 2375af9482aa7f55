"""Request and response bodies of the fused-condition API (issue 9; routes in ``api/routes/condition.py``).

Distances in m (line chainage, up frame), values in mm, times ISO-8601 UTC; NaN is sent as null.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from trackscope.api.schemas import Closed, Open

Channel = Literal["vertical", "lateral"]


class ChangeFlagOut(Closed):
    id: int
    kind: Literal["departure", "step_change"] = Field(
        description="departure: a run departs from the fused state there; step_change: the section's runs before "
                    "and after a date describe different tracks (unrecorded maintenance?)")
    run_id: int | None
    section_code: str | None
    channel: str
    start_m: float
    end_m: float
    peak_m: float
    location: str = Field(description="peak as km+m")
    size_mm: float = Field(description="run minus fused state at the peak (step change: RMS change)")
    versine_size_mm: float | None
    z: float | None
    p_value: float = Field(description="chance of so large a departure without a change (measured tail)")
    significant: bool
    confirmed_by: list[int] = Field(description="other runs departing at the same place in the same direction")
    detected_at: str | None
    details: dict[str, Any] = Field(default_factory=dict)


class ConditionRunOut(Closed):
    """What the fusion decided about one run."""

    run_id: int
    analysis_id: int | None
    started_at: str | None
    included: dict[str, bool]
    excluded: bool
    checked: bool = Field(description="false: too few other runs to check it against")
    reasons: list[str]
    inflation: dict[str, float] = Field(description="factor on the run's variance from its check (1 = as modelled)")
    weight_share: dict[str, float] = Field(description="mean share of the total weight where the run contributes")
    warp: dict[str, Any] = Field(description="chainage correction applied: offset_m, stretch_m_per_km, max_abs_m, "
                                             "knots_m, shift_m")
    stats: dict[str, Any] = Field(description="comparison with the others per channel (cc, gain, z_rms, rms_diff_mm) "
                                              "and per section")
    start_m: float
    end_m: float


class RunCondition(Closed):
    """``GET /api/v1/runs/{id}/condition``: the run's part in its line's fused condition."""

    run_id: int
    line_code: str | None
    fused: bool = Field(description="the run is in the line's fused state")
    decision: ConditionRunOut | None
    flags: list[ChangeFlagOut]


class ChannelSummary(Open):
    """Per channel of a section (``trackscope.fusion.condition.section_condition``)."""


class SectionConditionItem(Closed):
    code: str
    from_station: str
    to_station: str
    start_m: float
    end_m: float
    n_runs: int = Field(description="median number of runs per point")
    vertical: dict[str, Any] | None
    lateral: dict[str, Any] | None
    n_flags: int = Field(description="significant departures flagged in the section")
    step_change: ChangeFlagOut | None


class LineCondition(Closed):
    """``GET /api/v1/lines/{code}/condition``."""

    line_code: str
    available: bool
    fusion_version: str | None
    stale: bool = Field(description="a contribution is out of date; recomputed by the nightly job or on request")
    updated_at: str | None
    n_runs: int
    n_excluded: int
    speed_note: str
    sections: list[SectionConditionItem]
    runs: list[ConditionRunOut]
    flags: list[ChangeFlagOut]


class ConditionSeries(Closed):
    channel: str
    value: list[float | None]
    sd: list[float | None]
    n_runs: list[int | None]
    versine: list[float | None]


class ConditionProfile(Closed):
    """``GET /api/v1/lines/{code}/condition/profile``: the fused profile over a range (downsampled)."""

    line_code: str
    from_m: float | None
    to_m: float | None
    grid_m: float
    downsampled: bool
    n_points: int
    distance_m: list[float]
    speed_kmh: list[float | None]
    channels: dict[str, ConditionSeries]


class SnapshotOut(Closed):
    time: str | None
    time_days: float
    run_id: int | None
    n_runs: int
    vertical_sd_mm: float | None
    lateral_sd_mm: float | None
    vertical_sd_sigma_mm: float | None
    lateral_sd_sigma_mm: float | None
    vertical_peak_versine_mm: float | None
    lateral_peak_versine_mm: float | None


class ForecastOut(Open):
    """Per channel: ``trend`` (slope per year with its 90 % interval ...), ``forecast`` (date the mean trend
    reaches the level, interval where the 90 % band does; null when not bounded), ``level``, ``reason``."""


class SectionConditionDetail(Closed):
    """``GET /api/v1/lines/{code}/condition/sections/{section}``."""

    line_code: str
    section: SectionConditionItem
    repeatability: dict[str, Any] = Field(description="per channel: runs (rms_diff_mm vs the others), pooled_rms_diff_mm, "
                                                      "p95_abs_diff_mm, within_eighth_inch")
    flags: list[ChangeFlagOut]
    series: list[SnapshotOut]
    forecast: dict[str, ForecastOut]
    epoch_start: str | None = Field(description="latest maintenance event of the section (the series starts there)")
    runs: list[ConditionRunOut]


class MaintenanceEventIn(Closed):
    """An intervention; give a section code or a chainage range."""

    section_code: str | None = None
    start_m: float | None = None
    end_m: float | None = None
    performed_at: str = Field(description="ISO-8601 date or date-time with offset (a date means 00:00 UTC)")
    kind: str = Field("maintenance", max_length=50, description="tamping, rail renewal, ...")
    note: str = Field("", max_length=2000)


class MaintenanceEventPatch(Closed):
    performed_at: str | None = None
    kind: str | None = Field(None, max_length=50)
    note: str | None = Field(None, max_length=2000)


class MaintenanceEventOut(Closed):
    id: int
    line_code: str
    section_code: str | None
    start_m: float
    end_m: float
    performed_at: str
    kind: str
    note: str
    created_by: str | None
    created_at: str


class RecomputeOut(Closed):
    line: str
    n_runs: int
    n_excluded: int
    n_flags: int
    n_step_changes: int
