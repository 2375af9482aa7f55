"""ORM of the fused line condition (issue 9): state, its runs, maintenance events, change flags, snapshots.

Schema in migration ``0005_fusion``.  The fused state of a line is the sufficient statistics of
:class:`trackscope.fusion.core.FusionState` (float64, exact: a run's contribution can be taken out
again), stored in chunks of the line's grid (one per section) so that a run updates only the chunks
it covers; ``version`` is an optimistic lock (two workers updating one line: the second retries).
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import Boolean, Float, ForeignKey, Index, Integer, LargeBinary, String, Text, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column, relationship

from trackscope.db.models import TS, Base, utcnow


class ConditionState(Base):
    """The fused condition of one line (its grid, options, version of the fusion that built it)."""

    __tablename__ = "condition_states"
    id: Mapped[int] = mapped_column(primary_key=True)
    line_id: Mapped[int] = mapped_column(ForeignKey("lines.id", ondelete="CASCADE"), unique=True)
    #: trackscope.worker.condition.FUSION_VERSION of the code that built the state
    fusion_version: Mapped[str] = mapped_column(String(32))
    options: Mapped[dict[str, Any]] = mapped_column(default=dict)
    grid_start_m: Mapped[float] = mapped_column(Float)
    grid_m: Mapped[float] = mapped_column(Float)
    n_points: Mapped[int] = mapped_column(Integer)
    t_ref_days: Mapped[float | None] = mapped_column(Float, nullable=True)
    #: optimistic lock: every write increments it, a write that finds another value retries
    version: Mapped[int] = mapped_column(Integer, default=0)
    #: a contribution is out of date (a run re-analysed or deleted): recompute at the next chance
    stale: Mapped[bool] = mapped_column(Boolean, default=False)
    n_runs: Mapped[int] = mapped_column(Integer, default=0)
    updated_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)
    chunks: Mapped[list[ConditionChunk]] = relationship(cascade="all, delete-orphan", passive_deletes=True,
                                                        order_by="ConditionChunk.i0")


class ConditionChunk(Base):
    """Grid points ``[i0, i1)`` of a state's accumulators (``numpy.savez_compressed`` bytes)."""

    __tablename__ = "condition_chunks"
    __table_args__ = (UniqueConstraint("state_id", "i0"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    state_id: Mapped[int] = mapped_column(ForeignKey("condition_states.id", ondelete="CASCADE"))
    i0: Mapped[int] = mapped_column(Integer)
    i1: Mapped[int] = mapped_column(Integer)
    data: Mapped[bytes] = mapped_column(LargeBinary)


class ConditionRun(Base):
    """What the fusion decided about one run of the line (trackscope.fusion.core.RunRecord)."""

    __tablename__ = "condition_runs"
    __table_args__ = (UniqueConstraint("state_id", "run_id"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    state_id: Mapped[int] = mapped_column(ForeignKey("condition_states.id", ondelete="CASCADE"), index=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    analysis_id: Mapped[int | None] = mapped_column(ForeignKey("analyses.id", ondelete="SET NULL"), nullable=True)
    time_days: Mapped[float] = mapped_column(Float)
    i0: Mapped[int] = mapped_column(Integer)
    i1: Mapped[int] = mapped_column(Integer)
    excluded: Mapped[bool] = mapped_column(Boolean, default=False)
    checked: Mapped[bool] = mapped_column(Boolean, default=False)
    included: Mapped[dict[str, Any]] = mapped_column(default=dict)
    inflation: Mapped[dict[str, Any]] = mapped_column(default=dict)
    weight_share: Mapped[dict[str, Any]] = mapped_column(default=dict)
    reasons: Mapped[list[Any]] = mapped_column(default=list)
    stats: Mapped[dict[str, Any]] = mapped_column(default=dict)
    #: the full warp (knots, shifts) so that the contribution can be rebuilt exactly
    warp: Mapped[dict[str, Any]] = mapped_column(default=dict)
    chainage_sd_m: Mapped[float] = mapped_column(Float, default=1.0)
    added_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)


class MaintenanceEvent(Base):
    """An intervention on a stretch of a line (tamping, renewal ...): runs before it no longer count there."""

    __tablename__ = "maintenance_events"
    id: Mapped[int] = mapped_column(primary_key=True)
    line_id: Mapped[int] = mapped_column(ForeignKey("lines.id", ondelete="CASCADE"), index=True)
    section_code: Mapped[str | None] = mapped_column(String(101), nullable=True)
    start_m: Mapped[float] = mapped_column(Float)
    end_m: Mapped[float] = mapped_column(Float)
    performed_at: Mapped[dt.datetime] = mapped_column(TS)
    kind: Mapped[str] = mapped_column(String(50), default="maintenance")
    note: Mapped[str] = mapped_column(Text, default="")
    created_by: Mapped[str | None] = mapped_column(String(100), nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)


class ChangeFlag(Base):
    """A departure of a run from the fused state (``departure``) or a step change in a section (``step_change``)."""

    __tablename__ = "change_flags"
    __table_args__ = (Index("ix_change_flags_line_peak", "line_id", "peak_m"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    line_id: Mapped[int] = mapped_column(ForeignKey("lines.id", ondelete="CASCADE"))
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), nullable=True, index=True)
    kind: Mapped[str] = mapped_column(String(20), default="departure")
    section_code: Mapped[str | None] = mapped_column(String(101), nullable=True)
    channel: Mapped[str] = mapped_column(String(20))
    start_m: Mapped[float] = mapped_column(Float)
    end_m: Mapped[float] = mapped_column(Float)
    peak_m: Mapped[float] = mapped_column(Float)
    location: Mapped[str] = mapped_column(String(32))
    size_mm: Mapped[float] = mapped_column(Float)
    versine_size_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    z: Mapped[float | None] = mapped_column(Float, nullable=True)
    p_value: Mapped[float] = mapped_column(Float)
    significant: Mapped[bool] = mapped_column(Boolean, default=False)
    confirmed_by: Mapped[list[Any]] = mapped_column(default=list)
    detected_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)
    data: Mapped[dict[str, Any]] = mapped_column(default=dict)


class ConditionSnapshot(Base):
    """A section's fused 200 m SD and peak versine at one time (the series behind trend and forecast)."""

    __tablename__ = "condition_snapshots"
    __table_args__ = (Index("ix_condition_snapshots_line_section", "line_id", "section_code", "time_days"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    line_id: Mapped[int] = mapped_column(ForeignKey("lines.id", ondelete="CASCADE"))
    section_code: Mapped[str] = mapped_column(String(101))
    time_days: Mapped[float] = mapped_column(Float)
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="SET NULL"), nullable=True)
    n_runs: Mapped[int] = mapped_column(Integer, default=0)
    vertical_sd_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    lateral_sd_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    vertical_sd_sigma_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    lateral_sd_sigma_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    vertical_peak_versine_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    lateral_peak_versine_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    taken_at: Mapped[dt.datetime] = mapped_column(TS, default=utcnow)
