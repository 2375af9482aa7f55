"""Per-vehicle calibration memory (issue 14): tables, the analysis options they give, pooling, decisions.

A vehicle is identified by its run metadata (:func:`vehicle_key`): ``train`` when given, else
``device`` + ``vehicle``.  Every analysed run leaves its own calibration (:class:`RunCalibration`,
the Gaussian form of its fit: :class:`trackscope.estimation.calibration.RunEstimate` per channel) and
whether it contradicts the vehicle's calibration (a phone moved to another car, a different load).
The nightly job pools a vehicle's consistent runs into a new **version** (:class:`VehicleCalibration`)
whenever runs arrived that the current version does not contain (:func:`recalibrate_all`); the
analysis of a run then uses the current version as its prior -- pooled over the vehicle's *other*
runs, so a run never counts twice -- and the prior is part of the analysis options, hence of the
input hash: a new version re-analyses the vehicle's runs.

Engineer decisions on a version: ``accepted`` (reviewed; used as before), ``pinned`` (analyses use
its vehicle as it is, nothing is fitted, no new versions while pinned), ``rejected`` (analyses do
not use it; runs are calibrated against the preset alone).  A per-line or per-vehicle setting turns
calibration off (:class:`CalibrationSetting`).
"""

from __future__ import annotations

import datetime as dt
from typing import Any

import numpy as np
from sqlalchemy import JSON, Boolean, ForeignKey, Integer, String, Text, UniqueConstraint, select
from sqlalchemy.orm import Mapped, mapped_column

from trackscope.db import models as m
from trackscope.db import repo
from trackscope.db.session import session_scope
from trackscope.estimation import calibration as cal
from trackscope.estimation.params import load_vehicle
from trackscope.vehicle_calibration import stored_from_file_record

__all__ = ["VehicleCalibration", "RunCalibration", "CalibrationSetting", "STATUSES", "vehicle_key",
           "calibration_options", "record_run", "recalibrate", "recalibrate_all", "decide", "set_enabled",
           "is_enabled"]

AUTO, ACCEPTED, PINNED, REJECTED = "auto", "accepted", "pinned", "rejected"
STATUSES = (AUTO, ACCEPTED, PINNED, REJECTED)
MAX_KEY = 250


