"""Reading and validating run logs (log format v1).

``read_log`` turns a file (plain or gzip, path / bytes / binary stream) into a
:class:`RawLog` with a float64 frame, or raises :class:`LogError` with one
human-readable line naming the line, column and problem.  ``validate_log`` then
checks the content (sample rate, time order, units, GNSS) and returns a
:class:`ValidationReport` with errors, warnings and facts.  ``load_and_validate``
combines both and raises the first error, so that nothing half-parsed is passed on.

Limits (see docs/ingest.md): no line may be longer than :data:`MAX_LINE_BYTES`
(64 KiB); the reader stops as soon as it has seen that many bytes without a line
end, so a gigabyte-long "header" costs at most ~1 MiB of reading.  The
decompressed text may not exceed :data:`MAX_TEXT_BYTES`.

Only :class:`LogError` is raised for bad content; any other exception is a bug.
"""

from __future__ import annotations

import gzip
import io
import os
import re
import zlib
from dataclasses import dataclass, field
from typing import Any, BinaryIO

import numpy as np
import pandas as pd

from trackscope.track.earth import haversine_m

#: Standard gravity, m/s^2 per g.

#: Longest accepted line (header, comment or data), bytes.
MAX_LINE_BYTES = 64 * 1024
#: Largest accepted (decompressed) log text, bytes (a 60-min 1000 Hz log is ~300 MB).
MAX_TEXT_BYTES = 1024 * 1024 * 1024
#: At most this many comment/blank lines before the header.
MAX_PRELUDE_LINES = 10_000
#: Accepted nominal sample rates, Hz.
MIN_FS_HZ = 50.0
MAX_FS_HZ = 1000.0
#: A time step at least this long splits the run into separately analysed pieces, s.
GAP_SPLIT_S = 0.5
#: The log must hold at least this much sampled time (sum of pieces), s.
MIN_DURATION_S = 10.0
#: GNSS: a time without fixes longer than this is reported as an outage, s.
GNSS_OUTAGE_WARN_S = 5.0
#: GNSS outages up to this long are bridged on acceleration alone, s.
GNSS_OUTAGE_MAX_S = 60.0
#: Below this GNSS / fused speed the train counts as stopped, m/s.
STOP_SPEED_MPS = 0.5
#: A stop longer than this is reported, s.
LONG_STOP_S = 120.0
#: GNSS speeds above this are treated as invalid, m/s (540 km/h).
MAX_SPEED_MPS = 150.0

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

_CHUNK_BYTES = 1024 * 1024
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
        One row per data line, float64 columns: every column of
        :data:`KNOWN_COLUMNS` (optional ones all-NaN when absent; GNSS columns NaN
        on rows without a fix), ``time_s`` exactly as given, plus ``t_s`` = time
        relative to the first sample, s.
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


@dataclass
class ValidationReport:
    """Verdict on a log.

    Attributes
    ----------
    errors : list of str
        Reasons the log cannot be analysed (empty = usable).
    warnings : list of str
        Suspicious but usable features (clipping, long stops, GNSS outages, gaps...).
    facts : dict
        JSON-able figures: ``fs_hz``, ``duration_s``, ``n_rows``, ``n_fix``,
        ``has_speed``, ``has_positions``, ``speed_source``, ``gaps``, ``n_pieces``,
        ``gravity_g``, ``acc_convention``, ...
    """

    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    facts: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when there is no error."""
        return not self.errors

    def raise_for_errors(self) -> None:
        """Raise :class:`LogError` with the first error, if any."""
        if self.errors:
            raise LogError(self.errors[0])

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form ``{"ok", "errors", "warnings", "facts"}``."""
        return {"ok": self.ok, "errors": list(self.errors), "warnings": list(self.warnings),
                "facts": dict(self.facts)}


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


