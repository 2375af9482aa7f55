"""Caps on a run log or reference while it is streamed from its decompressor (docs/ingest.md, 1).

Plain numbers, no numeric libraries: the service's settings import them for their defaults.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ReadLimits", "LOG_LIMITS", "REFERENCE_LIMITS"]


@dataclass(frozen=True)
class ReadLimits:
    """Caps applied while a file is streamed; passing either refuses the file at once.

    Attributes
    ----------
    max_inflated_bytes : int
        Largest decompressed text, bytes (comments, header and rows).
    max_rows : int
        Most data rows.
    """

    max_inflated_bytes: int
    max_rows: int

    def __post_init__(self) -> None:
        if self.max_inflated_bytes <= 0 or self.max_rows <= 0:
            raise ValueError("read limits must be positive")


#: Run logs: 1.5 million rows are 4 h 10 min at 100 Hz (a 60-min 100 Hz log has 360 000) and
#: hold 132 MB of parsed numbers; 256 MiB of text are 1.5 million rows of up to 179 bytes (a
#: logger's row is 60-120 bytes).
LOG_LIMITS = ReadLimits(max_inflated_bytes=256 * 2**20, max_rows=1_500_000)

#: References: 2 million rows are 500 km at 0.25 m (128 MB of parsed channels); 256 MiB of text
#: are 134 bytes a row (a recording car's row is about 60).
REFERENCE_LIMITS = ReadLimits(max_inflated_bytes=256 * 2**20, max_rows=2_000_000)