class VehicleCalibration(m.Base):
    """One version of a vehicle's pooled calibration."""

    __tablename__ = "vehicle_calibrations"
    __table_args__ = (UniqueConstraint("vehicle_key", "version", name="uq_vehicle_calibration_version"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    vehicle_key: Mapped[str] = mapped_column(String(MAX_KEY), index=True)
    version: Mapped[int] = mapped_column(Integer)
    #: auto | accepted | pinned | rejected
    status: Mapped[str] = mapped_column(String(20), default=AUTO)
    source: Mapped[str] = mapped_column(String(20), default="pooled")
    preset: Mapped[str] = mapped_column(String(100))
    n_runs: Mapped[int] = mapped_column(Integer, default=0)
    #: Calibration.to_dict() of the pooled calibration, plus ``run_ids`` and ``estimates`` (per channel:
    #: the RunEstimate dicts it pooled) so that the pool without any one run can be formed exactly.
    record: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[dt.datetime] = mapped_column(m.TS, default=m.utcnow)
    decided_by: Mapped[str | None] = mapped_column(String(100), nullable=True)
    decided_at: Mapped[dt.datetime | None] = mapped_column(m.TS, nullable=True)
    note: Mapped[str | None] = mapped_column(Text, nullable=True)


class RunCalibration(m.Base):
    """The calibration one run's analysis found."""

    __tablename__ = "run_calibrations"
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), unique=True)
    analysis_id: Mapped[int | None] = mapped_column(ForeignKey("analyses.id", ondelete="SET NULL"), nullable=True)
    vehicle_key: Mapped[str] = mapped_column(String(MAX_KEY), index=True)
    preset: Mapped[str] = mapped_column(String(100))
    #: channel -> RunEstimate.to_dict()
    estimates: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    used: Mapped[bool] = mapped_column(Boolean, default=False)
    contradicts: Mapped[bool] = mapped_column(Boolean, default=False)
    #: channel -> Consistency.to_dict() against the vehicle's calibration without this run
    consistency: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    version_used: Mapped[int | None] = mapped_column(Integer, nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(m.TS, default=m.utcnow)


class CalibrationSetting(m.Base):
    """Calibration on/off per line (``scope="line"``, key = line code) or vehicle (key = vehicle key)."""

    __tablename__ = "calibration_settings"
    __table_args__ = (UniqueConstraint("scope", "key", name="uq_calibration_setting"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    scope: Mapped[str] = mapped_column(String(20))
    key: Mapped[str] = mapped_column(String(MAX_KEY))
    enabled: Mapped[bool] = mapped_column(Boolean, default=True)
    updated_at: Mapped[dt.datetime] = mapped_column(m.TS, default=m.utcnow)
    updated_by: Mapped[str | None] = mapped_column(String(100), nullable=True)


# ---------------------------------------------------------------------------------------------- identity
def _clean(text: Any) -> str:
    return "".join(c if (c.isalnum() or c in "-_.") else "_" for c in str(text).strip())[:100]


def vehicle_key(run: m.Run) -> str | None:
    """The vehicle a run belongs to: ``train:<train>``, else ``device:<device>+vehicle:<vehicle>``.

    URL-safe (letters, digits, ``-_.``, the separators ``:`` and ``+``); None when the metadata names
    neither a train nor a device.
    """
    meta = run.metadata_json or {}
    train = meta.get("train") or run.train
    if train:
        return f"train:{_clean(train)}"
    device = meta.get("device") or run.device_id
    if device is None:
        return None
    vehicle = meta.get("vehicle") if isinstance(meta.get("vehicle"), str) else (run.vehicle or "custom")
    return f"device:{_clean(device)}+vehicle:{_clean(vehicle or 'default')}"


def current_version(db, key: str) -> VehicleCalibration | None:
    return db.scalar(select(VehicleCalibration).where(VehicleCalibration.vehicle_key == key)
                     .order_by(VehicleCalibration.version.desc()))


def is_enabled(db, run: m.Run, key: str | None = None) -> bool:
    """Calibration is on unless the run's line or its vehicle has it switched off."""
    key = key if key is not None else vehicle_key(run)
    for scope, k in (("line", run.line_code), ("vehicle", key)):
        if not k:
            continue
        row = db.scalar(select(CalibrationSetting).where(CalibrationSetting.scope == scope, CalibrationSetting.key == k))
        if row is not None and not row.enabled:
            return False
    return True


def _reference_prior(db, key: str) -> dict[str, cal.Prior]:
    """The priors of the vehicle's newest reference-based calibration (``trackscope calibrate --reference``)."""
    row = db.scalar(select(VehicleCalibration).where(VehicleCalibration.vehicle_key == key,
                                                     VehicleCalibration.source == "reference")
                    .order_by(VehicleCalibration.version.desc()))
    if row is None:
        return {}
    return {ch: cal.Prior.from_dict(p) for ch, p in (row.record.get("priors") or {}).items()}


def _pool_record(record: dict[str, Any], exclude_run: int | None,
                 prior: dict[str, cal.Prior] | None = None) -> dict[str, cal.PooledEstimate]:
    """The version's runs pooled without ``exclude_run`` (with the reference prior when there is one);
    a reference-based version without runs gives its own priors."""
    out = {}
    prior = prior or {}
    for ch, items in (record.get("estimates") or {}).items():
        ests = [cal.RunEstimate.from_dict(d) for d in items if str(d.get("run_id")) != str(exclude_run)]
        if ests:
            p = prior.get(ch)
            out[ch] = cal.pool(ests, prior=p if p is not None and tuple(p.keys) == tuple(ests[0].keys) else None)
    for ch, p in prior.items():
        if ch not in out:
            pr = cal.Prior.from_dict(p) if isinstance(p, dict) else p
            out[ch] = cal.PooledEstimate(ch, tuple(pr.keys), np.asarray(pr.mean, float), np.asarray(pr.cov, float), 0)
    return out


def calibration_options(db, run: m.Run) -> dict[str, Any]:
    """The ``calibrate`` and ``calibration`` analysis options of a run (they enter its input hash).

    ``calibration`` is None (the preset is the prior), the pinned vehicle, or the current version
    pooled without this run as the prior.
    """
    key = vehicle_key(run)
    if not is_enabled(db, run, key):
        return {"calibrate": False, "calibration": None}
    if key is None:
        return {"calibrate": True, "calibration": None}
    cur = current_version(db, key)
    if cur is None or cur.status == REJECTED:
        return {"calibrate": True, "calibration": None}
    if cur.status == PINNED:
        return {"calibrate": True, "calibration": {"mode": "pinned", "vehicle": cur.record.get("vehicle"),
                                                    "version": cur.version, "vehicle_key": key}}
    pooled = _pool_record(cur.record, exclude_run=run.id, prior=_reference_prior(db, key))
    if not pooled:
        return {"calibrate": True, "calibration": None}
    return {"calibrate": True, "calibration": {
        "mode": "prior", "version": cur.version, "vehicle_key": key,
        "priors": {ch: repo.jsonable(pe.as_prior().to_dict()) for ch, pe in pooled.items()}}}


# ---------------------------------------------------------------------------------------------- after an analysis
def record_run(run_id: int, analysis_id: int, summary: dict[str, Any], options: Any, url: str | None = None) -> None:
    """Store the calibration a run's analysis found and whether it contradicts its vehicle."""
    c = (summary or {}).get("calibration") or {}
    with session_scope(url) as db:
        run = db.get(m.Run, run_id)
        if run is None:
            return
        key = vehicle_key(run)
        row = db.scalar(select(RunCalibration).where(RunCalibration.run_id == run_id))
        if key is None or not c.get("channels"):
            if row is not None:
                db.delete(row)
            return
        stored = getattr(options, "calibration", None) or {}
        priors = {ch: cal.Prior.from_dict(p) for ch, p in (stored.get("priors") or {}).items()} \
            if stored.get("mode") == "prior" else {}
        estimates, consistency = {}, {}
        cur = current_version(db, key)
        others = _pool_record(cur.record, exclude_run=run_id) if cur is not None and cur.status != REJECTED else {}
        for ch, d in c["channels"].items():
            keys = tuple(d["keys"])
            cov = np.asarray(d["covariance_log"], float)
            if cov.shape != (len(keys), len(keys)) or not np.all(np.isfinite(cov)):
                continue
            prior = priors.get(ch) or cal.preset_prior(keys)
            est = cal.RunEstimate(ch, keys, np.asarray(d["log_multipliers"], float), cov, prior, str(run_id),
                                  float(d.get("duration_s") or 0.0), int(d.get("n_frequencies") or 0))
            estimates[ch] = repo.jsonable(est.to_dict())
            if ch in others and tuple(others[ch].keys) == keys:
                consistency[ch] = repo.jsonable(cal.consistency(est, others[ch]).to_dict())
        if row is None:
            row = RunCalibration(run_id=run_id, vehicle_key=key, preset=c.get("preset") or "")
            db.add(row)
        row.analysis_id = analysis_id
        row.vehicle_key = key
        row.preset = c.get("preset") or ""
        row.estimates = estimates
        row.used = bool(c.get("used"))
        row.consistency = consistency
        row.contradicts = any(v.get("contradicts") for v in consistency.values())
        row.version_used = stored.get("version")
        row.created_at = m.utcnow()


# ---------------------------------------------------------------------------------------------- nightly
def recalibrate(db, key: str) -> VehicleCalibration | None:
    """Pool a vehicle's consistent runs into a new version when runs arrived that the current version
    lacks (nothing while the current version is pinned).  Returns the new version or None."""
    cur = current_version(db, key)
    if cur is not None and cur.status == PINNED:
        return None
    rows = list(db.scalars(select(RunCalibration).where(RunCalibration.vehicle_key == key)
                           .order_by(RunCalibration.run_id)))
    usable = [r for r in rows if r.estimates and not r.contradicts]
    if not usable:
        return None
    ids = sorted(r.run_id for r in usable)
    known = set((cur.record or {}).get("run_ids") or []) if cur is not None else set()
    if cur is not None and not (set(ids) - known):
        return None
    presets = {r.preset for r in usable}
    preset_name = sorted(presets)[0]
    try:
        preset = load_vehicle(preset_name)
    except ValueError:
        return None
    estimates = {ch: [r.estimates[ch] for r in usable if ch in r.estimates and r.preset == preset_name]
                 for ch in cal.CHANNELS}
    ref = _reference_prior(db, key)
    pooled = {}
    for ch, items in estimates.items():
        if not items:
            continue
        ests = [cal.RunEstimate.from_dict(d) for d in items]
        p = ref.get(ch)
        pooled[ch] = cal.pool(ests, prior=p if p is not None and tuple(p.keys) == tuple(ests[0].keys) else None)
    if not pooled:
        return None
    c = cal.pooled_calibration(preset, pooled, name=f"{preset_name}-{key}")
    record = repo.jsonable(c.to_dict())
    record["run_ids"] = ids
    record["estimates"] = estimates
    record["excluded_runs"] = sorted(r.run_id for r in rows if r.contradicts)
    new = VehicleCalibration(vehicle_key=key, version=(cur.version + 1) if cur is not None else 1, status=AUTO,
                             source="pooled", preset=preset_name, n_runs=len(ids), record=record)
    db.add(new)
    db.flush()
    return new


def recalibrate_all(url: str | None = None) -> list[tuple[str, int]]:
    """Re-calibrate every vehicle with new runs (the nightly job; before it selects stale runs)."""
    out = []
    with session_scope(url) as db:
        keys = sorted(set(db.scalars(select(RunCalibration.vehicle_key))))
        for key in keys:
            v = recalibrate(db, key)
            if v is not None:
                out.append((key, v.version))
    return out


def store_reference(db, key: str, record: dict[str, Any], user: str) -> VehicleCalibration:
    """Store a reference-based calibration (a ``trackscope calibrate --reference`` record) as a new,
    accepted version: its posterior is the prior of the vehicle's later output-only fits and pools.

    Raises
    ------
    ValueError
        Not a reference-based calibration record, or its priors are malformed.
    """
    if record.get("source") != "reference":
        raise ValueError("only a reference-based calibration (trackscope calibrate --reference) can be stored here")
    stored = stored_from_file_record(record)
    cur = current_version(db, key)
    calib = dict(record.get("calibration") or {})
    row = VehicleCalibration(vehicle_key=key, version=(cur.version + 1) if cur is not None else 1, status=ACCEPTED,
                             source="reference", preset=str(record.get("preset") or calib.get("preset") or ""),
                             n_runs=int(calib.get("n_runs") or 0),
                             record=repo.jsonable({**calib, "priors": stored["priors"], "run_ids": [],
                                                   "estimates": {}, "excluded_runs": []}),
                             decided_by=user, decided_at=m.utcnow(), note="reference-based calibration")
    db.add(row)
    db.flush()
    return row


# ---------------------------------------------------------------------------------------------- decisions
def decide(db, key: str, action: str, user: str, version: int | None = None, note: str | None = None
           ) -> VehicleCalibration:
    """An engineer pins, accepts or rejects a version (default the current one).

    Raises
    ------
    LookupError
        No such vehicle calibration or version.
    ValueError
        Unknown action.
    """
    status = {"pin": PINNED, "accept": ACCEPTED, "reject": REJECTED}.get(action)
    if status is None:
        raise ValueError(f"unknown action {action!r}: pin, accept or reject")
    q = select(VehicleCalibration).where(VehicleCalibration.vehicle_key == key)
    row = db.scalar(q.where(VehicleCalibration.version == version)) if version is not None \
        else db.scalar(q.order_by(VehicleCalibration.version.desc()))
    if row is None:
        raise LookupError(f"no calibration{'' if version is None else f' version {version}'} of vehicle {key!r}")
    cur = current_version(db, key)
    if row.id != cur.id:
        # deciding on an older version makes it current again, as a new version with the same content
        row = VehicleCalibration(vehicle_key=key, version=cur.version + 1, source=row.source, preset=row.preset,
                                 n_runs=row.n_runs, record=dict(row.record))
        db.add(row)
    row.status = status
    row.decided_by = user
    row.decided_at = m.utcnow()
    row.note = note
    db.flush()
    return row


def set_enabled(db, scope: str, key: str, enabled: bool, user: str) -> CalibrationSetting:
    """Turn calibration on or off for a line or a vehicle."""
    if scope not in ("line", "vehicle"):
        raise ValueError("scope must be 'line' or 'vehicle'")
    row = db.scalar(select(CalibrationSetting).where(CalibrationSetting.scope == scope, CalibrationSetting.key == key))
    if row is None:
        row = CalibrationSetting(scope=scope, key=key)
        db.add(row)
    row.enabled = bool(enabled)
    row.updated_at = m.utcnow()
    row.updated_by = user
    db.flush()
    return row
