"""Storage operations shared by the API, the worker and the commands (callers own the transaction)."""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import math
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session as DbSession

from trackscope.db import arrays, blobstore
from trackscope.db import models as m


def _get(obj: Any, name: str, default: Any = None) -> Any:
    if isinstance(obj, dict):
        return obj.get(name, default)
    value = getattr(obj, name, default)
    return value() if callable(value) and name in ("sections",) else value


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def sha256_json(obj: Any) -> str:
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()


def jsonable(obj: Any) -> Any:
    """Deep copy with NaN/inf -> None and numpy scalars/arrays -> Python (for JSON columns)."""
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if hasattr(obj, "to_dict") and callable(obj.to_dict):
        return jsonable(obj.to_dict())
    return obj


def _finite(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def parse_time(value: Any) -> dt.datetime | None:
    """ISO-8601 text -> aware datetime (UTC if no offset), None if absent/unparseable."""
    if not value:
        return None
    try:
        t = dt.datetime.fromisoformat(str(value).replace("Z", "+00:00"))
    except (ValueError, TypeError, OverflowError):
        return None
    # Normalised to UTC: SQLite keeps no offset, so an aware time must be stored as UTC wall time
    # (08:05+09:00 would otherwise come back as 08:05 UTC). The original text stays in the metadata.
    return t.astimezone(dt.timezone.utc) if t.tzinfo else t.replace(tzinfo=dt.timezone.utc)


def utc_offset_text(value: Any) -> str | None:
    """UTC offset an ISO-8601 time was written in ("+09:00", "-05:30", "+00:00" for Z), None if it has none.

    The stored start time is UTC (see :func:`parse_time`); this keeps the zone the recording gave, so
    that pages can show the time as it was recorded.
    """
    if not value:
        return None
    try:
        t = dt.datetime.fromisoformat(str(value).replace("Z", "+00:00"))
    except (ValueError, TypeError, OverflowError):
        return None
    off = t.utcoffset()
    if off is None:
        return None
    minutes = int(off.total_seconds() // 60)
    sign = "-" if minutes < 0 else "+"
    return f"{sign}{abs(minutes) // 60:02d}:{abs(minutes) % 60:02d}"


# ---------------------------------------------------------------------------------------------- lines
def line_from_definition(definition: dict[str, Any]):
    """Validate a line definition with trackscope.ingest.line.load_line (ValueError if invalid)."""
    from trackscope.ingest.line import load_line

    return load_line(definition)


def _tolerances_json(line_obj: Any, definition: dict[str, Any]) -> Any:
    tol = _get(line_obj, "tolerances", None)
    if tol is None:
        return definition.get("tolerances")
    return jsonable(tol)


def upsert_line(db: DbSession, definition: dict[str, Any]) -> tuple[m.Line, bool]:
    """Store (or replace) a line, its stations and sections from a line definition.

    Returns ``(row, changed)``; ``changed`` is False when an identical definition was stored already.
    Raises ValueError (incl. the line loader's errors) for an invalid definition.
    """
    line_obj = line_from_definition(definition)
    to_dict = getattr(line_obj, "to_dict", None)
    stored_def = jsonable(to_dict()) if callable(to_dict) else jsonable(definition)
    digest = sha256_json(stored_def)
    code = str(_get(line_obj, "code"))
    row = db.scalar(select(m.Line).where(m.Line.code == code))
    if row is not None and row.definition_sha256 == digest:
        return row, False
    if row is None:
        row = m.Line(code=code)
        db.add(row)
    row.name = str(_get(line_obj, "name", "") or "")
    row.definition = stored_def
    row.definition_sha256 = digest
    row.tolerances = _tolerances_json(line_obj, definition)
    row.updated_at = m.utcnow()
    stations = list(_get(line_obj, "stations", []) or [])
    if row.id is not None:  # replace: delete the old stations/sections first (unique codes per line)
        row.stations.clear()
        row.sections.clear()
        db.flush()
    row.stations = [
        m.Station(code=str(_get(s, "code")), name=str(_get(s, "name", "") or ""),
                  chainage_m=float(_get(s, "chainage_m")), lat_deg=_finite(_get(s, "lat_deg")),
                  lon_deg=_finite(_get(s, "lon_deg")))
        for s in stations
    ]
    secs = line_obj.sections() if callable(getattr(line_obj, "sections", None)) else _get(line_obj, "sections", [])
    row.sections = [
        m.TrackSection(code=str(_get(s, "code")), from_station=str(_get(s, "from_station", None) or _get(s, "from_code")),
                       to_station=str(_get(s, "to_station", None) or _get(s, "to_code")), start_m=float(_get(s, "start_m")),
                       end_m=float(_get(s, "end_m")))
        for s in secs
    ]
    length = _get(line_obj, "length_m", None)
    if length is None and stations:
        length = max(float(_get(s, "chainage_m")) for s in stations) - min(float(_get(s, "chainage_m")) for s in stations)
    row.length_m = float(length) if length is not None else None
    db.flush()
    return row, True


def line_object(row: m.Line):
    """The pipeline's Line for a stored line."""
    return line_from_definition(row.definition)


# ---------------------------------------------------------------------------------------------- references
REFERENCE_COLUMNS = ("vertical_mm", "lateral_mm", "vertical_versine_mm", "lateral_versine_mm")


def _reference_arrays(ref_obj: Any) -> tuple[Any, dict[str, Any]]:
    """(chainage_m array, {column: array}) from a Reference, whatever its exact attribute names."""
    import numpy as np

    profile = getattr(ref_obj, "profile", None)
    if profile is not None and hasattr(profile, "columns"):
        df = profile
        dist_col = "chainage_m" if "chainage_m" in df.columns else "distance_m"
        dist = df[dist_col].to_numpy(float)
        cols = {c: df[c].to_numpy(float) for c in df.columns if c != dist_col and np.issubdtype(df[c].dtype, np.number)}
        return dist, cols
    channels = getattr(ref_obj, "channels", None)
    if isinstance(channels, dict) and getattr(ref_obj, "chainage_m", None) is not None:
        return np.asarray(ref_obj.chainage_m, float), {k: np.asarray(v, float) for k, v in channels.items()}
    dist = None
    for name in ("chainage_m", "distance_m"):
        if getattr(ref_obj, name, None) is not None:
            dist = np.asarray(getattr(ref_obj, name), float)
            break
    cols = {}
    for name in ("vertical_mm", "lateral_mm", "vertical_versine_mm", "lateral_versine_mm", "gauge_mm", "cant_mm",
                 "curvature_1pm"):
        v = getattr(ref_obj, name, None)
        if v is not None:
            cols[name] = np.asarray(v, float)
    return dist, cols


def store_reference(db: DbSession, line: m.Line, data: bytes, filename: str = "") -> tuple[m.ReferenceRecording, bool]:
    """Validate (trackscope.ingest.reference.load_reference), store the raw file and its arrays.

    The new reference becomes the line's current one. Returns ``(row, created)``.
    Raises ValueError for a file the loader rejects.
    """
    import numpy as np

    from trackscope.ingest.reference import load_reference

    sha = hashlib.sha256(data).hexdigest()
    existing = db.scalar(select(m.ReferenceRecording).where(
        m.ReferenceRecording.line_id == line.id, m.ReferenceRecording.sha256 == sha))
    if existing is not None:
        return existing, False
    ref_obj = load_reference(data, line.code)
    dist, cols = _reference_arrays(ref_obj)
    for old in db.scalars(select(m.ReferenceRecording).where(m.ReferenceRecording.line_id == line.id)):
        old.is_current = False
    row = m.ReferenceRecording(line_id=line.id, sha256=sha, filename=filename, size_bytes=len(data), is_current=True,
                               recorded_at=str((getattr(ref_obj, "source", None) or {}).get("recorded_at", "") or "")
                               or None)
    if dist is not None and dist.size:
        order = np.argsort(dist, kind="stable")
        dist = dist[order]
        row.n_points, row.start_m, row.end_m = int(dist.size), float(dist[0]), float(dist[-1])
        row.arrays = [m.ReferenceArray(name="distance_m", dtype="<f8", data=arrays.encode(dist, "<f8"))]
        row.arrays += [m.ReferenceArray(name=k, data=arrays.encode(np.asarray(v)[order])) for k, v in cols.items()
                       if np.asarray(v).shape == dist.shape]
    summary = getattr(ref_obj, "summary", None)
    row.info = jsonable(summary() if callable(summary) else {"columns": sorted(cols)})
    blobstore.put_bytes(data)
    db.add(row)
    db.flush()
    return row, True


def current_reference(db: DbSession, line_id: int) -> m.ReferenceRecording | None:
    return db.scalar(select(m.ReferenceRecording).where(
        m.ReferenceRecording.line_id == line_id, m.ReferenceRecording.is_current.is_(True)
    ).order_by(m.ReferenceRecording.id.desc()))


def reference_object(row: m.ReferenceRecording, line_code: str):
    from trackscope.ingest.reference import load_reference

    return load_reference(blobstore.read_bytes(row.sha256), line_code)


# ---------------------------------------------------------------------------------------------- runs
def _text(value: Any, max_len: int) -> str | None:
    """Metadata value -> bounded text for an indexed column (None when absent)."""
    if value is None or value == "":
        return None
    if not isinstance(value, str):
        value = json.dumps(value) if isinstance(value, (dict, list)) else str(value)
    return value[:max_len]


def apply_metadata(db: DbSession, run: m.Run, metadata: dict[str, Any]) -> None:
    """Copy the indexed metadata fields onto the run row (bounded text whatever the client sent)."""
    from trackscope.api.security import get_or_create_device

    run.metadata_json = jsonable(metadata)
    run.line_code = _text(metadata.get("line"), 50)
    run.direction = _text(metadata.get("direction"), 20)
    run.from_station = _text(metadata.get("from_station"), 50)
    run.to_station = _text(metadata.get("to_station"), 50)
    run.train = _text(metadata.get("train"), 100)
    veh = metadata.get("vehicle")
    if isinstance(veh, dict):
        veh = veh.get("name") or veh.get("base") or "custom"
    run.vehicle = _text(veh, 100)
    run.started_at = parse_time(metadata.get("started_at"))
    dev = get_or_create_device(db, _text(metadata.get("device"), 100))
    run.device_id = dev.id if dev else None


def add_run(db: DbSession, *, tmp_path: Path, sha256: str, size_bytes: int, filename: str,
            metadata: dict[str, Any], uploaded_by: str | None) -> tuple[m.Run, bool]:
    """Store an upload: the raw file (moved from ``tmp_path``) and the run row, committed together.

    Returns ``(run, duplicate)``; a duplicate (same SHA-256) leaves the existing run unchanged and
    removes the temp file. On failure the stored file is removed again and the error re-raised.
    """
    existing = db.scalar(select(m.Run).where(m.Run.sha256 == sha256))
    if existing is not None:
        tmp_path.unlink(missing_ok=True)
        return existing, True
    _, created = blobstore.put_file(tmp_path, sha256)
    try:
        run = m.Run(sha256=sha256, filename=filename[:255], size_bytes=size_bytes, uploaded_by=uploaded_by,
                    status=m.QUEUED, queued_at=m.utcnow())
        apply_metadata(db, run, metadata)
        db.add(run)
        db.commit()
    except Exception:
        db.rollback()
        # Another request may have stored the same file at the same moment: that one wins.
        again = db.scalar(select(m.Run).where(m.Run.sha256 == sha256))
        if again is not None:
            return again, True
        if created:
            blobstore.discard(sha256)
        raise
    return run, False
