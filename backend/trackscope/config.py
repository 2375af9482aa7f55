"""Service configuration: one pydantic-settings :class:`Settings`.

Every setting comes, in this order of precedence, from a command-line option (``--data-dir``,
``--database-url``), a ``TRACKSCOPE_*`` environment variable, the configuration file, or its default. The
configuration file is TOML with the setting names as keys (``data_dir = "/srv/trackscope"``; relative paths
are relative to the file): ``$TRACKSCOPE_CONFIG`` if set (empty: no file), else the first that exists of
``$XDG_CONFIG_HOME/trackscope/config.toml`` (``~/.config/...``) and ``/etc/trackscope/config.toml``.
The server and every command resolve it with the same function, :func:`service_settings`.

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
``TRACKSCOPE_MAX_LOG_TEXT_MB``     a run log's decompressed text, MiB (refused while streaming) 256
``TRACKSCOPE_MAX_LOG_ROWS``        a run log's data rows (refused while streaming)              1 500 000
``TRACKSCOPE_MAX_REFERENCE_TEXT_MB`` a reference's decompressed text, MiB                       256
``TRACKSCOPE_MAX_REFERENCE_ROWS``  a reference's data rows                                      2 000 000
``TRACKSCOPE_NIGHTLY_CRON``        crontab (local time) of the nightly re-analysis              ``0 3 * * *``
``TRACKSCOPE_NIGHTLY_PARALLELISM`` processes the nightly job analyses with                      2
``TRACKSCOPE_HEARTBEAT_S``         interval of the running analysis' heartbeat, s               10
``TRACKSCOPE_STALE_AFTER_S``       a running analysis without heartbeat for this long is        60
                                   picked up again
``TRACKSCOPE_SWEEP_INTERVAL_S``    how often workers look for stale / orphaned runs, s          15
``TRACKSCOPE_MAX_ATTEMPTS``        crashes of one analysis before the run is marked failed      3
``TRACKSCOPE_ANALYSIS_PROCESSES``  embedded worker: analyses run in this many child processes   1
``TRACKSCOPE_SESSION_HOURS``       lifetime of a login session, h                               12
``TRACKSCOPE_COOKIE_SECURE``       session cookies only over HTTPS                              false
``TRACKSCOPE_SAMPLE_RUNS_DIR``     demo data loaded on first ``serve``                          installed demo data
``TRACKSCOPE_FRONTEND_DIR``        the dashboard pages                                          installed pages
``TRACKSCOPE_CONFIG``              the configuration file (empty: none)                         see above
=================================  ==========================================================  ======================
"""

from __future__ import annotations

import os
import tomllib
from functools import lru_cache
from pathlib import Path
from typing import Any

from pydantic.fields import FieldInfo
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

from trackscope.ingest.limits import LOG_LIMITS, REFERENCE_LIMITS, ReadLimits
from trackscope.resources import frontend_dir, sample_runs_dir

CONFIG_ENV = "TRACKSCOPE_CONFIG"
_PATH_FIELDS = ("data_dir", "sample_runs_dir", "frontend_dir")


class ConfigError(ValueError):
    """The configuration cannot be used (unreadable file, or no database where one is expected)."""


def config_file() -> Path | None:
    """The configuration file in effect, or None (see the module docstring)."""
    named = os.environ.get(CONFIG_ENV)
    if named is not None:
        if not named.strip():
            return None
        path = Path(named).expanduser()
        if not path.is_file():
            raise ConfigError(f"{CONFIG_ENV}={named}: no such file")
        return path
    xdg = Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config")
    for path in (xdg / "trackscope" / "config.toml", Path("/etc/trackscope/config.toml")):
        if path.is_file():
            return path
    return None


