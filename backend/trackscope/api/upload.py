"""Streaming multipart reception: the uploaded file goes straight to a temp file in the data dir.

Bytes are counted and hashed (SHA-256) while they arrive; a body over the limit is refused with 413
as soon as the count passes it (or before reading anything when Content-Length already says so).
Nothing is kept in memory but the small form fields.

What follows the reception is bounded per process: at most ``TRACKSCOPE_UPLOAD_CONCURRENCY`` uploads are
inspected and validated at once (:func:`validation_slot`); the inspection (:func:`inspect`) streams the
decompressed file once to apply the inflated-size and line caps (413) and to compute its content hash,
before any parser sees it; afterwards freed memory is handed back to the operating system.

An upload is stored only if its client is still connected when validation has finished
(:func:`client_gone`): a client that timed out does not find its file stored minutes later. Uploads are
idempotent by content, so a client that is unsure retries and gets 200 with the run if it was stored.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import ctypes.util
import hashlib
import logging
import os
import re
import tempfile
import unicodedata
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote

from fastapi import HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from python_multipart.multipart import MultipartParser, parse_options_header

from trackscope.config import get_settings
from trackscope.db.content import Content, ContentLimitError, scan_limited
from trackscope.ingest.limits import ReadLimits
from trackscope.ingest.reader import LogError
from trackscope.ingest.validation import load_and_validate

log = logging.getLogger("trackscope.api")

MAX_FIELD_BYTES = 1024 * 1024  # metadata JSON and other small fields
#: Longest stored file name, characters (the ``filename`` columns).
MAX_FILENAME_CHARS = 255
_EXT_FILENAME = re.compile(rb"filename\*\s*=\s*([^;]+)", re.IGNORECASE)


def part_filename(disposition: bytes, opts: dict[bytes, bytes]) -> str | None:
    """The file name of a multipart part: RFC 5987/2231 ``filename*=UTF-8''...`` (which python-multipart
    ignores) over plain ``filename="..."`` (browsers and curl send UTF-8 there); None if neither."""
    m = _EXT_FILENAME.search(disposition)
    if m:
        charset, _, rest = m.group(1).strip().strip(b'"').partition(b"'")
        _lang, _, encoded = rest.partition(b"'")
        try:
            return unquote(encoded.decode("ascii"), encoding=charset.decode("ascii") or "utf-8", errors="replace")
        except (LookupError, UnicodeDecodeError):
            pass
    fn = opts.get(b"filename")
    return fn.decode("utf-8", "replace") if fn is not None else None


def safe_filename(name: str, default: str = "upload.csv") -> str:
    """A client's file name as stored: the last path component, without control or format characters
    (NUL cannot be stored by PostgreSQL, newlines break headers), at most :data:`MAX_FILENAME_CHARS`."""
    base = os.path.basename(name.replace("\\", "/"))
    base = "".join(c for c in base if unicodedata.category(c) not in ("Cc", "Cf", "Cs")).strip()
    return base[-MAX_FILENAME_CHARS:] or default


@dataclass
class ReceivedFile:
    """A received upload (the temp file is the caller's to move or delete)."""

    path: Path | None = None
    filename: str = ""
    size_bytes: int = 0
    sha256: str = ""
    fields: dict[str, str] = field(default_factory=dict)

    def cleanup(self) -> None:
        if self.path is not None:
            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass


def too_large(limit_bytes: int) -> HTTPException:
    """413 naming the limit."""
    size = f"{limit_bytes / 1048576:.0f} MB" if limit_bytes >= 1048576 else f"{limit_bytes // 1024} KiB"
    return HTTPException(413, f"upload larger than the limit of {size}")


async def read_small_body(request: Request, limit_bytes: int) -> bytes:
    """The whole request body, refused with 413 as soon as it passes ``limit_bytes`` (JSON bodies we parse
    ourselves, so that their size and nesting are bounded before a parser sees them)."""
    length = request.headers.get("content-length")
    if length is not None and length.isdigit() and int(length) > limit_bytes:
        raise too_large(limit_bytes)
    buf = bytearray()
    async for chunk in request.stream():
        buf += chunk
        if len(buf) > limit_bytes:
            raise too_large(limit_bytes)
    return bytes(buf)


async def receive_multipart(request: Request, tmp_dir: Path, limit_bytes: int, file_field: str = "file") -> ReceivedFile:
    """Receive ``multipart/form-data`` with one file part ``file_field``.

    Raises
    ------
    HTTPException
        413 over the limit, 422 for a body that is not multipart or has no file part.
    """
    length = request.headers.get("content-length")
    if length is not None:
        try:
            if int(length) > limit_bytes + MAX_FIELD_BYTES:
                raise too_large(limit_bytes)
        except ValueError:
            raise HTTPException(400, "bad Content-Length") from None
    ctype, params = parse_options_header(request.headers.get("content-type", ""))
    if ctype != b"multipart/form-data" or b"boundary" not in params:
        raise HTTPException(422, "expected multipart/form-data with a 'file' part")

    out = ReceivedFile()
    state: dict = {"name": None, "filename": None, "header_field": b"", "header_value": b"", "headers": {},
                   "fh": None, "hasher": None, "buf": bytearray(), "size": 0, "error": None}

    def on_part_begin():
        state.update(name=None, filename=None, headers={}, buf=bytearray())

    def on_header_field(data, start, end):
        state["header_field"] += data[start:end]

    def on_header_value(data, start, end):
        state["header_value"] += data[start:end]

    def on_header_end():
        state["headers"][state["header_field"].decode("latin-1").lower()] = state["header_value"]
        state["header_field"], state["header_value"] = b"", b""

    def on_headers_finished():
        raw_disposition = state["headers"].get("content-disposition", b"")
        _disp, opts = parse_options_header(raw_disposition)
        state["name"] = opts.get(b"name", b"").decode("utf-8", "replace")
        state["filename"] = part_filename(raw_disposition, opts)
        if state["name"] == file_field and state["filename"] is not None and out.path is None:
            fd, path = tempfile.mkstemp(prefix="upload-", dir=tmp_dir)
            state["fh"] = os.fdopen(fd, "wb")
            state["hasher"] = hashlib.sha256()
            out.path = Path(path)
            out.filename = safe_filename(state["filename"])

    def on_part_data(data, start, end):
        chunk = data[start:end]
        if state["fh"] is not None:
            state["size"] += len(chunk)
            if state["size"] > limit_bytes:
                state["error"] = too_large(limit_bytes)
                return
            state["fh"].write(chunk)
            state["hasher"].update(chunk)
        else:  # a small field (also when sent as a file part, e.g. curl -F metadata=@run.json)
            if len(state["buf"]) + len(chunk) > MAX_FIELD_BYTES:
                state["error"] = HTTPException(413, f"form field {state['name']!r} too large")
                return
            state["buf"] += chunk

    def on_part_end():
        if state["fh"] is not None:
            state["fh"].close()
            state["fh"] = None
            out.size_bytes = state["size"]
            out.sha256 = state["hasher"].hexdigest()
        elif state["name"] and state["name"] != file_field:
            out.fields[state["name"]] = bytes(state["buf"]).decode("utf-8-sig", "replace")

    parser = MultipartParser(params[b"boundary"], {
        "on_part_begin": on_part_begin, "on_part_data": on_part_data, "on_part_end": on_part_end,
        "on_header_field": on_header_field, "on_header_value": on_header_value,
        "on_header_end": on_header_end, "on_headers_finished": on_headers_finished,
    })
    try:
        async for chunk in request.stream():
            parser.write(chunk)
            if state["error"] is not None:
                raise state["error"]
        parser.finalize()
    except HTTPException:
        if state["fh"] is not None:
            state["fh"].close()
        out.cleanup()
        raise
    except Exception as exc:  # malformed multipart from the client
        if state["fh"] is not None:
            state["fh"].close()
        out.cleanup()
        raise HTTPException(422, f"malformed multipart body: {exc}") from None
    if out.path is None or not out.sha256:
        out.cleanup()
        raise HTTPException(422, f"no file in form field '{file_field}'")
    return out


# ---------------------------------------------------------------------------------------------- after reception
@contextlib.asynccontextmanager
async def validation_slot(request: Request):
    """One of the app's ``TRACKSCOPE_UPLOAD_CONCURRENCY`` slots for inspecting and validating an upload
    (waited for in the event loop, holding no thread); freed memory is returned to the OS afterwards."""
    slots = getattr(request.app.state, "validation_slots", None)
    if slots is None:  # app used without its lifespan (e.g. a TestClient outside ``with``)
        slots = request.app.state.validation_slots = asyncio.Semaphore(get_settings().upload_concurrency)
    async with slots:
        state = request.app.state
        state.validating = getattr(state, "validating", 0) + 1
        try:
            yield
        finally:
            state.validating -= 1
            await run_in_threadpool(release_memory)


def inspect(rec: ReceivedFile, limits: ReadLimits) -> Content:
    """Stream the received file once (:func:`trackscope.db.content.scan_file`) with the caps the parser
    applies too (``limits``; :func:`trackscope.db.content.scan_limited`).

    Raises
    ------
    HTTPException
        413 naming the cap the file passes.
    """
    try:
        return scan_limited(rec.path, limits)
    except ContentLimitError as exc:
        raise HTTPException(413, f"{rec.filename}: {exc}") from None


def validate_log_file(path: Path, metadata: dict | None, name: str, limits: ReadLimits | None = None) -> None:
    """:func:`trackscope.ingest.validation.load_and_validate`, keeping nothing of the parsed log.

    The error is raised anew outside the handler, so that neither it nor the worker thread, which holds
    on to the last result or exception of its call until the next one, keeps the reader's frames (and
    with them the parsed arrays, hundreds of MB for a log at the caps) alive after the request.

    Raises
    ------
    LogError
        The validator's one-line message.
    """
    message = None
    try:
        load_and_validate(path, metadata, name=name, **({"limits": limits} if limits else {}))
    except LogError as exc:
        message = str(exc)
    if message is not None:
        raise LogError(message)


async def client_gone(request: Request, rec: ReceivedFile) -> bool:
    """True (and logged) when the client has disconnected: its upload is then not stored."""
    if await request.is_disconnected():
        log.info("upload %s (%s) discarded: the client disconnected before it was stored", rec.filename,
                 rec.sha256[:12])
        return True
    return False


_libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")


def release_memory() -> None:
    """Hand freed heap memory back to the operating system (glibc ``malloc_trim``; a no-op elsewhere)."""
    trim = getattr(_libc, "malloc_trim", None)
    if trim is not None:
        trim(0)
