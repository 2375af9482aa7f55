"""TrackScope worker layer."""
