"""The content identity of an uploaded text file (run log or reference), computed in one streaming pass.

A recording uploaded once gzipped and once plain, or re-gzipped at another level, has different bytes but
the same content. :func:`scan_file` gunzips as a stream (several gzip members too) and hashes the
*normalised* text: UTF-8 byte-order mark removed, CRLF / CR line ends made LF, trailing spaces and tabs
of each line removed, blank lines at the end dropped, exactly one final newline. Everything else (comment
lines, column order, number formatting) is content.

The same pass applies the inflated-size and line caps with bounded memory (one chunk of input and one
of output at a time), so a decompression bomb is refused after reading at most the cap, before any
parser sees the file.
"""

from __future__ import annotations

import hashlib
import os
import re
import zlib
from dataclasses import dataclass

from trackscope.ingest.limits import ReadLimits

#: Input read per step, bytes (and the most output produced per step).
CHUNK_BYTES = 1 << 20
#: Longest line accepted while normalising (a log v1 line is far shorter), bytes.
MAX_LINE_BYTES = 1 << 20
#: Lines besides the data rows a log or reference may have (comments, header): the line cap of
#: :func:`scan_limited` leaves room for them, so the scan never refuses what the parser accepts.
PRELUDE_LINES = 10_000
_TRAILING_BLANKS = re.compile(rb"[ \t]+\n")
_BOM = b"\xef\xbb\xbf"


class ContentLimitError(ValueError):
    """The file passes a cap (inflated size, lines, line length); the message names the cap."""


@dataclass(frozen=True)
class Content:
    """What the scan found.

    Attributes
    ----------
    sha256 : str or None
        Hex SHA-256 of the normalised text; None when the gzip data is corrupt or truncated (the file's
        parser reports that with its own message).
    inflated_bytes : int
        Size of the decompressed text, bytes.
    lines : int
        Line breaks in the decompressed text.
    gzipped : bool
    """

    sha256: str | None
    inflated_bytes: int
    lines: int
    gzipped: bool


class _Normaliser:
    """Incremental normalisation + hashing of text chunks (see the module docstring)."""

    def __init__(self) -> None:
        self.hasher = hashlib.sha256()
        self.carry = b""
        self.pending = b""  # newlines held back: emitted only when content follows
        self.started = False
        self.any = False

    def feed(self, data: bytes) -> None:
        if not self.started:
            data = self.carry + data
            self.carry = b""
            if len(data) < len(_BOM) and _BOM.startswith(data):
                self.carry = data
                return
            self.started = True
            if data.startswith(_BOM):
                data = data[len(_BOM):]
        else:
            data = self.carry + data
        cut = data.rfind(b"\n")
        if cut < 0:
            self.carry = data
        else:
            self._lines(data[:cut + 1])
            self.carry = data[cut + 1:]
        if len(self.carry) > MAX_LINE_BYTES:
            raise ContentLimitError(f"a line is longer than {MAX_LINE_BYTES // 1024} KiB: not a text log")

    def _lines(self, part: bytes) -> None:
        if b"\r" in part:
            part = part.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
        if b" \n" in part or b"\t\n" in part:  # (the searches are much faster than the substitution)
            part = _TRAILING_BLANKS.sub(b"\n", part)
        body = part.rstrip(b"\n")
        if body:
            self.hasher.update(self.pending + body)
            self.pending = part[len(body):]
            self.any = True
        else:
            self.pending += part

    def digest(self) -> str:
        if self.carry:
            self._lines(self.carry + b"\n")
            self.carry = b""
        if self.any:
            self.hasher.update(b"\n")
        return self.hasher.hexdigest()


def scan_file(path: str | os.PathLike, *, max_inflated_bytes: int, max_lines: int) -> Content:
    """Stream a plain or gzip text file once: normalise, hash and count it, applying the caps.

    Parameters
    ----------
    path : path-like
        The uploaded file.
    max_inflated_bytes : int
        Largest decompressed size, bytes.
    max_lines : int
        Most line breaks.

    Returns
    -------
    Content

    Raises
    ------
    ContentLimitError
        A cap is passed (checked while inflating: at most one chunk beyond the cap is produced).
    """
    norm = _Normaliser()
    inflated = lines = 0
    with open(path, "rb") as fh:
        head = fh.read(2)
        gzipped = head == b"\x1f\x8b"
        fh.seek(0)
        inflater = zlib.decompressobj(wbits=31) if gzipped else None
        broken = False

        def take(out: bytes) -> None:
            nonlocal inflated, lines
            inflated += len(out)
            lines += out.count(b"\n")
            if inflated > max_inflated_bytes:
                raise ContentLimitError(f"the file is larger than {max_inflated_bytes / 2**20:.0f} MiB "
                                        f"{'once decompressed ' if gzipped else ''}(TRACKSCOPE_MAX_*_TEXT_MB)")
            if lines > max_lines:
                raise ContentLimitError(f"the file has more than {max_lines} lines (TRACKSCOPE_MAX_*_ROWS)")
            if not broken:
                norm.feed(out)

        fed = False  # the current gzip member has received data (so it must reach its end)
        while (chunk := fh.read(CHUNK_BYTES)) and not broken:
            if inflater is None:
                take(chunk)
                continue
            data = chunk
            while data:
                fed = True
                try:
                    out = inflater.decompress(data, CHUNK_BYTES)
                except zlib.error:
                    broken = True
                    break
                take(out)
                data = inflater.unconsumed_tail
                if inflater.eof:  # end of a gzip member: another may follow (or zero padding)
                    data = inflater.unused_data + data
                    inflater, fed = zlib.decompressobj(wbits=31), False
                    if not data.strip(b"\x00"):
                        data = b""
        if inflater is not None and fed and not inflater.eof:
            broken = True  # truncated: the parser reports it
    return Content(sha256=None if broken else norm.digest(), inflated_bytes=inflated, lines=lines, gzipped=gzipped)


def scan_limited(path: str | os.PathLike, limits: ReadLimits) -> Content:
    """:func:`scan_file` with the parser's caps (``TRACKSCOPE_MAX_LOG_*`` / ``TRACKSCOPE_MAX_REFERENCE_*``)."""
    return scan_file(path, max_inflated_bytes=limits.max_inflated_bytes, max_lines=limits.max_rows + PRELUDE_LINES)
