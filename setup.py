"""Package layout (everything else is in pyproject.toml).

The code lives in ``backend/trackscope``; the dashboard pages (``frontend/``), the Alembic migrations
(``migrations/``) and the demo data (``sample_runs/``) stay at the top of the repository and are installed as
the data packages ``trackscope.frontend``, ``trackscope.migrations`` and ``trackscope.sample_runs``, which the
service finds with :mod:`importlib.resources` (see ``trackscope.resources``), in a wheel as in a checkout.

Each of those folders has an ``__init__.py`` (a regular package is what an editable install can map to a
folder); their sub-folders are package data (pyproject.toml).
"""

from setuptools import find_packages, setup

DATA_PACKAGES = {"trackscope.frontend": "frontend", "trackscope.migrations": "migrations",
                 "trackscope.sample_runs": "sample_runs"}

setup(packages=[*find_packages("backend"), *DATA_PACKAGES], package_dir={"": "backend", **DATA_PACKAGES})
