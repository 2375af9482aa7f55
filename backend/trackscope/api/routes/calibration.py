"""Vehicle calibration (issue 14): a vehicle's calibration, engineer decisions, on/off settings.

``GET /api/v1/vehicles/{vehicle_id}/calibration``, ``POST .../calibration/{pin|accept|reject}``,
``PUT .../calibration/setting``, ``PUT /api/v1/lines/{code}/calibration/setting`` and
``GET /api/v1/runs/{run_id}/calibration`` (what the run's analysis found, for the run page).
``vehicle_id`` is the vehicle key of :func:`trackscope.db.calibration.vehicle_key`
(``train:<train>`` or ``device:<device>+vehicle:<vehicle>``).
"""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from fastapi import APIRouter, HTTPException
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import select

from trackscope.api import views
from trackscope.api.deps import DbSession, EngineerKey, ViewerKey
from trackscope.api.schemas import ERRORS, err
from trackscope.db import calibration as cdb
from trackscope.db import models as m

router = APIRouter(tags=["calibration"], responses=ERRORS)

_KEY_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_.:+")


class _Closed(BaseModel):
    model_config = ConfigDict(extra="forbid")


class CalibrationVersion(_Closed):
    """One version of a vehicle's pooled calibration."""

    version: int
    status: Literal["auto", "accepted", "pinned", "rejected"]
    source: str
    preset: str
    n_runs: int
    created_at: dt.datetime
    decided_by: str | None = None
    decided_at: dt.datetime | None = None
    note: str | None = None


class CalibrationDetail(CalibrationVersion):
    """The current version with its content: per channel fitted vs preset parameters with 95 %
    intervals, car-body modes (Hz, damping ratio) with intervals, the test, runs pooled and excluded."""

    calibration: dict[str, Any] = Field(description="Calibration.to_dict(): used, used_channels, channels, vehicle")
    run_ids: list[int]
    excluded_runs: list[int]


class RunCalibrationItem(_Closed):
    run_id: int
    used: bool
    contradicts: bool
    consistency: dict[str, Any]
    version_used: int | None
    created_at: dt.datetime


class VehicleCalibrationOut(_Closed):
    """``GET /vehicles/{vehicle_id}/calibration``."""

    vehicle_id: str
    enabled: bool = Field(description="calibration on for this vehicle (a line may still switch it off)")
    current: CalibrationDetail | None
    versions: list[CalibrationVersion]
    runs: list[RunCalibrationItem]


class DecisionIn(_Closed):
    version: int | None = Field(None, ge=1, description="default: the current version")
    note: str | None = Field(None, max_length=2000)


class ReferenceCalibrationIn(BaseModel):
    """A ``trackscope calibrate --reference ... --out CAL.json`` record (other keys of the file are kept)."""

    model_config = ConfigDict(extra="allow")
    kind: Literal["trackscope-calibration"]
    source: Literal["reference"]
    preset: str = Field(max_length=100)
    calibration: dict[str, Any]
    priors: dict[str, dict[str, Any]]


class SettingIn(_Closed):
    enabled: bool


class SettingOut(_Closed):
    scope: Literal["line", "vehicle"]
    key: str
    enabled: bool
    updated_by: str | None
    updated_at: dt.datetime


class RunCalibrationOut(_Closed):
    """``GET /runs/{run_id}/calibration``: what the run's current analysis did about the vehicle."""

    run_id: int
    vehicle_id: str | None
    analysis: dict[str, Any] | None = Field(description="the analysis summary's calibration record")
    warnings: list[str] = Field(description="the analysis warnings about the calibration")
    contradicts_vehicle: bool
    consistency: dict[str, Any]
    vehicle_version: int | None = Field(description="current version of the vehicle's calibration")
    vehicle_status: str | None


def _key(vehicle_id: str) -> str:
    if not vehicle_id or len(vehicle_id) > cdb.MAX_KEY or set(vehicle_id) - _KEY_CHARS:
        raise HTTPException(422, "vehicle_id must be a vehicle key such as 'train:T1' or "
                                 "'device:phone-1+vehicle:narrow-gauge-local' (letters, digits, -_.:+)")
    return vehicle_id


def _version(row: cdb.VehicleCalibration) -> dict[str, Any]:
    return {"version": row.version, "status": row.status, "source": row.source, "preset": row.preset,
            "n_runs": row.n_runs, "created_at": row.created_at, "decided_by": row.decided_by,
            "decided_at": row.decided_at, "note": row.note}


def _detail(row: cdb.VehicleCalibration) -> dict[str, Any]:
    rec = dict(row.record or {})
    return {**_version(row), "run_ids": list(rec.pop("run_ids", []) or []),
            "excluded_runs": list(rec.pop("excluded_runs", []) or []),
            "calibration": {k: v for k, v in rec.items() if k != "estimates"}}


@router.get("/vehicles/{vehicle_id}/calibration", response_model=VehicleCalibrationOut,
            responses={404: err("no calibration nor analysed run of this vehicle")})
