"""Run metadata (log format v1, section 2): the one validator, and where a log's metadata sidecar is.

Pure (no database, no files except the sidecar/metadata readers): :func:`check_metadata` checks what the
metadata alone can tell; :func:`check_on_line` checks the line-dependent part (stations of the line,
direction against their chainages) given the line's station chainages, which the CLI takes from a line
file and the service from its database. Every problem is a :class:`MetadataError` (a
:class:`~trackscope.ingest.reader.LogError`) with one human-readable line.

Decisions:

* ``started_at`` must carry a UTC offset (``Z`` or ``+09:00``): a naive time is ambiguous by up to a
  day across time zones, so it is refused rather than silently read as UTC. Years outside
  1970..2200 are refused too (a device clock that was never set), never an OverflowError.
* Nesting deeper than :data:`MAX_DEPTH` or more than :data:`MAX_ITEMS` values are refused before the
  JSON parser could hit the recursion limit; the text is bounded to :data:`MAX_BYTES`.
* Keys the spec does not define are kept and passed on unchecked (loggers add their own).
* No text (value or key) may contain NUL: PostgreSQL cannot store it.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import re
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trackscope.estimation.params import PRESETS, load_vehicle
from trackscope.ingest.orientation import check_sensor_metadata
from trackscope.ingest.reader import LogError

#: Largest metadata text, bytes.
MAX_BYTES = 1024 * 1024
#: Deepest nesting of objects/arrays (the spec's deepest is sensor.axes: depth 3).
MAX_DEPTH = 16
#: Most values (objects, arrays, scalars) in one metadata object.
MAX_ITEMS = 20_000
#: Plausible recording years of ``started_at``.
YEARS = (1970, 2200)
DIRECTIONS = ("up", "down")
#: Text fields and their longest accepted length (the service's indexed columns).
TEXT_FIELDS = {"line": 50, "from_station": 50, "to_station": 50, "device": 100, "train": 100}
#: Extensions stripped from a log's name to find its sidecar (``run.csv.gz`` -> ``run.json``).
LOG_SUFFIXES = (".gz", ".csv", ".txt", ".log")

_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)


class MetadataError(LogError):
    """The metadata cannot be used (one-line message naming the field)."""


@dataclass(frozen=True)
class RunMetadata:
    """Checked metadata.

    Attributes
    ----------
    raw : dict
        The metadata as sent (unknown keys included).
    line, direction, from_station, to_station, device, train : str or None
    vehicle : str or dict or None
        A preset or stored vehicle name, or a parameter object (already checked).
    vehicle_name : str or None
        Name to show: the vehicle's name, the object's ``name`` or ``base``, or ``"custom"``.
    started_at : datetime.datetime or None
        Recording start, timezone-aware, UTC.
    """

    raw: dict[str, Any]
    line: str | None = None
    direction: str | None = None
    from_station: str | None = None
    to_station: str | None = None
    device: str | None = None
    train: str | None = None
    vehicle: str | dict[str, Any] | None = None
    vehicle_name: str | None = None
    started_at: dt.datetime | None = None


# ---------------------------------------------------------------------------------------------- JSON text
def _check_shape_of_text(text: str, what: str) -> None:
    """Depth/size bound on JSON text, computed without recursion (strings removed, brackets counted)."""
    if len(text.encode("utf-8", "surrogatepass")) > MAX_BYTES:
        raise MetadataError(f"{what} is larger than {MAX_BYTES // 1024} KiB")
    skeleton = np.frombuffer(_STRING.sub('""', text).encode("utf-8", "surrogatepass"), dtype=np.uint8)
    step = np.zeros(skeleton.size, dtype=np.int32)
    step[(skeleton == ord("[")) | (skeleton == ord("{"))] = 1
    step[(skeleton == ord("]")) | (skeleton == ord("}"))] = -1
    if step.size and int(np.cumsum(step).max(initial=0)) > MAX_DEPTH:
        raise MetadataError(f"{what} is nested deeper than {MAX_DEPTH} levels")


def parse_metadata_text(text: str | bytes, what: str = "metadata") -> dict[str, Any]:
    """Parse metadata JSON text into an object, with bounded size and nesting.

    Raises
    ------
    MetadataError
        Too large, too deep, not UTF-8, invalid JSON (with line and column) or not an object.
    """
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8-sig")
        except UnicodeDecodeError:
            raise MetadataError(f"{what} is not UTF-8 text") from None
    _check_shape_of_text(text, what)
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MetadataError(f"{what} is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    if not isinstance(meta, dict):
        raise MetadataError(f"{what} must be a JSON object")
    return meta


def read_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """Read a metadata JSON file (checked for size, nesting and JSON syntax, not yet for content)."""
    name = os.path.basename(os.fspath(path))
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_BYTES + 1)
    except OSError as exc:
        raise MetadataError(f"cannot open metadata {os.fspath(path)}: {exc.strerror or exc}") from None
    return parse_metadata_text(data, f"metadata {name}")


def sidecar_path(log_path: str | os.PathLike) -> Path:
    """The JSON sidecar a log may have: its name without the log extensions, plus ``.json``.

    ``run.csv.gz``, ``run.csv``, ``run.txt`` and ``run.log.gz`` all have the sidecar ``run.json``.
    """
    p = Path(log_path)
    base = p.name
    stripped = True
    while stripped:
        stripped = False
        for ext in LOG_SUFFIXES:
            if base.lower().endswith(ext) and len(base) > len(ext):
                base, stripped = base[: -len(ext)], True
    return p.with_name(base + ".json")


def read_sidecar(log_path: str | os.PathLike) -> dict[str, Any] | None:
    """The metadata of a log's sidecar (:func:`sidecar_path`), or None when there is none."""
    side = sidecar_path(log_path)
    return read_metadata(side) if side.is_file() else None


