"""Reading run logs (log format v1), streamed from the decompressor with bounded memory.

``read_log`` turns a file (plain or gzip, path / bytes / binary stream) into a :class:`RawLog`
with a float64 frame, or raises :class:`LogError` with one human-readable line naming the line,
column and problem.  Checking the content (sample rate, time order, units, GNSS) is
:mod:`trackscope.ingest.validation`.

The file is never held whole in memory: the decompressed text is read in blocks of
:data:`CHUNK_BYTES`, each block of complete lines is parsed at once, and only the parsed numbers
are kept.  Caps, applied while streaming (:class:`ReadLimits`, docs/ingest.md):

* no line may be longer than :data:`MAX_LINE_BYTES` (64 KiB): a gigabyte-long "header" costs at
  most one block of reading;
* the decompressed text may not exceed ``ReadLimits.max_inflated_bytes`` and the data rows may not
  exceed ``ReadLimits.max_rows``: a gzip bomb is refused as soon as either is passed, after
  inflating at most the cap.

Only :class:`LogError` is raised for bad content; any other exception is a bug.
"""

from __future__ import annotations

import contextlib
import gzip
import io
import os
import re
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, BinaryIO

import numpy as np
import pandas as pd

from trackscope.ingest.limits import LOG_LIMITS, ReadLimits

#: Longest accepted line (header, comment or data), bytes.
MAX_LINE_BYTES = 64 * 1024
#: At most this many comment/blank lines before the header.
MAX_PRELUDE_LINES = 10_000
#: Decompressed text parsed per step, bytes.
CHUNK_BYTES = 4 * 1024 * 1024
#: Read-ahead of the streams: a line over the cap is refused after reading about this much.
_BUFFER_BYTES = 1024 * 1024

REQUIRED_COLUMNS = (
    "time_s",
    "acc_x_g",
    "acc_y_g",
    "acc_z_g",
    "gyro_x_rps",
    "gyro_y_rps",
    "gyro_z_rps",
)
OPTIONAL_COLUMNS = ("lat_deg", "lon_deg", "speed_mps")
KNOWN_COLUMNS = REQUIRED_COLUMNS + OPTIONAL_COLUMNS
ACC_COLUMNS = REQUIRED_COLUMNS[1:4]
GYRO_COLUMNS = REQUIRED_COLUMNS[4:7]
#: Columns of :attr:`RawLog.frame`, in order.
FRAME_COLUMNS = KNOWN_COLUMNS + ("t_s",)

_BOM = b"\xef\xbb\xbf"


class LogError(ValueError):
    """A log (or its metadata) cannot be used.

    The message is one human-readable line naming the line, column and problem,
    e.g. ``"column acc_z_g missing from the header (line 1)"``.
    """


@dataclass
class RawLog:
    """A parsed log, before validation.

    Attributes
    ----------
    frame : pandas.DataFrame
        One row per data line, float64 columns :data:`FRAME_COLUMNS`: every column of
        :data:`KNOWN_COLUMNS` (optional ones all-NaN when absent; GNSS columns NaN on rows
        without a fix), ``time_s`` exactly as given, plus ``t_s`` = time relative to the first
        sample, s.
    comments : dict of str to str
        ``# key: value`` pairs from the comment lines before the header.
    n_rows : int
        Number of data rows.
    source_name : str
        File name (or the ``name`` given) used in messages.
    line_no : numpy.ndarray of int64, shape (n_rows,)
        1-based physical line number of each row in the (decompressed) file.
    present_columns : tuple of str
        Known columns that the header contains.
    header_line : int
        1-based line number of the header.
    warnings : list of str
        Problems the reader tolerated (e.g. an incomplete last line it dropped).
    """

    frame: pd.DataFrame
    comments: dict[str, str]
    n_rows: int
    source_name: str
    line_no: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    present_columns: tuple[str, ...] = ()
    header_line: int = 1
    warnings: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------- streams


