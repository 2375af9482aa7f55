"""Engine, sessions and migrations.

One engine per process and database URL. SQLite gets WAL mode, a busy timeout and enforced foreign
keys; PostgreSQL gets ``pool_pre_ping`` so that a database restart costs one reconnect, not an error.

The pool has :attr:`~trackscope.config.Settings.db_pool_size` connections and no overflow: the web
process admits no more requests at once than that (:mod:`trackscope.api.admission`), so a request never
waits long for a connection; if one does, it waits ``TRACKSCOPE_DB_POOL_TIMEOUT_S`` and gets a 503, not
a 30 s stall and a 500.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import threading
from collections.abc import Iterator
from pathlib import Path

from alembic import command
from alembic.config import Config
from sqlalchemy import create_engine, event
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session, sessionmaker

from trackscope.config import get_settings, secure_data_dir
from trackscope.resources import migrations_dir

APPLICATION_NAME = "trackscope"

_lock = threading.Lock()
_engines: dict[str, Engine] = {}
_makers: dict[str, sessionmaker[Session]] = {}


def is_sqlite(url: str) -> bool:
    return url.startswith("sqlite")


def make_engine(url: str) -> Engine:
    """Create an engine configured for the service (see module docstring)."""
    s = get_settings()
    pool = {"pool_size": s.db_pool_size, "max_overflow": 0, "pool_timeout": s.db_pool_timeout_s}
    if is_sqlite(url):
        in_memory = ":memory:" in url or url.rstrip("/") in ("sqlite:", "sqlite+pysqlite:")
        busy_s = s.sqlite_busy_timeout_s
        engine = create_engine(url, connect_args={"timeout": busy_s, "check_same_thread": False},
                               **({} if in_memory else pool))

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_conn, _record):  # pragma: no cover - trivial
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute(f"PRAGMA busy_timeout={int(busy_s * 1000)}")
            cur.close()

        return engine
    connect_args = {"application_name": APPLICATION_NAME} if url.startswith("postgresql") else {}
    return create_engine(url, pool_pre_ping=True, connect_args=connect_args, **pool)


def get_engine(url: str | None = None) -> Engine:
    """The process' engine for ``url`` (default: the configured database)."""
    url = url or get_settings().db_url
    with _lock:
        if url not in _engines:
            _engines[url] = make_engine(url)
            _makers[url] = sessionmaker(_engines[url], expire_on_commit=False)
        return _engines[url]


def get_sessionmaker(url: str | None = None) -> sessionmaker[Session]:
    url = url or get_settings().db_url
    get_engine(url)
    return _makers[url]


@contextlib.contextmanager
def session_scope(url: str | None = None) -> Iterator[Session]:
    """A session committed on success and rolled back on error."""
    session = get_sessionmaker(url)()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def dispose_engines() -> None:
    """Close every pooled connection (tests, fork safety)."""
    with _lock:
        for engine in _engines.values():
            engine.dispose()
        _engines.clear()
        _makers.clear()


def _reset_after_fork() -> None:
    # A forked child (e.g. Huey process workers) must not use the parent's pooled connections.
    for engine in list(_engines.values()):
        engine.dispose(close=False)
    _engines.clear()
    _makers.clear()


os.register_at_fork(after_in_child=_reset_after_fork)


def alembic_config(url: str | None = None) -> Config:
    """Alembic configuration for the installed migrations (``trackscope.migrations``) and ``url``."""
    where = migrations_dir()
    cfg = Config(str(where / "alembic.ini"))
    cfg.set_main_option("script_location", str(where))
    cfg.set_main_option("sqlalchemy.url", (url or get_settings().db_url).replace("%", "%%"))
    return cfg


def migrate(url: str | None = None) -> None:
    """Bring the database to the newest schema (``alembic upgrade head``)."""
    url = url or get_settings().db_url
    secure_data_dir()
    lock_fh = None
    if is_sqlite(url):
        path = url.split("///", 1)[-1].split("?", 1)[0]
        if path and path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            # serve and worker may start together on a fresh file: one migrates, the other waits.
            lock_fh = open(f"{path}.migrate.lock", "w")
            fcntl.flock(lock_fh, fcntl.LOCK_EX)
    try:
        _upgrade(url)
    finally:
        if lock_fh is not None:
            lock_fh.close()


def _upgrade(url: str) -> None:
    cfg = alembic_config(url)
    with get_engine(url).begin() as conn:
        if conn.dialect.name == "postgresql":
            # Several workers may start at once: one migrates, the others wait and find nothing to do.
            conn.exec_driver_sql("SELECT pg_advisory_xact_lock(726163)")
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "head")
