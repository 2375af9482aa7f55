"""TrackScope: railway track geometry from in-service vehicle responses."""

__version__ = "0.1.0"

#: Bump whenever a change alters analysis results; the nightly job re-analyses runs
#: whose stored analysis has an older algorithm version.
ALGORITHM_VERSION = "0.1.0"