class _Prefixed(io.RawIOBase):
    """Raw stream that yields ``head`` and then the rest of ``inner`` (for sniffing)."""

    def __init__(self, head: bytes, inner: BinaryIO):
        self._head = head
        self._inner = inner

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:  # type: ignore[override]
        if self._head:
            n = min(len(b), len(self._head))
            b[:n] = self._head[:n]
            self._head = self._head[n:]
            return n
        data = self._inner.read(len(b))
        if not data:
            return 0
        n = len(data)
        b[:n] = data
        return n


class _Capped(io.RawIOBase):
    """Raw stream over the decompressed text that refuses to deliver more than ``cap`` bytes.

    The decompressor is only ever asked for the next block, so a bomb is refused after inflating
    at most ``cap`` plus one block, whatever its compression ratio.
    """

    def __init__(self, inner, cap: int, what: str):
        self._inner = inner
        self._cap = cap
        self._what = what
        self.n_bytes = 0

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:  # type: ignore[override]
        data = self._inner.read(len(b))
        if not data:
            return 0
        self.n_bytes += len(data)
        if self.n_bytes > self._cap:
            raise LogError(f"{self._what} is larger than {self._cap / 2**20:g} MiB of text "
                           "(decompressed): refused")
        n = len(data)
        b[:n] = data
        return n


def _open_binary(source: Any, name: str | None) -> tuple[BinaryIO, str, list]:
    """Open ``source`` as a binary stream; returns (stream, display name, to-close)."""
    to_close: list = []
    if isinstance(source, (bytes, bytearray, memoryview)):
        return io.BytesIO(bytes(source)), name or "upload", to_close
    if isinstance(source, (str, os.PathLike)):
        path = os.fspath(source)
        try:
            f = open(path, "rb")
        except OSError as exc:
            raise LogError(f"cannot open {path}: {exc.strerror or exc}") from None
        to_close.append(f)
        return f, name or os.path.basename(path), to_close
    if hasattr(source, "read"):
        return source, name or str(getattr(source, "name", "upload")), to_close
    raise LogError(f"cannot read a log from a {type(source).__name__}")


def _text_stream(raw: BinaryIO, to_close: list, cap: int, what: str) -> tuple[io.BufferedReader, _Capped]:
    """Wrap ``raw`` in a buffered, size-capped stream, transparently gunzipping.

    Returns the stream to read and the counter of decompressed bytes delivered so far.
    """
    head = raw.read(2)
    if not isinstance(head, (bytes, bytearray)):
        raise LogError("the upload is not binary data (opened in text mode?)")
    inner: Any = io.BufferedReader(_Prefixed(bytes(head), raw), buffer_size=_BUFFER_BYTES)
    if head == b"\x1f\x8b":
        inner = gzip.GzipFile(fileobj=inner, mode="rb")
        to_close.append(inner)
    capped = _Capped(inner, cap, what)
    return io.BufferedReader(capped, buffer_size=_BUFFER_BYTES), capped


_GZIP_ERRORS = (EOFError, zlib.error, gzip.BadGzipFile, OSError)


def _gzip_message(exc: BaseException) -> str:
    if isinstance(exc, EOFError):
        return "the gzip data is truncated (it ends before the end-of-stream marker)"
    return f"the gzip data is corrupt ({exc})"


def _close_all(to_close: list) -> None:
    for f in reversed(to_close):
        try:
            f.close()
        except Exception:  # noqa: BLE001 - closing a broken gzip stream may raise again
            pass


@contextlib.contextmanager
def open_text(source: str | os.PathLike | bytes | BinaryIO, limits: ReadLimits, *, name: str | None = None,
              what: str = "the log") -> Iterator[tuple[io.BufferedReader, str]]:
    """Open a (plain or gzip) file as a decompressed, size-capped binary text stream.

    The shared streaming front end of the log and reference readers: read the prelude with
    ``readline`` and the rest with :func:`line_blocks`; never more than ``limits.max_inflated_bytes``
    of text is delivered (rows are the caller's to count).

    Parameters
    ----------
    source : path, bytes or binary file-like
    limits : ReadLimits
    name : str, optional
        Name used in messages (default: the file name, or ``"upload"``).
    what : str
        How messages name the file (``"the log"``, ``"the reference"``).

    Yields
    ------
    stream : io.BufferedReader
    display_name : str

    Raises
    ------
    LogError
        Unreadable source, corrupt or truncated gzip, more than ``limits.max_inflated_bytes``.
    """
    raw, display, to_close = _open_binary(source, name)
    try:
        stream, _ = _text_stream(raw, to_close, limits.max_inflated_bytes, what)
        yield stream, display
    except LogError:
        raise
    except _GZIP_ERRORS as exc:
        raise _stream_error(exc, display) from None
    finally:
        _close_all(to_close)


