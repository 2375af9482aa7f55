"""Reports and alerts (issue 12): generated reports, the measure-set summary of each analysis, alert
configuration per line and alert records.

Revision ID: 0004_reports
Revises: 0003_hardening
"""
from __future__ import annotations

from alembic import op
import sqlalchemy as sa


revision = '0004_reports'
down_revision = '0003_hardening'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('alert_configs',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('line_id', sa.Integer(), nullable=False),
    sa.Column('config', sa.JSON(), nullable=False),
    sa.Column('updated_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('updated_by', sa.String(length=100), nullable=True),
    sa.ForeignKeyConstraint(['line_id'], ['lines.id'], name=op.f('fk_alert_configs_line_id_lines'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_alert_configs')),
    sa.UniqueConstraint('line_id', name=op.f('uq_alert_configs_line_id'))
    )
    op.create_table('alert_records',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('line_code', sa.String(length=50), nullable=False),
    sa.Column('run_id', sa.Integer(), nullable=True),
    sa.Column('analysis_id', sa.Integer(), nullable=True),
    sa.Column('kind', sa.String(length=30), nullable=False),
    sa.Column('channel', sa.String(length=20), nullable=False),
    sa.Column('measure', sa.String(length=50), nullable=False),
    sa.Column('level', sa.String(length=50), nullable=False),
    sa.Column('location_m', sa.Float(), nullable=False),
    sa.Column('text', sa.Text(), nullable=False),
    sa.Column('fields', sa.JSON(), nullable=False),
    sa.Column('target', sa.String(length=500), nullable=False),
    sa.Column('status', sa.String(length=20), nullable=False),
    sa.Column('attempts', sa.Integer(), nullable=False),
    sa.Column('error', sa.Text(), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('latency_s', sa.Float(), nullable=True),
    sa.ForeignKeyConstraint(['analysis_id'], ['analyses.id'], name=op.f('fk_alert_records_analysis_id_analyses'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['run_id'], ['runs.id'], name=op.f('fk_alert_records_run_id_runs'), ondelete='SET NULL'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_alert_records'))
    )
    with op.batch_alter_table('alert_records', schema=None) as batch_op:
        batch_op.create_index('ix_alert_records_dedup', ['line_code', 'kind', 'channel', 'measure', 'level'], unique=False)
        batch_op.create_index(batch_op.f('ix_alert_records_run_id'), ['run_id'], unique=False)

    op.create_table('analysis_measures',
    sa.Column('analysis_id', sa.Integer(), nullable=False),
    sa.Column('measure_set', sa.String(length=20), nullable=False),
    sa.Column('data', sa.JSON(), nullable=False),
    sa.ForeignKeyConstraint(['analysis_id'], ['analyses.id'], name=op.f('fk_analysis_measures_analysis_id_analyses'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('analysis_id', name=op.f('pk_analysis_measures'))
    )
    op.create_table('reports',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('key', sa.String(length=255), nullable=False),
    sa.Column('kind', sa.String(length=10), nullable=False),
    sa.Column('run_id', sa.Integer(), nullable=True),
    sa.Column('analysis_id', sa.Integer(), nullable=True),
    sa.Column('line_code', sa.String(length=50), nullable=True),
    sa.Column('period_from', sa.String(length=32), nullable=True),
    sa.Column('period_to', sa.String(length=32), nullable=True),
    sa.Column('inputs_digest', sa.String(length=64), nullable=False),
    sa.Column('report_version', sa.String(length=16), nullable=False),
    sa.Column('trigger', sa.String(length=20), nullable=False),
    sa.Column('pdf_sha256', sa.String(length=64), nullable=False),
    sa.Column('csv_sha256', sa.String(length=64), nullable=False),
    sa.Column('pdf_bytes', sa.Integer(), nullable=False),
    sa.Column('n_pages', sa.Integer(), nullable=False),
    sa.Column('n_exceptions', sa.Integer(), nullable=False),
    sa.Column('n_urgent', sa.Integer(), nullable=False),
    sa.Column('summary', sa.JSON(), nullable=False),
    sa.Column('timings_s', sa.JSON(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['analysis_id'], ['analyses.id'], name=op.f('fk_reports_analysis_id_analyses'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['run_id'], ['runs.id'], name=op.f('fk_reports_run_id_runs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_reports')),
    sa.UniqueConstraint('key', name=op.f('uq_reports_key'))
    )
    with op.batch_alter_table('reports', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_reports_line_code'), ['line_code'], unique=False)
        batch_op.create_index(batch_op.f('ix_reports_run_id'), ['run_id'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('reports', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_reports_run_id'))
        batch_op.drop_index(batch_op.f('ix_reports_line_code'))

    op.drop_table('reports')
    op.drop_table('analysis_measures')
    with op.batch_alter_table('alert_records', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_alert_records_run_id'))
        batch_op.drop_index('ix_alert_records_dedup')

    op.drop_table('alert_records')
    op.drop_table('alert_configs')
