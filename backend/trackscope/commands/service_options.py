"""What the service's commands share: the options that say where the service's data is, and opening it."""

from __future__ import annotations

import argparse
import sys

from trackscope.config import ConfigError, Settings, service_settings
from trackscope.db.session import migrate


def add_location_options(p: argparse.ArgumentParser) -> None:
    """``--data-dir`` / ``--database-url`` (over TRACKSCOPE_DATA_DIR / TRACKSCOPE_DATABASE_URL and the
    configuration file; see :mod:`trackscope.config`)."""
    p.add_argument("--data-dir", help="data directory (TRACKSCOPE_DATA_DIR, the configuration file, else ./data)")
    p.add_argument("--database-url", help="SQLAlchemy URL (TRACKSCOPE_DATABASE_URL; default SQLite in the data dir)")


def open_service(args: argparse.Namespace, *, create: bool = False) -> Settings | None:
    """Resolve the settings of ``args`` and migrate the database.

    Returns None after printing the reason when there is no database to work on (``create=False`` and no
    SQLite file at the resolved place) or the configuration cannot be read: the caller exits with 1.
    """
    try:
        settings = service_settings(args.data_dir, args.database_url, create=create)
    except ConfigError as exc:
        print(f"trackscope {args.command}: {exc}", file=sys.stderr)
        return None
    migrate(settings.db_url)
    return settings