def _text_stream(raw: BinaryIO, to_close: list) -> tuple[io.BufferedIOBase, bool]:
    """Wrap ``raw`` in a buffered stream, transparently gunzipping; returns (stream, gzipped)."""
    head = raw.read(2)
    if not isinstance(head, (bytes, bytearray)):
        raise LogError("the upload is not binary data (opened in text mode?)")
    buffered = io.BufferedReader(_Prefixed(bytes(head), raw), buffer_size=_CHUNK_BYTES)
    if head == b"\x1f\x8b":
        gz = gzip.GzipFile(fileobj=buffered, mode="rb")
        to_close.append(gz)
        return gz, True
    return buffered, False


_GZIP_ERRORS = (EOFError, zlib.error, gzip.BadGzipFile, OSError)


def _gzip_message(exc: BaseException) -> str:
    if isinstance(exc, EOFError):
        return "the gzip data is truncated (it ends before the end-of-stream marker)"
    return f"the gzip data is corrupt ({exc})"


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


def _read_body(stream: io.BufferedIOBase, first_line: int) -> bytes:
    """Read the data part, enforcing the line-length and size caps and rejecting NUL bytes."""
    chunks: list[bytes] = []
    total = 0
    run = 0  # bytes since the last line end
    n_lines = 0  # line ends seen so far in the body
    while True:
        chunk = stream.read(_CHUNK_BYTES)
        if not chunk:
            break
        total += len(chunk)
        if total > MAX_TEXT_BYTES:
            raise LogError(f"the log is larger than {MAX_TEXT_BYTES // 2**20} MiB of text")
        arr = np.frombuffer(chunk, dtype=np.uint8)
        nl = np.flatnonzero(arr == 10)
        if arr.min() == 0:
            pos = int(np.flatnonzero(arr == 0)[0])
            line = first_line + n_lines + int(np.count_nonzero(nl < pos))
            raise LogError(f"line {line} contains binary data (NUL bytes): not a text log")
        if nl.size == 0:
            run += len(chunk)
            longest, where = run, n_lines
        else:
            gaps = np.diff(nl)
            longest, where = run + int(nl[0]) + 1, n_lines
            if gaps.size and int(gaps.max()) > longest:
                k = int(np.argmax(gaps))
                longest, where = int(gaps[k]), n_lines + k + 1
            run = len(chunk) - 1 - int(nl[-1])
            n_lines += int(nl.size)
            if run > longest:
                longest, where = run, n_lines
        if longest > MAX_LINE_BYTES:
            raise LogError(
                f"line {first_line + where} is longer than {MAX_LINE_BYTES // 1024} KiB: not a log v1 file"
            )
        chunks.append(chunk)
    return b"".join(chunks)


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


