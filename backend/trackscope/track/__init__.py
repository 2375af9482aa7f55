"""TrackScope track layer."""
