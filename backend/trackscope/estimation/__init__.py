"""TrackScope estimation layer."""