def _check_field_counts(body: bytes, n_fields: int, first_line: int) -> bool:
    """Every non-blank line must have as many fields as the header; True when the last line is cut short.

    A last line without a line end and with too few fields is a file cut while it was written.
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
    last_cut = idx[-1] == len(ends) - 1 and ends[-1] == arr.size and per_line[idx[-1]] < n_fields - 1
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


def _parse_body(body: bytes, names: list[str], first_line: int) -> tuple[pd.DataFrame, np.ndarray, list[str]]:
    """Parse the data lines into a float64 frame; returns (frame, line numbers, warnings)."""
    warnings: list[str] = []
    all_names = _unique_names(names)
    usecols = [i for i, n in enumerate(names) if n in KNOWN_COLUMNS]
    if re.search(rb"\S", body) is None:  # (no copy of the body, unlike strip())
        raise LogError(f"no data rows after the header (line {first_line - 1})")
    last_cut = _check_field_counts(body, len(names), first_line)
    try:
        df = pd.read_csv(
            io.BytesIO(body), header=None, names=all_names, usecols=usecols,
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
            body.decode("utf-8")
        except UnicodeDecodeError as exc:
            line = first_line + body.count(b"\n", 0, exc.start)
            raise LogError(f"line {line} is not UTF-8 text (binary data?)") from None
        try:
            message = _locate_bad_cell(body, names, usecols, first_line)
        except (ValueError, TypeError, pd.errors.ParserError):
            message = "a cell could not be read as a number"
        raise LogError(message) from None
    line_no = first_line + np.arange(len(df), dtype=np.int64)
    # Blank lines come out as all-NaN rows: drop them (their line numbers go with them).
    blank = None
    if body.startswith((b"\n", b"\r\n")) or b"\n\n" in body or b"\n\r\n" in body:
        blank = df.isna().all(axis=1).to_numpy()
    if blank is not None and blank.any():
        df = df.loc[~blank].reset_index(drop=True)
        line_no = line_no[~blank]
    if len(df) == 0:
        raise LogError(f"no data rows after the header (line {first_line - 1})")
    # A file cut in the middle of its last line: drop that one row, say so.
    if last_cut and len(df) > 1:
        warnings.append(f"the last line ({int(line_no[-1])}) is incomplete and was ignored")
        df = df.iloc[:-1]
        line_no = line_no[:-1]
    for c in OPTIONAL_COLUMNS:
        if c not in df.columns:
            df[c] = np.nan
    df = df[list(KNOWN_COLUMNS)].astype(np.float64)
    t = df["time_s"].to_numpy()
    df["t_s"] = t - t[0]
    return df, line_no, warnings


def read_log(source: str | os.PathLike | bytes | BinaryIO, *, name: str | None = None) -> RawLog:
    """Read a log v1 file (plain or gzip) into a :class:`RawLog`.

    Parameters
    ----------
    source : str, os.PathLike, bytes or binary file-like
        A path (a ``str`` is always a path, never content), the raw bytes of the
        file, or a stream opened in binary mode.  Gzip is detected from the magic bytes.
    name : str, optional
        Name used in messages (default: the file name, or ``"upload"``).

    Returns
    -------
    RawLog
        Parsed rows, float64; not yet validated (see :func:`validate_log`).

    Raises
    ------
    LogError
        For anything that is not a readable log v1 table: empty file, missing header
        or column, non-numeric cell, wrong number of fields, line longer than
        :data:`MAX_LINE_BYTES`, binary data, truncated or corrupt gzip.
    """
    raw, display, to_close = _open_binary(source, name)
    try:
        try:
            stream, gzipped = _text_stream(raw, to_close)
            names, comments, header_line = _read_prelude(stream)
            body = _read_body(stream, header_line + 1)
        except LogError:
            raise
        except _GZIP_ERRORS as exc:
            if isinstance(exc, (EOFError, zlib.error, gzip.BadGzipFile)) or "gzip" in str(exc).lower():
                raise LogError(_gzip_message(exc)) from None
            raise LogError(f"cannot read {display}: {exc}") from None
        frame, line_no, warnings = _parse_body(body, names, header_line + 1)
    finally:
        for f in reversed(to_close):
            try:
                f.close()
            except Exception:  # noqa: BLE001 - closing a broken gzip stream may raise again
                pass
    present = tuple(c for c in KNOWN_COLUMNS if c in names)
    return RawLog(frame=frame, comments=comments, n_rows=len(frame), source_name=display,
                  line_no=line_no, present_columns=present, header_line=header_line,
                  warnings=warnings)


# --------------------------------------------------------------------------- validation


def split_at_gaps(t_s: np.ndarray, gap_s: float = GAP_SPLIT_S) -> list[tuple[int, int]]:
    """Index ranges ``[i0, i1)`` of the stretches between time gaps of at least ``gap_s``.

    Parameters
    ----------
    t_s : numpy.ndarray, shape (n,)
        Non-decreasing sample times, s.
    gap_s : float
        Gap threshold, s.

    Returns
    -------
    list of (int, int)
    """
    if len(t_s) == 0:
        return []
    cuts = np.flatnonzero(np.diff(t_s) >= gap_s) + 1
    bounds = np.concatenate([[0], cuts, [len(t_s)]])
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges ``[i0, i1)`` where ``mask`` is True."""
    if mask.size == 0:
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return list(zip(starts.tolist(), ends.tolist()))


def _fmt_s(seconds: float) -> str:
    if seconds >= 120:
        return f"{seconds / 60:.1f} min"
    return f"{seconds:.1f} s"


def _list_some(items: list[str], n: int = 3) -> str:
    if len(items) <= n:
        return "; ".join(items)
    return "; ".join(items[:n]) + f"; and {len(items) - n} more"


