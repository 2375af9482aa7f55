"""TrackScope simulate layer."""
