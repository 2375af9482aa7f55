"""TrackScope api layer."""