def _stream_error(exc: BaseException, display: str) -> LogError:
    if isinstance(exc, (EOFError, zlib.error, gzip.BadGzipFile)) or "gzip" in str(exc).lower():
        return LogError(_gzip_message(exc))
    return LogError(f"cannot read {display}: {exc}")


def line_blocks(stream: io.BufferedReader, first_line: int) -> Iterator[bytes]:
    """Blocks of complete lines from ``stream`` (the last may lack its line end).

    Each block holds about :data:`CHUNK_BYTES` (plus the rest of its last line).  Refuses a line
    longer than :data:`MAX_LINE_BYTES` (line end included; named by its line number, counted from
    ``first_line``) as soon as it has seen that many bytes of it, and NUL bytes.

    Yields
    ------
    bytes
    """
    carry = b""
    line = first_line  # line number of the first line of ``carry``
    pending = b""  # the last block is held back: a last line without a line end joins it
    while True:
        chunk = stream.read(CHUNK_BYTES)
        if not chunk:
            if pending or carry:
                yield pending + carry
            return
        arr = np.frombuffer(chunk, dtype=np.uint8)
        nl = np.flatnonzero(arr == 10)
        if arr.min() == 0:
            pos = int(np.flatnonzero(arr == 0)[0])
            at = line + carry.count(b"\n") + int(np.count_nonzero(nl < pos))
            raise LogError(f"line {at} contains binary data (NUL bytes): not a text log")
        if nl.size == 0:
            if len(carry) + len(chunk) > MAX_LINE_BYTES:
                raise LogError(f"line {line} is longer than {MAX_LINE_BYTES // 1024} KiB: not a log v1 file")
            carry += chunk
            continue
        # longest line in this chunk (the first one continues the carried part)
        starts = np.concatenate(([0], nl[:-1] + 1))
        lengths = nl + 1 - starts
        lengths[0] += len(carry)
        if int(lengths.max()) > MAX_LINE_BYTES:
            k = int(np.argmax(lengths > MAX_LINE_BYTES))
            raise LogError(f"line {line + k} is longer than {MAX_LINE_BYTES // 1024} KiB: not a log v1 file")
        rest = chunk[int(nl[-1]) + 1:]
        if len(rest) > MAX_LINE_BYTES:
            raise LogError(f"line {line + int(nl.size)} is longer than {MAX_LINE_BYTES // 1024} KiB: "
                           "not a log v1 file")
        if pending:
            yield pending
        pending = carry + chunk[: int(nl[-1]) + 1]
        line += int(nl.size)
        carry = rest


# --------------------------------------------------------------------------- reading


def _decode_line(raw_line: bytes, line_no: int) -> str:
    if b"\x00" in raw_line:
        raise LogError(f"line {line_no} contains binary data (NUL bytes): not a text log")
    try:
        return raw_line.decode("utf-8")
    except UnicodeDecodeError:
        raise LogError(f"line {line_no} is not UTF-8 text (binary data?)") from None


def _looks_numeric(fields: list[str]) -> bool:
    try:
        for f in fields:
            float(f)
    except ValueError:
        return False
    return bool(fields)