# ---------------------------------------------------------------------------------------------- content
def _check_shape(obj: Any) -> None:
    """Depth/size bound on an already parsed object (iterative: no recursion on hostile input)."""
    stack = [(obj, 1)]
    n = 0
    while stack:
        value, depth = stack.pop()
        n += 1
        if n > MAX_ITEMS:
            raise MetadataError(f"metadata has more than {MAX_ITEMS} values")
        if isinstance(value, str) and "\x00" in value:
            # PostgreSQL cannot store text with NUL; no metadata field needs it.
            raise MetadataError(f"metadata text must not contain NUL characters (\\u0000): {value!r:.40}")
        if isinstance(value, (dict, list)):
            if depth > MAX_DEPTH:
                raise MetadataError(f"metadata is nested deeper than {MAX_DEPTH} levels")
            children = value.values() if isinstance(value, dict) else value
            if isinstance(value, dict):
                stack.extend((k, depth + 1) for k in value if isinstance(k, str) and "\x00" in k)
            stack.extend((c, depth + 1) for c in children)


def _text(meta: Mapping[str, Any], key: str) -> str | None:
    value = meta.get(key)
    if value is None:
        return None
    if not isinstance(value, str):
        raise MetadataError(f"metadata {key}: expected text, got {type(value).__name__} {value!r:.40}")
    value = value.strip()
    if not value:
        raise MetadataError(f"metadata {key} is empty")
    if len(value) > TEXT_FIELDS[key]:
        raise MetadataError(f"metadata {key} is longer than {TEXT_FIELDS[key]} characters")
    return value


def parse_started_at(value: Any) -> dt.datetime | None:
    """``started_at`` -> timezone-aware UTC datetime (None when absent).

    Raises
    ------
    MetadataError
        Not text, not ISO-8601, without a UTC offset, or outside the years :data:`YEARS`.
    """
    if value is None:
        return None
    if not isinstance(value, str):
        raise MetadataError(f"metadata started_at: expected ISO-8601 text, got {type(value).__name__} {value!r:.40}")
    text = value.strip()
    try:
        t = dt.datetime.fromisoformat(text.replace("z", "Z").replace("Z", "+00:00"))
    except ValueError:
        raise MetadataError(f"metadata started_at {value!r:.60} is not an ISO-8601 time "
                            "(e.g. 2026-12-01T08:15:00+09:00)") from None
    if t.tzinfo is None or t.utcoffset() is None:
        raise MetadataError(f"metadata started_at {value!r:.60} has no UTC offset (add Z or e.g. +09:00)")
    if not YEARS[0] <= t.year <= YEARS[1]:
        raise MetadataError(f"metadata started_at {value!r:.60} is outside the years {YEARS[0]}..{YEARS[1]}")
    return t.astimezone(dt.timezone.utc)


