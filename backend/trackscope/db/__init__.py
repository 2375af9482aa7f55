"""TrackScope db layer."""