def _parse_header(text: str, line_no: int) -> list[str]:
    """Split the header line; check the required columns (raises LogError)."""
    if "," not in text:
        for sep, label in ((";", "semicolons"), ("\t", "tabs")):
            if sep in text:
                raise LogError(
                    f"the header (line {line_no}) is separated by {label}; log v1 is comma-separated"
                )
    names = [c.strip().strip('"').strip().lower() for c in text.split(",")]
    if _looks_numeric(names):
        raise LogError(
            f"line {line_no} holds numbers, not column names: the header line is missing"
        )
    seen: set[str] = set()
    for n in names:
        if n in KNOWN_COLUMNS:
            if n in seen:
                raise LogError(f"column {n} appears twice in the header (line {line_no})")
            seen.add(n)
    missing = [c for c in REQUIRED_COLUMNS if c not in seen]
    if missing:
        if ";" in text and text.count(";") >= len(REQUIRED_COLUMNS) - 1:
            raise LogError(
                f"the header (line {line_no}) is separated by semicolons; log v1 is comma-separated"
            )
        if len(missing) == 1:
            raise LogError(f"column {missing[0]} missing from the header (line {line_no})")
        raise LogError(f"columns {', '.join(missing)} missing from the header (line {line_no})")
    return names


def _read_prelude(stream: io.BufferedIOBase) -> tuple[list[str], dict[str, str], int]:
    """Read comment lines and the header; returns (column names, comments, header line no)."""
    comments: dict[str, str] = {}
    line_no = 0
    while True:
        raw_line = stream.readline(MAX_LINE_BYTES + 1)
        if not raw_line:
            if line_no == 0:
                raise LogError("the file is empty")
            raise LogError(f"no header line: the file holds only {line_no} comment or blank lines")
        line_no += 1
        if len(raw_line) > MAX_LINE_BYTES:
            raise LogError(
                f"line {line_no} is longer than {MAX_LINE_BYTES // 1024} KiB: not a log v1 file"
            )
        if line_no == 1 and raw_line.startswith(_BOM):
            raw_line = raw_line[len(_BOM):]
        if line_no == 1 and raw_line.startswith((b"\xff\xfe", b"\xfe\xff")):
            raise LogError("the file is UTF-16 text; log v1 is UTF-8 (save it as UTF-8 CSV)")
        if b"\r" in raw_line.rstrip(b"\r\n"):
            raise LogError(f"line {line_no} holds a carriage return inside it: log v1 lines end in LF "
                           "or CRLF, not CR alone")
        text = _decode_line(raw_line, line_no).strip()
        if not text:
            pass
        elif text.startswith("#"):
            body = text[1:].strip()
            if ":" in body:
                key, value = body.split(":", 1)
                if key.strip():
                    comments[key.strip()] = value.strip()
        else:
            return _parse_header(text, line_no), comments, line_no
        if line_no >= MAX_PRELUDE_LINES:
            raise LogError(f"no header line within the first {MAX_PRELUDE_LINES} lines")


def _locate_bad_cell(body: bytes, names: list[str], usecols: list[int], first_line: int) -> str:
    """Find the first non-numeric cell (slow path, only after a failed fast parse)."""
    text = pd.read_csv(
        io.BytesIO(body), header=None, names=_unique_names(names), usecols=usecols, dtype=str,
        skip_blank_lines=False, engine="c", keep_default_na=False, na_filter=False,
    )
    for col in text.columns:
        s = text[col].str.strip()
        num = pd.to_numeric(s.where(s != "", "nan"), errors="coerce")
        bad = np.flatnonzero(num.isna().to_numpy() & (s != "").to_numpy()
                             & ~s.str.lower().isin(["nan", "na", "n/a", "null", "none"]).to_numpy())
        if bad.size:
            i = int(bad[0])
            value = s.iloc[i]
            if value.startswith("#"):
                return (f"line {first_line + i} is a comment after the header; log v1 allows "
                        "comments only before the header")
            shown = value if len(value) <= 40 else value[:37] + "..."
            return f"non-numeric value {shown!r} in column {col} at line {first_line + i}"
    return "a cell could not be read as a number"


