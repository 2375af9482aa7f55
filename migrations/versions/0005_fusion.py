"""Fused line condition (issue 9): states + chunks, their runs, maintenance events, change flags, snapshots.

Revision ID: 0005_fusion
Revises: 0004_reports
Create Date: 2026-12-17
"""
from __future__ import annotations

from alembic import op
import sqlalchemy as sa


revision = '0005_fusion'
down_revision = '0004_reports'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('condition_states',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('line_id', sa.Integer(), nullable=False),
    sa.Column('fusion_version', sa.String(length=32), nullable=False),
    sa.Column('options', sa.JSON(), nullable=False),
    sa.Column('grid_start_m', sa.Float(), nullable=False),
    sa.Column('grid_m', sa.Float(), nullable=False),
    sa.Column('n_points', sa.Integer(), nullable=False),
    sa.Column('t_ref_days', sa.Float(), nullable=True),
    sa.Column('version', sa.Integer(), nullable=False),
    sa.Column('stale', sa.Boolean(), nullable=False),
    sa.Column('n_runs', sa.Integer(), nullable=False),
    sa.Column('updated_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['line_id'], ['lines.id'], name=op.f('fk_condition_states_line_id_lines'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_condition_states')),
    sa.UniqueConstraint('line_id', name=op.f('uq_condition_states_line_id'))
    )
    op.create_table('maintenance_events',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('line_id', sa.Integer(), nullable=False),
    sa.Column('section_code', sa.String(length=101), nullable=True),
    sa.Column('start_m', sa.Float(), nullable=False),
    sa.Column('end_m', sa.Float(), nullable=False),
    sa.Column('performed_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('kind', sa.String(length=50), nullable=False),
    sa.Column('note', sa.Text(), nullable=False),
    sa.Column('created_by', sa.String(length=100), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['line_id'], ['lines.id'], name=op.f('fk_maintenance_events_line_id_lines'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_maintenance_events'))
    )
    with op.batch_alter_table('maintenance_events', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_maintenance_events_line_id'), ['line_id'], unique=False)

    op.create_table('change_flags',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('line_id', sa.Integer(), nullable=False),
    sa.Column('run_id', sa.Integer(), nullable=True),
    sa.Column('kind', sa.String(length=20), nullable=False),
    sa.Column('section_code', sa.String(length=101), nullable=True),
    sa.Column('channel', sa.String(length=20), nullable=False),
    sa.Column('start_m', sa.Float(), nullable=False),
    sa.Column('end_m', sa.Float(), nullable=False),
    sa.Column('peak_m', sa.Float(), nullable=False),
    sa.Column('location', sa.String(length=32), nullable=False),
    sa.Column('size_mm', sa.Float(), nullable=False),
    sa.Column('versine_size_mm', sa.Float(), nullable=True),
    sa.Column('z', sa.Float(), nullable=True),
    sa.Column('p_value', sa.Float(), nullable=False),
    sa.Column('significant', sa.Boolean(), nullable=False),
    sa.Column('confirmed_by', sa.JSON(), nullable=False),
    sa.Column('detected_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('data', sa.JSON(), nullable=False),
    sa.ForeignKeyConstraint(['line_id'], ['lines.id'], name=op.f('fk_change_flags_line_id_lines'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['run_id'], ['runs.id'], name=op.f('fk_change_flags_run_id_runs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_change_flags'))
    )
    with op.batch_alter_table('change_flags', schema=None) as batch_op:
        batch_op.create_index('ix_change_flags_line_peak', ['line_id', 'peak_m'], unique=False)
        batch_op.create_index(batch_op.f('ix_change_flags_run_id'), ['run_id'], unique=False)

    op.create_table('condition_chunks',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('state_id', sa.Integer(), nullable=False),
    sa.Column('i0', sa.Integer(), nullable=False),
    sa.Column('i1', sa.Integer(), nullable=False),
    sa.Column('data', sa.LargeBinary(), nullable=False),
    sa.ForeignKeyConstraint(['state_id'], ['condition_states.id'], name=op.f('fk_condition_chunks_state_id_condition_states'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_condition_chunks')),
    sa.UniqueConstraint('state_id', 'i0', name=op.f('uq_condition_chunks_state_id'))
    )
    op.create_table('condition_snapshots',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('line_id', sa.Integer(), nullable=False),
    sa.Column('section_code', sa.String(length=101), nullable=False),
    sa.Column('time_days', sa.Float(), nullable=False),
    sa.Column('run_id', sa.Integer(), nullable=True),
    sa.Column('n_runs', sa.Integer(), nullable=False),
    sa.Column('vertical_sd_mm', sa.Float(), nullable=True),
    sa.Column('lateral_sd_mm', sa.Float(), nullable=True),
    sa.Column('vertical_sd_sigma_mm', sa.Float(), nullable=True),
    sa.Column('lateral_sd_sigma_mm', sa.Float(), nullable=True),
    sa.Column('vertical_peak_versine_mm', sa.Float(), nullable=True),
    sa.Column('lateral_peak_versine_mm', sa.Float(), nullable=True),
    sa.Column('taken_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['line_id'], ['lines.id'], name=op.f('fk_condition_snapshots_line_id_lines'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['run_id'], ['runs.id'], name=op.f('fk_condition_snapshots_run_id_runs'), ondelete='SET NULL'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_condition_snapshots'))
    )
    with op.batch_alter_table('condition_snapshots', schema=None) as batch_op:
        batch_op.create_index('ix_condition_snapshots_line_section', ['line_id', 'section_code', 'time_days'], unique=False)

    op.create_table('condition_runs',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('state_id', sa.Integer(), nullable=False),
    sa.Column('run_id', sa.Integer(), nullable=False),
    sa.Column('analysis_id', sa.Integer(), nullable=True),
    sa.Column('time_days', sa.Float(), nullable=False),
    sa.Column('i0', sa.Integer(), nullable=False),
    sa.Column('i1', sa.Integer(), nullable=False),
    sa.Column('excluded', sa.Boolean(), nullable=False),
    sa.Column('checked', sa.Boolean(), nullable=False),
    sa.Column('included', sa.JSON(), nullable=False),
    sa.Column('inflation', sa.JSON(), nullable=False),
    sa.Column('weight_share', sa.JSON(), nullable=False),
    sa.Column('reasons', sa.JSON(), nullable=False),
    sa.Column('stats', sa.JSON(), nullable=False),
    sa.Column('warp', sa.JSON(), nullable=False),
    sa.Column('chainage_sd_m', sa.Float(), nullable=False),
    sa.Column('added_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['analysis_id'], ['analyses.id'], name=op.f('fk_condition_runs_analysis_id_analyses'), ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['run_id'], ['runs.id'], name=op.f('fk_condition_runs_run_id_runs'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['state_id'], ['condition_states.id'], name=op.f('fk_condition_runs_state_id_condition_states'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_condition_runs')),
    sa.UniqueConstraint('state_id', 'run_id', name=op.f('uq_condition_runs_state_id'))
    )
    with op.batch_alter_table('condition_runs', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_condition_runs_run_id'), ['run_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_condition_runs_state_id'), ['state_id'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('condition_runs', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_condition_runs_state_id'))
        batch_op.drop_index(batch_op.f('ix_condition_runs_run_id'))

    op.drop_table('condition_runs')
    with op.batch_alter_table('condition_snapshots', schema=None) as batch_op:
        batch_op.drop_index('ix_condition_snapshots_line_section')

    op.drop_table('condition_snapshots')
    op.drop_table('condition_chunks')
    with op.batch_alter_table('change_flags', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_change_flags_run_id'))
        batch_op.drop_index('ix_change_flags_line_peak')

    op.drop_table('change_flags')
    with op.batch_alter_table('maintenance_events', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_maintenance_events_line_id'))

    op.drop_table('maintenance_events')
    op.drop_table('condition_states')