def _vibration_g(acc: np.ndarray, fs_hz: float) -> float:
    """Median over 1-s blocks of the std of |acc|, g (a moving train vibrates, a parked one barely)."""
    block = max(int(round(fs_hz)), 1)
    nb = acc.shape[0] // block
    if nb == 0:
        return float(np.linalg.norm(acc, axis=1).std())
    norm = np.linalg.norm(acc[: nb * block], axis=1).reshape(nb, block)
    return float(np.median(norm.std(axis=1)))


#: Median block std of |acc| above which the accelerometer shows a running train, g.
MOVING_VIBRATION_G = 0.01


def validate_log(raw: RawLog, metadata: dict | None = None) -> ValidationReport:
    """Check a parsed log's content.

    Parameters
    ----------
    raw : RawLog
        From :func:`read_log`.
    metadata : dict, optional
        Metadata (log-format-v1 section 2); its ``sensor`` object is checked against the data.

    Returns
    -------
    ValidationReport
        ``errors`` (the log cannot be analysed), ``warnings`` (usable but suspicious)
        and ``facts``.  Never raises for bad content.
    """
    rep = ValidationReport(warnings=list(raw.warnings))
    err, warn, facts = rep.errors, rep.warnings, rep.facts
    df = raw.frame
    ln = raw.line_no
    n = len(df)
    facts["n_rows"] = int(n)
    facts["source_name"] = raw.source_name
    facts["comments"] = dict(raw.comments)

    # -- required values finite
    bad_cols = []
    for c in REQUIRED_COLUMNS:
        v = df[c].to_numpy()
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.argmax(bad))
            what = "has no value (empty or NaN)" if np.isnan(v[i]) else "is infinite"
            cnt = int(bad.sum())
            more = f" ({cnt} cells)" if cnt > 1 else ""
            bad_cols.append(f"{c} {what} at line {ln[i]}{more}")
    if bad_cols:
        err.append(bad_cols[0] + ("" if len(bad_cols) == 1 else f"; also {len(bad_cols) - 1} other column(s)"))
        return rep
    if n < 2:
        err.append(f"only {n} data row: not a recording")
        return rep

    # -- time order and rate
    t = df["time_s"].to_numpy()
    dt = np.diff(t)
    dec = np.flatnonzero(dt < 0)
    if dec.size:
        i = int(dec[0]) + 1
        err.append(f"time_s decreases at line {ln[i]} (from {t[i - 1]:.6g} to {t[i]:.6g})"
                   + (f"; {dec.size} times in all" if dec.size > 1 else ""))
        return rep
    dup = np.flatnonzero(dt == 0)
    if dup.size:
        first = int(ln[int(dup[0]) + 1])
        if dup.size > 0.01 * n:
            err.append(f"time_s repeats on {dup.size} lines (first at line {first}): "
                       "the time column does not identify the samples")
            return rep
        warn.append(f"time_s repeats on {dup.size} line(s) (first at line {first}): "
                    "the repeated samples are dropped")
    pos = dt[dt > 0]
    if pos.size == 0:
        err.append("time_s never increases: not a recording")
        return rep
    fs = float(1.0 / np.median(pos))
    facts["fs_hz"] = round(fs, 3)
    if fs < MIN_FS_HZ:
        hint = ""
        for factor, unit in ((1e3, "milliseconds"), (1e6, "microseconds"), (1e9, "nanoseconds")):
            if MIN_FS_HZ <= fs * factor <= MAX_FS_HZ:
                hint = f" (time_s looks like {unit}: that would be {fs * factor:.4g} Hz in seconds)"
                break
        err.append(f"sample rate {fs:.3g} Hz is below the {MIN_FS_HZ:.0f} Hz minimum{hint}")
    elif fs > MAX_FS_HZ:
        err.append(f"sample rate {fs:.4g} Hz is above the {MAX_FS_HZ:.0f} Hz maximum")
    nominal = 1.0 / fs
    inner = pos[pos < GAP_SPLIT_S]
    if inner.size:
        facts["jitter_p99_ms"] = round(float(np.percentile(np.abs(inner - nominal), 99)) * 1e3, 3)
        irregular = float(np.mean(np.abs(inner - nominal) > 0.5 * nominal))
        if irregular > 0.05:
            warn.append(f"irregular sampling: {irregular * 100:.0f} % of the intervals differ from "
                        f"the nominal {nominal * 1e3:.1f} ms by more than half (resampled)")

    pieces = split_at_gaps(t)
    gaps = [(int(b), float(t[b] - t[b - 1])) for (_, b) in pieces[:-1]]
    facts["gaps"] = [{"line": int(ln[b]), "t_s": float(t[b - 1] - t[0]), "gap_s": round(g, 3)} for b, g in gaps]
    facts["n_pieces"] = len(pieces)
    sampled = float(sum(t[b - 1] - t[a] for a, b in pieces))
    facts["duration_s"] = round(float(t[-1] - t[0]), 3)
    facts["sampled_s"] = round(sampled, 3)
    if gaps:
        msgs = [f"{_fmt_s(g)} at line {ln[b]}" for b, g in gaps]
        warn.append(f"time gap{'s' if len(gaps) > 1 else ''} of {_list_some(msgs)}: the run is analysed "
                    f"in {len(pieces)} separate pieces (gaps are never filled with invented data)")
    if sampled < MIN_DURATION_S and not err:
        err.append(f"the log covers only {sampled:.1f} s of samples; at least {MIN_DURATION_S:.0f} s are needed")

    # -- units and gravity
    acc = df[list(ACC_COLUMNS)].to_numpy()
    gyro = df[list(GYRO_COLUMNS)].to_numpy()
    norm = np.linalg.norm(acc, axis=1)
    med = float(np.median(norm))
    facts["gravity_g"] = round(med, 4)
    if 5.0 <= med <= 15.0:
        err.append(f"values look like m/s², not g (median |acc| = {med:.2f}; log v1 wants g, "
                   "about 1.0 at rest)")
    elif med < 0.3:
        err.append(f"the acceleration looks gravity-free (median |acc| = {med:.3f} g): log v1 needs the "
                   "raw accelerometer, gravity included")
    elif not 0.8 <= med <= 1.25:
        err.append(f"median |acc| is {med:.2f} g, where a log in g reads about 1 g (gravity): "
                   "check the acceleration units")
    gyro_p99 = float(np.percentile(np.abs(gyro), 99))
    facts["gyro_p99_rps"] = round(gyro_p99, 4)
    if gyro_p99 > 3.0:
        warn.append(f"angular rates up to {gyro_p99:.1f} rad/s (99th percentile): they look like deg/s, "
                    "not rad/s")
    for c, values in [(c, df[c].to_numpy()) for c in ACC_COLUMNS + GYRO_COLUMNS]:
        for ext in (values.max(), values.min()):
            if abs(ext) < (1.02 if c in ACC_COLUMNS else 1.0):
                continue  # a clipped sensor sits at a range limit, never near zero
            hit = values == ext
            cnt = int(hit.sum())
            if cnt >= 3 and cnt >= 1e-4 * n:
                unit = "g" if c in ACC_COLUMNS else "rad/s"
                warn.append(f"{c} looks clipped at {ext:+.3f} {unit} on {cnt} samples "
                            f"(first at line {ln[int(np.argmax(hit))]})")

    # -- metadata sensor object
    sensor = None
    if metadata is not None:
        if not isinstance(metadata, dict):
            err.append("metadata must be a JSON object")
        else:
            sensor = metadata.get("sensor")
    from trackscope.ingest.orientation import check_sensor_metadata, gravity_check

    try:
        m_axes, declared = check_sensor_metadata(sensor)
    except LogError as exc:
        err.append(str(exc))
    else:
        if not err:
            conv, gerr = gravity_check(acc.mean(axis=0), m_axes, declared)
            err.extend(gerr)
            facts["acc_convention"] = conv
            facts["acc_convention_inferred"] = declared is None

    # -- GNSS
    _validate_gnss(df, ln, t, acc, fs, rep)
    return rep


