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
``TRACKSCOPE_SMTP_HOST``           outgoing mail server of alert e-mails (none: no e-mail)      unset
``TRACKSCOPE_SMTP_PORT``,          its port, sender address, STARTTLS, optional login           25, trackscope@localhost,
``_SENDER``, ``_STARTTLS``,                                                                     false, unset
``_USERNAME``, ``_PASSWORD``
``TRACKSCOPE_PUBLIC_URL``          base URL of the dashboard, for links in alerts               unset
``TRACKSCOPE_MAP_TILE_URL``        optional ``{z}/{x}/{y}`` tile URL under the line map         unset (no tiles)
``TRACKSCOPE_MAP_TILE_ATTRIBUTION`` attribution text shown with the tiles                       empty
=================================  ==========================================================  ======================

Capacity and limits of one web process (docs/service.md, "Capacity, limits and hostile input"):

=====================================  ======================================================  ==================
``TRACKSCOPE_WEB_CONCURRENCY``         API requests served at once (the rest wait in a queue)  0: 2 x CPUs, >= 4
``TRACKSCOPE_WEB_QUEUE``               API requests waiting at most (more: fast 503)           0: 8 x concurrency
``TRACKSCOPE_QUEUE_WAIT_S``            longest wait in a queue before 503 + Retry-After, s      5
``TRACKSCOPE_CLIENT_CONCURRENCY``      requests in flight per API key / session / address       0: see below
``TRACKSCOPE_UPLOAD_STREAMS``          uploads received at once (streamed to disk)              16
``TRACKSCOPE_UPLOAD_QUEUE``            uploads waiting to be received at most                   32
``TRACKSCOPE_UPLOAD_WAIT_S``           longest wait of an upload in that queue, s               120
``TRACKSCOPE_UPLOAD_CONCURRENCY``      uploads inspected and validated at once (memory bound)   2
``TRACKSCOPE_LOGIN_CONCURRENCY``       password hashes computed at once (argon2id 64 MiB each)  2
``TRACKSCOPE_DB_POOL_TIMEOUT_S``       wait for a database connection before 503, s             10
``TRACKSCOPE_SQLITE_BUSY_TIMEOUT_S``   SQLite: wait for another writer's lock before 503, s     30
``TRACKSCOPE_MAX_JSON_KB``             JSON request body, KiB                                   8192
``TRACKSCOPE_LOGIN_FREE_FAILURES``     failed logins per user name before the lockout grows     5
``TRACKSCOPE_LOGIN_FREE_FAILURES_ADDR`` failed logins per client address before it grows        20
``TRACKSCOPE_LOGIN_LOCKOUT_MAX_S``     longest lockout, s                                       900
``TRACKSCOPE_CSP_EXTRA``               sources added to the Content-Security-Policy             (none)
``TRACKSCOPE_KEEP_ALIVE_S``            an idle keep-alive connection is kept open this long, s   65
``TRACKSCOPE_SWITCH_INTERVAL_MS``      the web process' GIL switch interval, ms (Python: 5)     1
``TRACKSCOPE_ANALYSIS_NICE``           niceness added to the embedded worker's analysis         10
                                       processes (0: none)
=====================================  ======================================================  ==================

``TRACKSCOPE_CLIENT_CONCURRENCY`` 0 means half of concurrency + queue: one client can fill at most half
of the queue, so the others still get in.

