"""Storage operations shared by the API, the worker and the commands (callers own the transaction)."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import delete, or_, select, update
from sqlalchemy.orm import Session as DbSession

from trackscope.config import get_settings
from trackscope.db import arrays, blobstore
from trackscope.db.content import scan_limited
from trackscope.db import models as m
from trackscope.track.line import Line, load_line
from trackscope.ingest.metadata import MetadataError, RunMetadata, check_metadata, check_on_line
from trackscope.ingest.reference import Reference, load_reference


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def sha256_json(obj: Any) -> str:
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()


def jsonable(obj: Any) -> Any:
    """Deep copy with NaN/inf -> None and numpy scalars/arrays -> Python (for JSON columns)."""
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


# ---------------------------------------------------------------------------------------------- lines
def upsert_line(db: DbSession, definition: dict[str, Any]) -> tuple[m.Line, bool]:
    """Store (or replace) a line, its stations and sections from a line definition.

    Returns ``(row, changed)``; ``changed`` is False when an identical definition was stored already.
    Raises ValueError (the line loader's :class:`~trackscope.track.line.LineError`) for an invalid definition.
    """
    line_obj = load_line(definition)
    stored_def = jsonable(line_obj.to_dict())
    digest = sha256_json(stored_def)
    row = db.scalar(select(m.Line).where(m.Line.code == line_obj.code))
    if row is not None and row.definition_sha256 == digest:
        return row, False
    if row is None:
        row = m.Line(code=line_obj.code)
        db.add(row)
    row.name = line_obj.name or ""
    row.definition = stored_def
    row.definition_sha256 = digest
    row.tolerances = jsonable(line_obj.tolerances) if line_obj.tolerances else None
    row.updated_at = m.utcnow()
    if row.id is not None:  # replace: delete the old stations/sections first (unique codes per line)
        row.stations.clear()
        row.sections.clear()
        db.flush()
    row.stations = [m.Station(code=s.code, name=s.name or "", chainage_m=float(s.chainage_m),
                              lat_deg=_finite(s.lat_deg), lon_deg=_finite(s.lon_deg)) for s in line_obj.stations]
    row.sections = [m.TrackSection(code=s.code, from_station=s.from_code, to_station=s.to_code,
                                   start_m=float(s.start_m), end_m=float(s.end_m)) for s in line_obj.sections()]
    row.length_m = float(line_obj.length_m)
    db.flush()
    return row, True


def line_object(row: m.Line) -> Line:
    """The pipeline's Line for a stored line."""
    return load_line(row.definition)


# ---------------------------------------------------------------------------------------------- references
def store_reference(db: DbSession, line: m.Line, data: bytes | Path, filename: str = "",
                    sha256: str | None = None) -> tuple[m.ReferenceRecording, bool]:
    """Validate (trackscope.ingest.reference.load_reference), store the raw file and its arrays.

    ``data`` is the file's content or a received temp file (moved into the raw store when accepted; the
    loader reads it from disk). The new reference becomes the line's current one. Returns
    ``(row, created)``. Raises ValueError for a file the loader rejects.
    """
    if isinstance(data, Path):
        sha = sha256 or blobstore.sha256_file(data)
        size = data.stat().st_size
    else:
        sha = hashlib.sha256(data).hexdigest()
        size = len(data)
    existing = db.scalar(select(m.ReferenceRecording).where(
        m.ReferenceRecording.line_id == line.id, m.ReferenceRecording.sha256 == sha))
    if existing is not None:
        return existing, False
    ref_obj = load_reference(data, line.code, limits=get_settings().reference_limits())
    for old in db.scalars(select(m.ReferenceRecording).where(m.ReferenceRecording.line_id == line.id)):
        old.is_current = False
    recorded_at = ref_obj.source.get("recorded_at")
    row = m.ReferenceRecording(line_id=line.id, sha256=sha, filename=filename[:255], size_bytes=size,
                               is_current=True, recorded_at=str(recorded_at)[:64] if recorded_at else None)
    dist = np.asarray(ref_obj.chainage_m, dtype=float)
    if dist.size:
        order = np.argsort(dist, kind="stable")
        dist = dist[order]
        row.n_points, row.start_m, row.end_m = int(dist.size), float(dist[0]), float(dist[-1])
        row.arrays = [m.ProfileArray(name="distance_m", dtype="<f8", data=arrays.encode(dist, "<f8"))]
        row.arrays += [m.ProfileArray(name=k, data=arrays.encode(np.asarray(v, dtype=float)[order]))
                       for k, v in ref_obj.channels.items() if np.shape(v) == dist.shape]
    row.info = jsonable(ref_obj.summary())
    if isinstance(data, Path):
        blobstore.put_file(data, sha)
    else:
        blobstore.put_bytes(data)
    db.add(row)
    db.flush()
    return row, True


def current_reference(db: DbSession, line_id: int) -> m.ReferenceRecording | None:
    """The line's current reference recording, or None."""
    return db.scalar(select(m.ReferenceRecording).where(
        m.ReferenceRecording.line_id == line_id, m.ReferenceRecording.is_current.is_(True)
    ).order_by(m.ReferenceRecording.id.desc()))


def reference_object(row: m.ReferenceRecording, line_code: str) -> Reference:
    """The pipeline's Reference for a stored recording (parsed again from the kept raw file)."""
    return load_reference(blobstore.read_bytes(row.sha256), line_code, limits=get_settings().reference_limits())


# ---------------------------------------------------------------------------------------------- runs
def get_or_create_device(db: DbSession, code: str | None) -> m.Device | None:
    """The device row with this code (created when new), or None for no code."""
    if not code:
        return None
    code = str(code)[:100]
    dev = db.scalar(select(m.Device).where(m.Device.code == code))
    if dev is None:
        dev = m.Device(code=code)
        db.add(dev)
        db.flush()
    return dev


def check_run_metadata(db: DbSession, metadata: dict[str, Any] | None) -> RunMetadata:
    """The one metadata validator (:func:`trackscope.ingest.metadata.check_metadata`) plus what only the
    database knows: stored vehicle names, the line, and its stations.

    Raises
    ------
    MetadataError
        The first problem, as one line.
    """
    meta = check_metadata(metadata, vehicles=set(db.scalars(select(m.Vehicle.name))))
    if meta.line is not None:
        line = db.scalar(select(m.Line).where(m.Line.code == meta.line))
        if line is None:
            known = ", ".join(db.scalars(select(m.Line.code).order_by(m.Line.code))) or "none stored"
            raise MetadataError(f"metadata line {meta.line!r} is unknown (lines: {known})")
        check_on_line(meta, line.code, {s.code: s.chainage_m for s in line.stations})
    return meta


def apply_metadata(db: DbSession, run: m.Run, meta: RunMetadata) -> None:
    """Store checked metadata on the run row: the whole object and its indexed fields."""
    run.metadata_json = jsonable(meta.raw)
    run.line_code = meta.line
    run.direction = meta.direction
    run.from_station = meta.from_station
    run.to_station = meta.to_station
    run.train = meta.train
    run.vehicle = meta.vehicle_name
    run.started_at = meta.started_at
    dev = get_or_create_device(db, meta.device)
    run.device_id = dev.id if dev else None


def find_run_by_content(db: DbSession, sha256: str, content_sha256: str | None) -> m.Run | None:
    """The run stored with these bytes, or with this content (:mod:`trackscope.db.content`), or None."""
    cond = m.Run.sha256 == sha256
    if content_sha256:
        cond = or_(cond, m.Run.content_sha256 == content_sha256)
    return db.scalars(select(m.Run).where(cond).order_by(m.Run.id)).first()


def add_run(db: DbSession, *, tmp_path: Path, sha256: str, size_bytes: int, filename: str,
            metadata: dict[str, Any], uploaded_by: str | None, content_sha256: str | None = None
            ) -> tuple[m.Run, bool]:
    """Store an upload: the raw file (moved from ``tmp_path``) and the run row, committed together.

    Returns ``(run, duplicate)``; a duplicate (same SHA-256, or same content: ``content_sha256``, computed
    here when not given) leaves the existing run unchanged and removes the temp file. On failure the
    stored file is removed again and the error re-raised.

    Raises
    ------
    MetadataError
        Metadata that :func:`check_run_metadata` refuses (nothing stored).
    """
    try:
        meta = check_run_metadata(db, metadata)
    except MetadataError:
        tmp_path.unlink(missing_ok=True)
        raise
    if content_sha256 is None:
        content_sha256 = scan_limited(tmp_path, get_settings().log_limits()).sha256
    existing = find_run_by_content(db, sha256, content_sha256)
    if existing is not None:
        tmp_path.unlink(missing_ok=True)
        return existing, True
    _, created = blobstore.put_file(tmp_path, sha256)
    try:
        run = m.Run(sha256=sha256, content_sha256=content_sha256, filename=filename[:255], size_bytes=size_bytes,
                    uploaded_by=uploaded_by, status=m.QUEUED, queued_at=m.utcnow())
        apply_metadata(db, run, meta)
        db.add(run)
        db.commit()
    except Exception:
        db.rollback()
        # Another request may have stored the same file at the same moment: that one wins.
        again = find_run_by_content(db, sha256, content_sha256)
        if again is not None:
            return again, True
        if created:
            blobstore.discard(sha256)
        raise
    return run, False


def delete_run(db: DbSession, run_id: int) -> str | None:
    """Delete a run with its analyses, section results, exceedances and profile arrays (caller commits).

    Returns the SHA-256 of the raw file when no other row needs it: the caller removes it with
    :func:`trackscope.db.blobstore.discard` after the commit. None for an unknown run.
    """
    run = db.get(m.Run, run_id)
    if run is None:
        return None
    sha = run.sha256
    # The results go with their analyses (ON DELETE CASCADE); the run's pointer to its current analysis first,
    # so that no row refers to a deleted one at any moment.
    db.execute(update(m.Run).where(m.Run.id == run_id).values(current_analysis_id=None)
               .execution_options(synchronize_session=False))
    db.execute(delete(m.Analysis).where(m.Analysis.run_id == run_id).execution_options(synchronize_session=False))
    db.execute(delete(m.Run).where(m.Run.id == run_id).execution_options(synchronize_session=False))
    db.expunge(run)
    shared = db.scalar(select(m.ReferenceRecording.id).where(m.ReferenceRecording.sha256 == sha).limit(1))
    return None if shared is not None else sha
