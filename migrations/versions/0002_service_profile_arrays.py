"""One table for profile arrays: analysis_arrays + reference_arrays -> profile_arrays (exactly one owner).

Revision ID: 0002_service_profile_arrays
Revises: 0001
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002_service_profile_arrays"
down_revision = "0001"
branch_labels = None
depends_on = None

_COLUMNS = "name, dtype, data"


def upgrade() -> None:
    op.create_table(
        "profile_arrays",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("analysis_id", sa.Integer(), nullable=True),
        sa.Column("reference_id", sa.Integer(), nullable=True),
        sa.Column("name", sa.String(length=50), nullable=False),
        sa.Column("dtype", sa.String(length=10), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.CheckConstraint("(analysis_id IS NULL) <> (reference_id IS NULL)", name=op.f("ck_profile_arrays_one_owner")),
        sa.ForeignKeyConstraint(["analysis_id"], ["analyses.id"],
                                name=op.f("fk_profile_arrays_analysis_id_analyses"), ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["reference_id"], ["reference_recordings.id"],
                                name=op.f("fk_profile_arrays_reference_id_reference_recordings"), ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_profile_arrays")),
        sa.UniqueConstraint("analysis_id", "name", name=op.f("uq_profile_arrays_analysis_id")),
        sa.UniqueConstraint("reference_id", "name", name=op.f("uq_profile_arrays_reference_id")),
    )
    op.execute(f"INSERT INTO profile_arrays (analysis_id, {_COLUMNS}) SELECT analysis_id, {_COLUMNS} FROM analysis_arrays")
    op.execute(f"INSERT INTO profile_arrays (reference_id, {_COLUMNS}) "
               f"SELECT reference_id, {_COLUMNS} FROM reference_arrays")
    op.drop_table("analysis_arrays")
    op.drop_table("reference_arrays")


def downgrade() -> None:
    for owner, table, parent in (("analysis_id", "analysis_arrays", "analyses"),
                                 ("reference_id", "reference_arrays", "reference_recordings")):
        op.create_table(
            table,
            sa.Column("id", sa.Integer(), nullable=False),
            sa.Column(owner, sa.Integer(), nullable=False),
            sa.Column("name", sa.String(length=50), nullable=False),
            sa.Column("dtype", sa.String(length=10), nullable=False),
            sa.Column("data", sa.LargeBinary(), nullable=False),
            sa.ForeignKeyConstraint([owner], [f"{parent}.id"], name=op.f(f"fk_{table}_{owner}_{parent}"),
                                    ondelete="CASCADE"),
            sa.PrimaryKeyConstraint("id", name=op.f(f"pk_{table}")),
            sa.UniqueConstraint(owner, "name", name=op.f(f"uq_{table}_{owner}")),
        )
        op.execute(f"INSERT INTO {table} ({owner}, {_COLUMNS}) SELECT {owner}, {_COLUMNS} FROM profile_arrays "
                   f"WHERE {owner} IS NOT NULL")
    op.drop_table("profile_arrays")
