"""Per-vehicle calibration memory (issue 14): vehicle_calibrations, run_calibrations, calibration_settings.

Revision ID: 0006_calibration
Revises: 0005_fusion
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006_calibration"
down_revision = "0005_fusion"
branch_labels = None
depends_on = None

TS = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "vehicle_calibrations",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("vehicle_key", sa.String(250), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("status", sa.String(20), nullable=False),
        sa.Column("source", sa.String(20), nullable=False),
        sa.Column("preset", sa.String(100), nullable=False),
        sa.Column("n_runs", sa.Integer(), nullable=False),
        sa.Column("record", sa.JSON(), nullable=False),
        sa.Column("created_at", TS, nullable=False),
        sa.Column("decided_by", sa.String(100), nullable=True),
        sa.Column("decided_at", TS, nullable=True),
        sa.Column("note", sa.Text(), nullable=True),
        sa.UniqueConstraint("vehicle_key", "version", name="uq_vehicle_calibration_version"),
    )
    op.create_index("ix_vehicle_calibrations_vehicle_key", "vehicle_calibrations", ["vehicle_key"])
    op.create_table(
        "run_calibrations",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("run_id", sa.Integer(), sa.ForeignKey("runs.id", ondelete="CASCADE"), nullable=False, unique=True),
        sa.Column("analysis_id", sa.Integer(), sa.ForeignKey("analyses.id", ondelete="SET NULL"), nullable=True),
        sa.Column("vehicle_key", sa.String(250), nullable=False),
        sa.Column("preset", sa.String(100), nullable=False),
        sa.Column("estimates", sa.JSON(), nullable=False),
        sa.Column("used", sa.Boolean(), nullable=False),
        sa.Column("contradicts", sa.Boolean(), nullable=False),
        sa.Column("consistency", sa.JSON(), nullable=False),
        sa.Column("version_used", sa.Integer(), nullable=True),
        sa.Column("created_at", TS, nullable=False),
    )
    op.create_index("ix_run_calibrations_vehicle_key", "run_calibrations", ["vehicle_key"])
    op.create_table(
        "calibration_settings",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("scope", sa.String(20), nullable=False),
        sa.Column("key", sa.String(250), nullable=False),
        sa.Column("enabled", sa.Boolean(), nullable=False),
        sa.Column("updated_at", TS, nullable=False),
        sa.Column("updated_by", sa.String(100), nullable=True),
        sa.UniqueConstraint("scope", "key", name="uq_calibration_setting"),
    )


def downgrade() -> None:
    op.drop_table("calibration_settings")
    op.drop_index("ix_run_calibrations_vehicle_key", table_name="run_calibrations")
    op.drop_table("run_calibrations")
    op.drop_index("ix_vehicle_calibrations_vehicle_key", table_name="vehicle_calibrations")
    op.drop_table("vehicle_calibrations")