def _vehicle(spec: Any, vehicles: Collection[str], allow_files: bool) -> tuple[Any, str | None]:
    if spec is None:
        return None, None
    if isinstance(spec, str):
        name = spec.strip()
        if name in PRESETS or name in vehicles:
            return name, name
        if allow_files:
            try:
                load_vehicle(name)
            except ValueError as exc:
                raise MetadataError(f"metadata vehicle: {exc}") from None
            return name, Path(name).stem
        known = sorted(set(PRESETS) | set(vehicles))
        raise MetadataError(f"metadata vehicle {name!r:.60} is unknown (known: {', '.join(known)})")
    if isinstance(spec, dict):
        try:
            load_vehicle(spec)
        except ValueError as exc:
            raise MetadataError(f"metadata vehicle: {exc}") from None
        label = spec.get("name") or spec.get("base") or "custom"
        return spec, str(label)[:100]
    raise MetadataError(f"metadata vehicle must be a name or a parameter object, got {type(spec).__name__}")


def check_metadata(metadata: Any, *, vehicles: Collection[str] = (), allow_vehicle_files: bool = False
                   ) -> RunMetadata:
    """Check run metadata (log format v1, section 2) as far as it can be checked without the line.

    Parameters
    ----------
    metadata : dict or None
        The metadata object (None = no metadata).
    vehicles : collection of str
        Vehicle names known besides the presets (the service's stored vehicles).
    allow_vehicle_files : bool
        Accept a vehicle that names a parameter JSON file (the command line; never the service, which
        reads no files named by clients).

    Returns
    -------
    RunMetadata

    Raises
    ------
    MetadataError
        The first problem found.
    """
    if metadata is None:
        return RunMetadata(raw={})
    if not isinstance(metadata, dict):
        raise MetadataError(f"metadata must be a JSON object, got {type(metadata).__name__}")
    _check_shape(metadata)
    fields = {key: _text(metadata, key) for key in TEXT_FIELDS}
    direction = metadata.get("direction")
    if direction is not None and direction not in DIRECTIONS:
        raise MetadataError(f"metadata direction {direction!r:.40} must be \"up\" (increasing chainage) or \"down\"")
    if (fields["from_station"] or fields["to_station"]) and not fields["line"]:
        raise MetadataError("metadata from_station / to_station need the line they belong to (metadata line)")
    if fields["from_station"] and fields["from_station"] == fields["to_station"]:
        raise MetadataError(f"metadata from_station and to_station are the same station {fields['from_station']!r}")
    try:
        check_sensor_metadata(metadata.get("sensor"))
    except LogError as exc:
        raise MetadataError(f"metadata {exc}" if not str(exc).startswith("metadata") else str(exc)) from None
    vehicle, vehicle_name = _vehicle(metadata.get("vehicle"), vehicles, allow_vehicle_files)
    return RunMetadata(raw=metadata, direction=direction, vehicle=vehicle, vehicle_name=vehicle_name,
                       started_at=parse_started_at(metadata.get("started_at")), **fields)


def check_on_line(meta: RunMetadata, line_code: str, station_chainage_m: Mapping[str, float]) -> None:
    """Check the line-dependent part of checked metadata against the line it names.

    Parameters
    ----------
    meta : RunMetadata
    line_code : str
        Code of the line ``meta.line`` was resolved to.
    station_chainage_m : mapping of str to float
        The line's station codes and their chainages, m.

    Raises
    ------
    MetadataError
        A station that is not on the line, or a direction that contradicts the stations' chainages
        (``up`` = increasing chainage).
    """
    for key in ("from_station", "to_station"):
        code = getattr(meta, key)
        if code is not None and code not in station_chainage_m:
            raise MetadataError(f"metadata {key} {code!r} is not a station of line {line_code!r} "
                                f"(stations: {', '.join(station_chainage_m)})")
    if meta.direction and meta.from_station and meta.to_station:
        up = station_chainage_m[meta.to_station] > station_chainage_m[meta.from_station]
        if (meta.direction == "up") != up:
            raise MetadataError(f"metadata direction {meta.direction!r} contradicts {meta.from_station} -> "
                                f"{meta.to_station} on line {line_code!r} (\"up\" = increasing chainage)")
