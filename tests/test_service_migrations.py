"""Migrations and models agree (an ``alembic check`` on both databases), and the chain has one head."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from alembic.script import ScriptDirectory

from trackscope.db.models import Base
from trackscope.db.session import alembic_config, get_engine


def test_models_match_the_migrated_schema(database_url):
    """What autogenerate would write for the migrated database is nothing (types compared too)."""
    with get_engine(database_url).connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"compare_type": True, "render_as_batch": True})
        diff = compare_metadata(ctx, Base.metadata)
    assert diff == [], "models and migrations differ (write a migration):\n" + "\n".join(map(str, diff))


def test_one_migration_head_and_the_database_is_at_it(database_url):
    script = ScriptDirectory.from_config(alembic_config(database_url))
    heads = script.get_heads()
    assert len(heads) == 1, f"several migration heads {heads}: re-point down_revision of the newest"
    with get_engine(database_url).connect() as conn:
        assert MigrationContext.configure(conn).get_current_revision() == heads[0]