def get_vehicle_calibration(vehicle_id: str, p: ViewerKey, db: DbSession):
    """A vehicle's calibration: the current version (fitted vs preset parameters, modes, intervals),
    its history, and every analysed run with whether it contradicts the vehicle."""
    key = _key(vehicle_id)
    versions = list(db.scalars(select(cdb.VehicleCalibration).where(cdb.VehicleCalibration.vehicle_key == key)
                               .order_by(cdb.VehicleCalibration.version.desc())))
    runs = list(db.scalars(select(cdb.RunCalibration).where(cdb.RunCalibration.vehicle_key == key)
                           .order_by(cdb.RunCalibration.run_id)))
    setting = db.scalar(select(cdb.CalibrationSetting).where(cdb.CalibrationSetting.scope == "vehicle",
                                                             cdb.CalibrationSetting.key == key))
    if not versions and not runs and setting is None:
        raise HTTPException(404, f"no calibration of vehicle {key!r}")
    return {"vehicle_id": key, "enabled": setting.enabled if setting is not None else True,
            "current": _detail(versions[0]) if versions else None,
            "versions": [_version(v) for v in versions],
            "runs": [{"run_id": r.run_id, "used": r.used, "contradicts": r.contradicts, "consistency": r.consistency,
                      "version_used": r.version_used, "created_at": r.created_at} for r in runs]}


@router.post("/vehicles/{vehicle_id}/calibration/reference", status_code=201, response_model=CalibrationVersion)
def store_reference(vehicle_id: str, body: ReferenceCalibrationIn, p: EngineerKey, db: DbSession):
    """Store a reference-based calibration of the vehicle (``trackscope calibrate --reference``) as a new
    accepted version: it is the prior of the vehicle's later analyses and of its pooled calibrations."""
    key = _key(vehicle_id)
    try:
        row = cdb.store_reference(db, key, body.model_dump(), p.name)
    except ValueError as exc:
        db.rollback()
        raise HTTPException(422, f"invalid calibration record: {exc}") from None
    db.commit()
    return _version(row)


@router.post("/vehicles/{vehicle_id}/calibration/recalibrate", response_model=CalibrationVersion,
             responses={404: err("no analysed run of this vehicle"), 409: err("nothing new to pool, or pinned")})
def recalibrate_now(vehicle_id: str, p: EngineerKey, db: DbSession):
    """Pool the vehicle's runs into a new version now (the nightly job does this by itself when new
    runs of the vehicle arrived)."""
    key = _key(vehicle_id)
    if db.scalar(select(cdb.RunCalibration.id).where(cdb.RunCalibration.vehicle_key == key)) is None:
        raise HTTPException(404, f"no analysed run of vehicle {key!r}")
    row = cdb.recalibrate(db, key)
    if row is None:
        raise HTTPException(409, "nothing to do: no new consistent runs since the current version, or it is pinned")
    db.commit()
    return _version(row)


@router.post("/vehicles/{vehicle_id}/calibration/{action}", response_model=CalibrationVersion,
             responses={404: err("no such calibration or version")})
def decide(vehicle_id: str, action: Literal["pin", "accept", "reject"], p: EngineerKey, db: DbSession,
           body: DecisionIn | None = None):
    """Pin (analyses use this vehicle as it is, nothing fitted), accept (reviewed) or reject (analyses
    ignore it) the current or a given version. Pin and reject change the analysis inputs of the
    vehicle's runs: the nightly job re-analyses them."""
    key = _key(vehicle_id)
    body = body or DecisionIn()
    try:
        row = cdb.decide(db, key, action, p.name, version=body.version, note=body.note)
    except LookupError as exc:
        raise HTTPException(404, str(exc)) from None
    db.commit()
    return _version(row)


def _setting(row: cdb.CalibrationSetting) -> dict[str, Any]:
    return {"scope": row.scope, "key": row.key, "enabled": row.enabled, "updated_by": row.updated_by,
            "updated_at": row.updated_at}


@router.put("/vehicles/{vehicle_id}/calibration/setting", response_model=SettingOut)
def vehicle_setting(vehicle_id: str, body: SettingIn, p: EngineerKey, db: DbSession):
    """Turn calibration on or off for a vehicle."""
    row = cdb.set_enabled(db, "vehicle", _key(vehicle_id), body.enabled, p.name)
    db.commit()
    return _setting(row)


@router.put("/lines/{code}/calibration/setting", response_model=SettingOut, responses={404: err("unknown line")})
def line_setting(code: str, body: SettingIn, p: EngineerKey, db: DbSession):
    """Turn calibration on or off for every run on a line."""
    line = views.get_line(db, code)
    row = cdb.set_enabled(db, "line", line.code, body.enabled, p.name)
    db.commit()
    return _setting(row)


@router.get("/runs/{run_id}/calibration", response_model=RunCalibrationOut, responses={404: err("run not found")})
def run_calibration(run_id: int, p: ViewerKey, db: DbSession):
    """What the run's current analysis did about its vehicle: fitted vs preset parameters, modes with
    intervals, the test and whether it was used, and whether the run contradicts its vehicle."""
    run = views.get_run(db, run_id)
    an = db.get(m.Analysis, run.current_analysis_id) if run.current_analysis_id else None
    summary = (an.summary or {}).get("calibration") if an is not None else None
    warnings = [w for w in (an.warnings or []) if isinstance(w, str) and w.startswith("calibration")] if an else []
    key = cdb.vehicle_key(run)
    rc = db.scalar(select(cdb.RunCalibration).where(cdb.RunCalibration.run_id == run_id))
    cur = cdb.current_version(db, key) if key else None
    return {"run_id": run_id, "vehicle_id": key, "analysis": summary, "warnings": warnings,
            "contradicts_vehicle": bool(rc.contradicts) if rc is not None else False,
            "consistency": rc.consistency if rc is not None else {},
            "vehicle_version": cur.version if cur is not None else None,
            "vehicle_status": cur.status if cur is not None else None}