def _check_field_counts(body: bytes, n_fields: int, first_line: int, is_last: bool = True) -> bool:
    """Every non-blank line must have as many fields as the header; True when the last line is cut short.

    A last line without a line end and with too few fields is a file cut while it was written
    (only possible in the file's last block, ``is_last``).
    """
    arr = np.frombuffer(body, dtype=np.uint8)
    nl = np.flatnonzero(arr == 10)
    ends = nl if (nl.size and nl[-1] == arr.size - 1) else np.concatenate([nl, [arr.size]])
    commas = np.flatnonzero(arr == 44)
    per_line = np.diff(np.concatenate([[0], np.searchsorted(commas, ends)]))
    lengths = np.diff(np.concatenate([[-1], ends])) - 1
    bad = (per_line != n_fields - 1) & (lengths > 2)  # blank lines ("", "\r") are allowed
    if not bad.any():
        return False
    idx = np.flatnonzero(bad)
    last_cut = (is_last and idx[-1] == len(ends) - 1 and ends[-1] == arr.size
                and per_line[idx[-1]] < n_fields - 1)
    if last_cut:
        idx = idx[:-1]
    if idx.size:
        i = int(idx[0])
        raise LogError(f"line {first_line + i} has {int(per_line[i]) + 1} fields; the header has {n_fields}")
    return bool(last_cut)


def _unique_names(names: list[str]) -> list[str]:
    out = []
    for i, n in enumerate(names):
        out.append(n if n in KNOWN_COLUMNS else f"_extra{i}")
    return out


def _parse_block(block: bytes, names: list[str], first_line: int, is_last: bool
                 ) -> tuple[np.ndarray, np.ndarray, bool]:
    """Parse one block of complete data lines.

    Returns
    -------
    values : ndarray (m, len(KNOWN_COLUMNS))
        float64, NaN for empty cells and absent optional columns; blank lines dropped.
    line_no : ndarray of int64 (m,)
    last_cut : bool
        The block is the file's last and its last line was cut short (dropped later by the
        caller, which knows whether it is the only row).
    """
    all_names = _unique_names(names)
    usecols = [i for i, n in enumerate(names) if n in KNOWN_COLUMNS]
    last_cut = _check_field_counts(block, len(names), first_line, is_last)
    try:
        df = pd.read_csv(
            io.BytesIO(block), header=None, names=all_names, usecols=usecols,
            dtype={names[i]: np.float64 for i in usecols}, skip_blank_lines=False,
            engine="c", na_values=[""], keep_default_na=True, encoding="utf-8",
        )
    except pd.errors.ParserError as exc:
        msg = str(exc)
        m = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", msg)
        if m:
            raise LogError(
                f"line {first_line + int(m.group(2)) - 1} has {m.group(3)} fields; the header has {m.group(1)}"
            ) from None
        raise LogError(f"the data cannot be parsed as CSV: {msg.splitlines()[-1][:200]}") from None
    except (ValueError, TypeError, OverflowError):
        # Slow path, only for a failed file: say which line/column is wrong.
        try:
            block.decode("utf-8")
        except UnicodeDecodeError as exc:
            line = first_line + block.count(b"\n", 0, exc.start)
            raise LogError(f"line {line} is not UTF-8 text (binary data?)") from None
        try:
            message = _locate_bad_cell(block, names, usecols, first_line)
        except (ValueError, TypeError, pd.errors.ParserError):
            message = "a cell could not be read as a number"
        raise LogError(message) from None
    line_no = first_line + np.arange(len(df), dtype=np.int64)
    # Blank lines come out as all-NaN rows: drop them (their line numbers go with them).
    if block.startswith((b"\n", b"\r\n")) or b"\n\n" in block or b"\n\r\n" in block:
        blank = df.isna().all(axis=1).to_numpy()
        if blank.any():
            df = df.loc[~blank]
            line_no = line_no[~blank]
    values = np.full((len(df), len(KNOWN_COLUMNS)), np.nan)
    for j, c in enumerate(KNOWN_COLUMNS):
        if c in df.columns:
            values[:, j] = df[c].to_numpy(dtype=np.float64)
    return values, line_no, last_cut


