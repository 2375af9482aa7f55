"""Where the installed data packages are: the dashboard pages, the Alembic migrations and the demo data.

They are package data of ``trackscope`` (see setup.py), so they are found the same way in a wheel install, a
Docker image and an editable checkout, never through a repository path.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def _package_dir(name: str) -> Path:
    # Installed packages are directories on disk (no zipped installs), so the Traversable is a Path.
    return Path(str(resources.files(name)))


def frontend_dir() -> Path:
    """The dashboard's pages and static files (``trackscope.frontend``)."""
    return _package_dir("trackscope.frontend")


def migrations_dir() -> Path:
    """The Alembic environment and versions (``trackscope.migrations``)."""
    return _package_dir("trackscope.migrations")


def sample_runs_dir() -> Path:
    """The demo line, reference and runs loaded by the first ``serve`` (``trackscope.sample_runs``)."""
    return _package_dir("trackscope.sample_runs")