class _ConfigFileSource(PydanticBaseSettingsSource):
    """Settings from the TOML configuration file; relative paths are relative to the file's folder."""

    def __init__(self, settings_cls: type[BaseSettings]):
        super().__init__(settings_cls)
        self.path = config_file()
        self.values: dict[str, Any] = {}
        if self.path is not None:
            try:
                self.values = tomllib.loads(self.path.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
                raise ConfigError(f"configuration file {self.path}: {exc}") from None
            for key in _PATH_FIELDS:
                if isinstance(self.values.get(key), str):
                    self.values[key] = str((self.path.parent / Path(self.values[key]).expanduser()).resolve())

    def get_field_value(self, field: FieldInfo, field_name: str) -> tuple[Any, str, bool]:
        return self.values.get(field_name), field_name, False

    def __call__(self) -> dict[str, Any]:
        return {k: v for k, v in self.values.items() if k in self.settings_cls.model_fields}


class Settings(BaseSettings):
    """All service settings (see the module docstring for the environment variables)."""

    model_config = SettingsConfigDict(env_prefix="TRACKSCOPE_", extra="ignore")

    @classmethod
    def settings_customise_sources(cls, settings_cls, init_settings, env_settings, dotenv_settings,
                                   file_secret_settings):
        return init_settings, env_settings, _ConfigFileSource(settings_cls)

    data_dir: Path = Path("./data")
    database_url: str | None = None
    queue_url: str | None = None
    queue_name: str = "trackscope"
    max_upload_mb: float = 500.0
    max_log_text_mb: float = LOG_LIMITS.max_inflated_bytes / 2**20
    max_log_rows: int = LOG_LIMITS.max_rows
    max_reference_text_mb: float = REFERENCE_LIMITS.max_inflated_bytes / 2**20
    max_reference_rows: int = REFERENCE_LIMITS.max_rows
    nightly_cron: str = "0 3 * * *"
    nightly_parallelism: int = 2
    heartbeat_s: float = 10.0
    stale_after_s: float = 60.0
    sweep_interval_s: float = 15.0
    max_attempts: int = 3
    analysis_processes: int = 1
    session_hours: float = 12.0
    sample_runs_dir: Path = sample_runs_dir()
    frontend_dir: Path = frontend_dir()
    cookie_secure: bool = False

    # -- derived -------------------------------------------------------------------------------------
    @property
    def data_path(self) -> Path:
        """Absolute data directory (not created here: see :attr:`raw_dir`, :attr:`tmp_dir`, :attr:`queue`)."""
        return self.data_dir.expanduser().resolve()

    @property
    def sqlite_path(self) -> Path | None:
        """The SQLite database file in effect, or None for another database."""
        url = self.db_url
        if not url.startswith("sqlite"):
            return None
        path = url.split("///", 1)[-1].split("?", 1)[0]
        return Path(path) if path and path != ":memory:" else None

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
        self.data_path.mkdir(parents=True, exist_ok=True)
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
        """The upload limit, bytes."""
        return int(self.max_upload_mb * 1024 * 1024)

    def log_limits(self) -> ReadLimits:
        """Caps on a run log while it is streamed (docs/ingest.md)."""
        return ReadLimits(max_inflated_bytes=int(self.max_log_text_mb * 2**20), max_rows=self.max_log_rows)

    def reference_limits(self) -> ReadLimits:
        """Caps on a reference recording while it is streamed."""
        return ReadLimits(max_inflated_bytes=int(self.max_reference_text_mb * 2**20),
                          max_rows=self.max_reference_rows)


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings (read once from the environment)."""
    return Settings()


def reset_settings() -> None:
    """Forget the cached settings (after changing ``TRACKSCOPE_*`` variables, e.g. in ``serve``)."""
    get_settings.cache_clear()


def service_settings(data_dir: str | os.PathLike | None = None, database_url: str | None = None, *,
                     create: bool = False) -> Settings:
    """The settings of a service process or command: ``--data-dir`` / ``--database-url`` (given) over the
    environment over the configuration file (the one resolution the server and the commands share).

    The options are applied through the environment, so that child processes and the Huey queue module
    see them too.

    Parameters
    ----------
    data_dir, database_url : optional
        The command's options.
    create : bool
        The command may create a new database (``serve``). Otherwise a SQLite database file that does not
        exist yet is refused: the command would otherwise work on a new, empty database instead of the
        service's (e.g. when run from another folder than the service's ``./data``).

    Raises
    ------
    ConfigError
        Unreadable configuration file, or no database (see ``create``), with a message that says where
        the data directory was looked for and how to point at the right one.
    """
    if data_dir:
        os.environ["TRACKSCOPE_DATA_DIR"] = str(Path(data_dir).expanduser().resolve())
    if database_url:
        os.environ["TRACKSCOPE_DATABASE_URL"] = database_url
    reset_settings()
    settings = get_settings()
    path = settings.sqlite_path
    if not create and path is not None and not path.is_file():
        if data_dir:
            source = "--data-dir"
        elif os.environ.get("TRACKSCOPE_DATA_DIR"):
            source = "TRACKSCOPE_DATA_DIR"
        elif "data_dir" in _ConfigFileSource(Settings).values:
            source = f"the configuration file {config_file()}"
        else:
            source = f"the default ./data of the current folder {Path.cwd()}"
        raise ConfigError(f"no TrackScope database at {path} (data directory from {source}); point at the "
                          "service's data with --data-dir, TRACKSCOPE_DATA_DIR or the configuration file, "
                          "or start `trackscope serve` there first")
    return settings