def read_log(source: str | os.PathLike | bytes | BinaryIO, *, name: str | None = None,
             limits: ReadLimits = LOG_LIMITS) -> RawLog:
    """Read a log v1 file (plain or gzip) into a :class:`RawLog`, streamed.

    Parameters
    ----------
    source : str, os.PathLike, bytes or binary file-like
        A path (a ``str`` is always a path, never content), the raw bytes of the
        file, or a stream opened in binary mode.  Gzip is detected from the magic bytes.
    name : str, optional
        Name used in messages (default: the file name, or ``"upload"``).
    limits : ReadLimits, optional
        Caps on the decompressed text and the rows (default :data:`LOG_LIMITS`), applied while
        reading: memory stays bounded by them whatever the file's compression ratio.

    Returns
    -------
    RawLog
        Parsed rows, float64; not yet validated (see
        :func:`trackscope.ingest.validation.validate_log`).

    Raises
    ------
    LogError
        For anything that is not a readable log v1 table: empty file, missing header
        or column, non-numeric cell, wrong number of fields, line longer than
        :data:`MAX_LINE_BYTES`, binary data, truncated or corrupt gzip, more text or rows
        than ``limits`` allow.
    """
    blocks: list[tuple[np.ndarray, np.ndarray]] = []
    n_rows = 0
    last_cut = False
    with open_text(source, limits, name=name) as (stream, display):
        names, comments, header_line = _read_prelude(stream)
        first = header_line + 1
        pending = None  # one block of look-ahead: the last block may end in a cut line
        for block in line_blocks(stream, first):
            if pending is not None:
                n_rows = _take_block(pending, names, blocks, n_rows, limits, is_last=False)[0]
            pending = (block, first)
            first += block.count(b"\n")
        if pending is not None:
            n_rows, last_cut = _take_block(pending, names, blocks, n_rows, limits, is_last=True)
    if n_rows == 0:
        raise LogError(f"no data rows after the header (line {header_line})")
    frame, line_no = _assemble(blocks, n_rows)
    warnings: list[str] = []
    # A file cut in the middle of its last line: drop that one row, say so.
    if last_cut and n_rows > 1:
        warnings.append(f"the last line ({int(line_no[-1])}) is incomplete and was ignored")
        frame = frame.iloc[:-1]
        line_no = line_no[:-1]
    present = tuple(c for c in KNOWN_COLUMNS if c in names)
    return RawLog(frame=frame, comments=comments, n_rows=len(frame), source_name=display,
                  line_no=line_no, present_columns=present, header_line=header_line,
                  warnings=warnings)


def _take_block(pending, names, blocks, n_rows, limits: ReadLimits, *, is_last: bool) -> tuple[int, bool]:
    """Parse a block, keep its numbers, enforce the row cap; returns (rows so far, last line cut)."""
    block, first_line = pending
    if re.search(rb"\S", block) is None:  # blank lines only (no copy of the block)
        return n_rows, False
    values, line_no, last_cut = _parse_block(block, names, first_line, is_last)
    n_rows += len(values)
    if n_rows > limits.max_rows + (1 if last_cut else 0):
        raise LogError(f"the log has more than {limits.max_rows:,} data rows (at line {int(line_no[-1])}): refused "
                       f"(at 100 Hz that is {limits.max_rows / 100 / 3600:.1f} h; split the recording)")
    if len(values):
        blocks.append((values, line_no))
    return n_rows, last_cut


def _assemble(blocks: list[tuple[np.ndarray, np.ndarray]], n_rows: int) -> tuple[pd.DataFrame, np.ndarray]:
    """One float64 frame (columns :data:`FRAME_COLUMNS`) from the parsed blocks, releasing each
    block as it is copied (peak memory: the frame plus one block)."""
    out = np.empty((n_rows, len(FRAME_COLUMNS)))
    line_no = np.empty(n_rows, dtype=np.int64)
    i = 0
    blocks.reverse()
    while blocks:
        values, lines = blocks.pop()
        out[i:i + len(values), : len(KNOWN_COLUMNS)] = values
        line_no[i:i + len(values)] = lines
        i += len(values)
    t = out[:, 0]
    out[:, -1] = t - t[0]
    return pd.DataFrame(out, columns=list(FRAME_COLUMNS), copy=False), line_no
