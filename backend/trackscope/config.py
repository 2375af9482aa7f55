"""Service configuration: one pydantic-settings :class:`Settings`, read from ``TRACKSCOPE_*`` variables.

Only the service (db, api, worker and their commands) reads these settings; the numerical layers take
their parameters as arguments.

=================================  ==========================================================  ======================
variable                           meaning                                                     default
=================================  ==========================================================  ======================
``TRACKSCOPE_DATA_DIR``            SQLite file, queue file, raw uploads                         ``./data``
``TRACKSCOPE_DATABASE_URL``        SQLAlchemy URL; ``postgresql+psycopg://...`` in production   SQLite in the data dir
``TRACKSCOPE_QUEUE_URL``           ``sqlite:///path`` (Huey SqliteHuey) or ``redis://...``      ``queue.db`` in data dir
``TRACKSCOPE_QUEUE_NAME``          Huey queue name (several installations on one Redis)         ``trackscope``
``TRACKSCOPE_MAX_UPLOAD_MB``       upload limit, MB (413 above it)                              500
``TRACKSCOPE_NIGHTLY_CRON``        crontab (local time) of the nightly re-analysis              ``0 3 * * *``
``TRACKSCOPE_NIGHTLY_PARALLELISM`` processes the nightly job analyses with                      2
``TRACKSCOPE_HEARTBEAT_S``         interval of the running analysis' heartbeat, s               10
``TRACKSCOPE_STALE_AFTER_S``       a running analysis without heartbeat for this long is        60
                                   picked up again
``TRACKSCOPE_SWEEP_INTERVAL_S``    how often workers look for stale / orphaned runs, s          15
``TRACKSCOPE_MAX_ATTEMPTS``        crashes of one analysis before the run is marked failed      3
``TRACKSCOPE_ANALYSIS_PROCESSES``  embedded worker: analyses run in this many child processes   1
``TRACKSCOPE_SESSION_HOURS``       lifetime of a login session, h                               12
``TRACKSCOPE_SAMPLE_RUNS_DIR``     demo data loaded on first ``serve``                          ``<repo>/sample_runs``
=================================  ==========================================================  ======================
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

from pydantic_settings import BaseSettings, SettingsConfigDict

#: Repository root (editable install: backend/trackscope/config.py -> repo).
REPO_ROOT = Path(__file__).resolve().parents[2]


class Settings(BaseSettings):
    """All service settings (see the module docstring for the environment variables)."""

    model_config = SettingsConfigDict(env_prefix="TRACKSCOPE_", extra="ignore")

    data_dir: Path = Path("./data")
    database_url: str | None = None
    queue_url: str | None = None
    queue_name: str = "trackscope"
    max_upload_mb: float = 500.0
    nightly_cron: str = "0 3 * * *"
    nightly_parallelism: int = 2
    heartbeat_s: float = 10.0
    stale_after_s: float = 60.0
    sweep_interval_s: float = 15.0
    max_attempts: int = 3
    analysis_processes: int = 1
    session_hours: float = 12.0
    sample_runs_dir: Path = REPO_ROOT / "sample_runs"
    frontend_dir: Path = REPO_ROOT / "frontend"
    cookie_secure: bool = False

    # -- derived -------------------------------------------------------------------------------------
    @property
    def data_path(self) -> Path:
        """Absolute data directory (created on first use)."""
        path = self.data_dir.expanduser().resolve()
        path.mkdir(parents=True, exist_ok=True)
        return path

    @property
    def db_url(self) -> str:
        """The database URL in effect (SQLite file in the data dir unless configured)."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{self.data_path / 'trackscope.db'}"

    @property
    def queue(self) -> str:
        """The queue URL in effect (a SqliteHuey file in the data dir unless configured)."""
        if self.queue_url:
            return self.queue_url
        return f"sqlite:///{self.data_path / 'queue.db'}"

    @property
    def raw_dir(self) -> Path:
        """Where raw uploads are kept, addressed by SHA-256."""
        path = self.data_path / "raw"
        path.mkdir(parents=True, exist_ok=True)
        return path

    @property
    def tmp_dir(self) -> Path:
        """Scratch space for uploads being received (same file system as :attr:`raw_dir`)."""
        path = self.data_path / "tmp"
        path.mkdir(parents=True, exist_ok=True)
        return path

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 1024 * 1024)


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings (read once from the environment)."""
    return Settings()


def reset_settings() -> None:
    """Forget the cached settings (after changing ``TRACKSCOPE_*`` variables, e.g. in ``serve``)."""
    get_settings.cache_clear()


def apply_cli_overrides(data_dir: str | os.PathLike | None = None, database_url: str | None = None) -> Settings:
    """Apply ``--data-dir`` / ``--database-url`` of a command (via the environment, so that child
    processes and the Huey queue module see them too) and return the fresh settings."""
    if data_dir:
        os.environ["TRACKSCOPE_DATA_DIR"] = str(Path(data_dir).expanduser().resolve())
    if database_url:
        os.environ["TRACKSCOPE_DATABASE_URL"] = database_url
    reset_settings()
    return get_settings()
