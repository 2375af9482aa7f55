"""Hardening: login throttle table; runs.content_sha256 (duplicates by content), backfilled from the raw files.

Revision ID: 0003_hardening
Revises: 0002_service_profile_arrays
"""

from __future__ import annotations

import logging

import sqlalchemy as sa
from alembic import op

from trackscope.config import get_settings
from trackscope.db.content import ContentLimitError, scan_file

revision = "0003_hardening"
down_revision = "0002_service_profile_arrays"
branch_labels = None
depends_on = None

log = logging.getLogger("alembic.runtime.migration")


def upgrade() -> None:
    op.create_table(
        "login_throttle",
        sa.Column("key", sa.String(length=200), nullable=False),
        sa.Column("failures", sa.Integer(), nullable=False),
        sa.Column("last_failure_epoch_s", sa.Float(), nullable=False),
        sa.Column("locked_until_epoch_s", sa.Float(), nullable=False),
        sa.PrimaryKeyConstraint("key", name=op.f("pk_login_throttle")),
    )
    with op.batch_alter_table("runs", schema=None) as batch_op:
        batch_op.add_column(sa.Column("content_sha256", sa.String(length=64), nullable=True))
    _backfill_content_hashes()
    with op.batch_alter_table("runs", schema=None) as batch_op:
        batch_op.create_unique_constraint(batch_op.f("uq_runs_content_sha256"), ["content_sha256"])


def _backfill_content_hashes() -> None:
    """Content hashes of the runs stored so far, from their raw files (where the data directory of the
    migrating process has them). Of runs with the same content only the oldest gets the hash."""
    conn = op.get_bind()
    rows = conn.execute(sa.text("SELECT id, sha256 FROM runs ORDER BY id")).all()
    if not rows:
        return
    settings = get_settings()
    seen: set[str] = set()
    for run_id, sha in rows:
        path = settings.data_path / "raw" / sha[:2] / sha
        if not path.is_file():
            continue
        try:
            content = scan_file(path, max_inflated_bytes=2**62, max_lines=2**62)
        except (OSError, ContentLimitError) as exc:
            log.warning("run %s: no content hash (%s)", run_id, exc)
            continue
        if content.sha256 is None or content.sha256 in seen:
            continue
        seen.add(content.sha256)
        conn.execute(sa.text("UPDATE runs SET content_sha256 = :c WHERE id = :i"), {"c": content.sha256, "i": run_id})


def downgrade() -> None:
    with op.batch_alter_table("runs", schema=None) as batch_op:
        batch_op.drop_constraint(batch_op.f("uq_runs_content_sha256"), type_="unique")
        batch_op.drop_column("content_sha256")
    op.drop_table("login_throttle")
