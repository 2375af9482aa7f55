"""TrackScope ingest layer."""