The last three keep the event loop, which answers health checks and sheds the excess, responsive while
the worker threads and the analyses keep the cores busy (docs/service.md, "Under load"): the keep-alive time
is longer than the longest ``Retry-After`` (60 s) and than a proxy's usual idle time-out (60 s), so neither a
client that honours ``Retry-After`` nor a proxy re-uses a connection the server is just closing; with a
1 ms switch interval the loop thread gets the GIL from a busy worker thread within ~1 ms instead of 5 ms;
and the analyses, batch work of the same process group, give way to the web process when both want a core.
"""

from __future__ import annotations

import os
import stat
import tomllib
from functools import lru_cache
from pathlib import Path
from typing import Any

from pydantic import Field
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
    # -- alerts and the map (issue 12; docs/reports.md) --------------------------------------------
    smtp_host: str | None = None
    smtp_port: int = 25
    smtp_sender: str = "trackscope@localhost"
    smtp_starttls: bool = False
    smtp_username: str | None = None
    smtp_password: str | None = None
    public_url: str | None = None
    map_tile_url: str | None = None
    map_tile_attribution: str = ""

    # -- capacity and limits (see the module docstring) -----------------------------------------------
    web_concurrency: int = 0
    web_queue: int = 0
    queue_wait_s: float = 5.0
    client_concurrency: int = 0
    upload_streams: int = 16
    upload_concurrency: int = 2
    upload_queue: int = 32
    upload_wait_s: float = 120.0
    login_concurrency: int = 2
    db_pool_timeout_s: float = 10.0
    sqlite_busy_timeout_s: float = 30.0
    max_json_kb: int = 8192
    login_free_failures: int = 5
    login_free_failures_addr: int = 20
    login_lockout_max_s: float = 900.0
    csp_extra: str = ""
    keep_alive_s: float = Field(65.0, gt=0)
    switch_interval_ms: float = Field(1.0, gt=0, le=1000)  # sys.setswitchinterval refuses 0
    analysis_nice: int = Field(10, ge=0, le=19)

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

    @property
    def api_concurrency(self) -> int:
        """API requests one web process serves at once (``web_concurrency``, 0: 2 x CPUs, at least 4)."""
        return self.web_concurrency if self.web_concurrency > 0 else max(4, 2 * (os.cpu_count() or 1))

    @property
    def api_queue(self) -> int:
        """API requests that may wait for a slot (``web_queue``, 0: 8 x :attr:`api_concurrency`)."""
        return self.web_queue if self.web_queue > 0 else 8 * self.api_concurrency

    @property
    def lanes(self) -> dict[str, tuple[int, int, float]]:
        """Admission lanes of a web process: name -> (requests served at once, waiting at most, longest
        wait s). See :mod:`trackscope.api.admission`; ``static`` needs no database connection."""
        wait = self.queue_wait_s
        return {
            "api": (self.api_concurrency, self.api_queue, wait),
            "health": (2, 64, wait),
            "control": (2, 32, wait),  # /api/v1/admin, /api/v1/auth (but login)
            "login": (self.login_concurrency, 16, 2 * wait),
            "upload": (self.upload_streams, self.upload_queue, self.upload_wait_s),
            "static": (8, 128, wait),
        }

    @property
    def web_threads(self) -> int:
        """Worker threads of a web process: one per request served at once, so that an admitted request
        never waits for a thread (while holding a database connection or not)."""
        return sum(limit for limit, _, _ in self.lanes.values()) + 2

    @property
    def db_pool_size(self) -> int:
        """Database connections of one process: one per admitted request of the lanes that use the
        database, plus 4 for the sweeper, the demo loader and the embedded worker's bookkeeping."""
        return sum(limit for name, (limit, _, _) in self.lanes.items() if name != "static") + 4

    @property
    def per_client_concurrency(self) -> int:
        """Requests one API key / session / address may have in flight (0: half of slots + queue)."""
        if self.client_concurrency > 0:
            return self.client_concurrency
        return max(2, (self.api_concurrency + self.api_queue) // 2)


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings (read once from the environment)."""
    return Settings()


def reset_settings() -> None:
    """Forget the cached settings (after changing ``TRACKSCOPE_*`` variables, e.g. in ``serve``)."""
    get_settings.cache_clear()


def _owner_only(path: Path, mode: int) -> None:
    try:
        st = path.lstat()
        if st.st_uid == os.geteuid() and not stat.S_ISLNK(st.st_mode) and stat.S_IMODE(st.st_mode) & 0o077:
            os.chmod(path, mode)
    except OSError:  # gone meanwhile, or not ours to change
        pass


def secure_data_dir(settings: Settings | None = None) -> None:
    """Make the service's files readable by its own user only.

    Sets the process umask to 077 (files created from now on: mode 600, directories 700), and the modes
    of what exists already (nothing is created): the data directory and its contents (SQLite database with its WAL/SHM files,
    queue, raw uploads, scratch files) and a SQLite database outside it. A data directory that is not
    ours, or is shared (sticky bit, e.g. /tmp), keeps its own mode; its contents are still restricted.
    """
    s = settings or get_settings()
    os.umask(0o077)
    root = s.data_path
    if root.is_dir() and not root.stat().st_mode & stat.S_ISVTX:
        _owner_only(root, 0o700)
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames:
            _owner_only(Path(dirpath) / name, 0o700)
        for name in filenames:
            _owner_only(Path(dirpath) / name, 0o600)
    url = s.db_url
    if url.startswith("sqlite:///") and ":memory:" not in url:
        db_file = Path(url[len("sqlite:///"):].split("?", 1)[0])
        for suffix in ("", "-wal", "-shm", ".migrate.lock"):
            _owner_only(db_file.with_name(db_file.name + suffix), 0o600)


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