#: A GNSS row repeating the previous fix row's values within this time is a stale copy, s.
STALE_FIX_S = 0.5


def gnss_rows(t_s: np.ndarray, lat_deg: np.ndarray, lon_deg: np.ndarray, speed_mps: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which rows carry a usable GNSS position / speed.

    Some loggers copy the last fix onto every row; a row whose lat, lon and speed all equal
    those of the previous GNSS row less than :data:`STALE_FIX_S` earlier is such a copy and is
    not a new fix. Speeds that are negative (spec: invalid) or above :data:`MAX_SPEED_MPS`
    are not usable.

    Parameters
    ----------
    t_s, lat_deg, lon_deg, speed_mps : numpy.ndarray, shape (n,)

    Returns
    -------
    position_fix, speed_fix, stale : numpy.ndarray of bool, shape (n,)
    """
    any_gnss = np.isfinite(lat_deg) | np.isfinite(lon_deg) | np.isfinite(speed_mps)
    idx = np.flatnonzero(any_gnss)
    stale = np.zeros(t_s.size, dtype=bool)
    if idx.size > 1:
        same = np.ones(idx.size - 1, dtype=bool)
        for v in (lat_deg, lon_deg, speed_mps):
            a, b = v[idx[1:]], v[idx[:-1]]
            same &= (a == b) | (np.isnan(a) & np.isnan(b))
        same &= (t_s[idx[1:]] - t_s[idx[:-1]]) < STALE_FIX_S
        stale[idx[1:][same]] = True
    pos = np.isfinite(lat_deg) & np.isfinite(lon_deg) & ~stale
    with np.errstate(invalid="ignore"):
        spd = np.isfinite(speed_mps) & (speed_mps >= 0) & (speed_mps <= MAX_SPEED_MPS) & ~stale
    return pos, spd, stale


def _validate_gnss(df: pd.DataFrame, ln: np.ndarray, t: np.ndarray, acc: np.ndarray, fs: float,
                   rep: ValidationReport) -> None:
    err, warn, facts = rep.errors, rep.warnings, rep.facts
    lat, lon, spd = (df[c].to_numpy() for c in OPTIONAL_COLUMNS)
    for c, v, lim in (("lat_deg", lat, 90.0), ("lon_deg", lon, 180.0)):
        bad = np.abs(v) > lim  # NaN compares False: no fix is not out of range
        if bad.any():
            i = int(np.argmax(bad))
            err.append(f"{c} {v[i]:g} is out of range at line {ln[i]}")
            return
    if np.isinf(spd).any():
        i = int(np.argmax(np.isinf(spd)))
        err.append(f"speed_mps is infinite at line {ln[i]}")
        return
    one_sided = np.isfinite(lat) != np.isfinite(lon)
    if one_sided.any():
        i = int(np.argmax(one_sided))
        warn.append(f"{int(one_sided.sum())} fix(es) with only one of lat_deg/lon_deg (first at line {ln[i]}) "
                    "are ignored")
    pos_fix, spd_ok, stale = gnss_rows(t, lat, lon, spd)
    too_fast = np.isfinite(spd) & (spd > MAX_SPEED_MPS)
    if too_fast.any():
        warn.append(f"{int(too_fast.sum())} GNSS speed(s) above {MAX_SPEED_MPS:.0f} m/s are ignored "
                    f"(first at line {ln[int(np.argmax(too_fast))]})")
    if stale.any():
        warn.append(f"GNSS values are repeated on {int(stale.sum())} rows less than {STALE_FIX_S} s after "
                    f"the same values (first at line {ln[int(np.argmax(stale))]}): only rows where they "
                    "change are used as fixes")
    n_pos, n_spd = int(pos_fix.sum()), int(spd_ok.sum())
    facts["n_fix"] = int((pos_fix | spd_ok).sum())
    facts["n_position_fix"] = n_pos
    facts["n_speed_fix"] = n_spd
    facts["has_positions"] = n_pos >= 2
    facts["has_speed"] = n_spd >= 2
    if n_spd < 2 and n_pos < 2:
        err.append("no GNSS speed and no distance reference: cannot place the run")
        facts["speed_source"] = None
        return

    moved_m = 0.0
    if n_pos >= 2:
        moved_m = float(np.max(haversine_m(lat[pos_fix][0], lon[pos_fix][0], lat[pos_fix], lon[pos_fix])))
    facts["max_displacement_m"] = round(moved_m, 1)
    source = "speed_mps" if n_spd >= 2 else "positions"
    if n_spd >= 2:
        vmax = float(spd[spd_ok].max())
        facts["max_gnss_speed_mps"] = round(vmax, 3)
        if vmax < STOP_SPEED_MPS:
            if moved_m > 200.0:
                warn.append(f"GNSS speed is {vmax:.2f} m/s or less on every fix although the positions "
                            f"move {moved_m / 1000:.2f} km: speed_mps is ignored and the speed is taken "
                            "from the positions")
                source = "positions"
            elif n_pos < 2 and _vibration_g(acc, fs) > MOVING_VIBRATION_G:
                err.append("GNSS speed is 0 on every fix but the accelerometer shows a moving train: "
                           "speed_mps looks broken and there are no positions to place the run")
                facts["speed_source"] = None
                return
            else:
                err.append(f"the train never moves (GNSS speed {vmax:.2f} m/s or less throughout): "
                           "nothing to analyse")
                facts["speed_source"] = None
                return
    elif moved_m < 50.0:
        err.append(f"the train never moves (GNSS positions stay within {moved_m:.0f} m): nothing to analyse")
        facts["speed_source"] = None
        return
    facts["speed_source"] = source

    # Times without a usable fix (IMU data continues): outages.
    fix = spd_ok if source == "speed_mps" else pos_fix
    tf = t[fix]
    edges = np.concatenate([[t[0]], tf, [t[-1]]])
    d = np.diff(edges)
    idx = np.flatnonzero(d > GNSS_OUTAGE_WARN_S)
    outages = []
    for k in idx:
        t0, t1 = float(edges[k]), float(edges[k + 1])
        line = int(ln[np.searchsorted(t, t0)])
        outages.append({"t0_s": t0 - t[0], "t1_s": t1 - t[0], "duration_s": t1 - t0, "line": line})
    facts["gnss_outages"] = outages
    if outages:
        short = [o for o in outages if o["duration_s"] <= GNSS_OUTAGE_MAX_S]
        long_ = [o for o in outages if o["duration_s"] > GNSS_OUTAGE_MAX_S]
        if short:
            msgs = [f"{_fmt_s(o['duration_s'])} from line {o['line']}" for o in short]
            warn.append(f"GNSS outage{'s' if len(short) > 1 else ''} of {_list_some(msgs)}: the speed is "
                        "carried on acceleration alone")
        if long_:
            msgs = [f"{_fmt_s(o['duration_s'])} from line {o['line']}" for o in long_]
            warn.append(f"GNSS outage{'s' if len(long_) > 1 else ''} of {_list_some(msgs)} exceed"
                        f"{'' if len(long_) > 1 else 's'} {GNSS_OUTAGE_MAX_S:.0f} s: only the first and last "
                        f"{GNSS_OUTAGE_MAX_S / 2:.0f} s are analysed on acceleration alone")
    if tf.size >= 2:
        facts["gnss_interval_s"] = round(float(np.median(np.diff(tf))), 3)
    if source == "speed_mps" and n_pos >= 10:
        _check_speed_against_positions(t, lat, lon, spd, pos_fix & spd_ok, rep)
    # Long stops, from the GNSS speed.
    if source == "speed_mps":
        sv = spd[spd_ok]
        stops = []
        for a, b in _runs(sv < STOP_SPEED_MPS):
            t0 = tf[a - 1] if a > 0 else t[0]
            t1 = tf[b] if b < tf.size else t[-1]
            if t1 - t0 > LONG_STOP_S:
                stops.append((float(t0), float(t1)))
        if stops:
            msgs = [f"{_fmt_s(t1 - t0)} at line {ln[np.searchsorted(t, t0)]}" for t0, t1 in stops]
            warn.append(f"long stop{'s' if len(stops) > 1 else ''} of {_list_some(msgs)} "
                        "(not analysed)")
        facts["long_stops"] = [{"t0_s": a - t[0], "t1_s": b - t[0]} for a, b in stops]


def _check_speed_against_positions(t, lat, lon, spd, both, rep: ValidationReport) -> None:
    """Compare speed_mps with the speed implied by the positions (catches km/h and broken columns)."""
    tb, la, lo, vb = t[both], lat[both], lon[both], spd[both]
    if tb.size < 10:
        return
    w = 5  # chord over 5 fix intervals: position noise matters less
    d = haversine_m(la[:-w], lo[:-w], la[w:], lo[w:])
    dur = tb[w:] - tb[:-w]
    v_pos = d / np.where(dur > 0, dur, np.nan)
    c = np.concatenate([[0.0], np.cumsum(vb)])
    v_gnss = (c[w + 1:] - c[: c.size - w - 1]) / (w + 1)  # mean of the w + 1 fixes of each chord
    moving = np.isfinite(v_pos) & (v_pos > 3.0) & (dur < 5 * w)
    if np.count_nonzero(moving) < 5:
        return
    ratio = float(np.median(v_gnss[moving] / v_pos[moving]))
    rep.facts["speed_to_position_ratio"] = round(ratio, 4)
    if 3.2 <= ratio <= 4.0:
        rep.errors.append(f"speed_mps looks like km/h, not m/s ({ratio:.2f} × the speed implied by the "
                          "positions)")
    elif abs(ratio - 1.0) > 0.2:
        rep.warnings.append(f"speed_mps is {ratio:.2f} × the speed implied by the positions: check the GNSS "
                            "speed column")


def load_and_validate(
    source: str | os.PathLike | bytes | BinaryIO,
    metadata: dict | None = None,
    *,
    name: str | None = None,
) -> tuple[RawLog, ValidationReport]:
    """Read and validate a log; raise on the first error.

    Parameters
    ----------
    source : str, os.PathLike, bytes or binary file-like
        See :func:`read_log`.
    metadata : dict, optional
        Metadata (log-format-v1 section 2).
    name : str, optional
        Name used in messages.

    Returns
    -------
    raw : RawLog
    report : ValidationReport
        With no errors (warnings and facts only).

    Raises
    ------
    LogError
        The first reading or validation error.
    """
    raw = read_log(source, name=name)
    report = validate_log(raw, metadata)
    report.raise_for_errors()
    return raw, report


# --------------------------------------------------------------------------- metadata files


def sidecar_path(log_path: str | os.PathLike) -> str:
    """The JSON sidecar a log may have: same base name, ``.json`` (``run.csv.gz`` -> ``run.json``)."""
    p = os.fspath(log_path)
    base = p
    for ext in (".gz", ".csv", ".txt", ".log"):
        if base.lower().endswith(ext):
            base = base[: -len(ext)]
    return base + ".json"


def read_metadata(path: str | os.PathLike) -> dict:
    """Load a metadata JSON file (log-format-v1 section 2).

    Raises
    ------
    LogError
        Unreadable file, invalid JSON (with its line), or not a JSON object.
    """
    import json

    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_LINE_BYTES * 16 + 1)
    except OSError as exc:
        raise LogError(f"cannot open metadata {os.fspath(path)}: {exc.strerror or exc}") from None
    if len(data) > MAX_LINE_BYTES * 16:
        raise LogError(f"metadata {os.path.basename(os.fspath(path))} is larger than 1 MiB")
    try:
        meta = json.loads(data.decode("utf-8-sig"))
    except UnicodeDecodeError:
        raise LogError(f"metadata {os.path.basename(os.fspath(path))} is not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise LogError(f"metadata {os.path.basename(os.fspath(path))}: invalid JSON at line {exc.lineno}, "
                       f"column {exc.colno}: {exc.msg}") from None
    if not isinstance(meta, dict):
        raise LogError(f"metadata {os.path.basename(os.fspath(path))} must be a JSON object")
    return meta
