"""Vehicle parameter sets: the built-in presets and stored vehicles (``/api/v1/vehicles``)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException
from sqlalchemy import select

from trackscope.api.deps import DbSession, EngineerKey, ViewerKey
from trackscope.api.schemas import ERRORS, VehicleIn, VehicleOut, VehicleStored, err
from trackscope.db import models as m
from trackscope.db import repo
from trackscope.estimation.params import PRESETS, load_vehicle

router = APIRouter(prefix="/vehicles", tags=["vehicles"], responses=ERRORS)


@router.get("", response_model=list[VehicleOut])
def list_vehicles(p: ViewerKey, db: DbSession):
    """The presets (from the code) and the stored vehicles."""
    out = [{"name": n, "preset": True, "params": repo.jsonable(v.to_dict())} for n, v in sorted(PRESETS.items())]
    out += [{"name": v.name, "preset": False, "params": v.params}
            for v in db.scalars(select(m.Vehicle).order_by(m.Vehicle.name))]
    return out


@router.post("", status_code=201, response_model=VehicleStored, responses={409: err("the name is a preset")})
def store_vehicle(payload: VehicleIn, p: EngineerKey, db: DbSession):
    """Store (or replace) a named vehicle. Runs whose metadata names it use these parameters; changing them
    makes the nightly job re-analyse those runs."""
    name = payload.name.strip()
    if not name:
        raise HTTPException(422, "the vehicle needs a name")
    if name in PRESETS:
        raise HTTPException(409, f"{name!r} is a built-in preset")
    try:
        checked = load_vehicle(payload.params)
    except ValueError as exc:
        raise HTTPException(422, f"invalid vehicle parameters: {exc}") from None
    row = db.scalar(select(m.Vehicle).where(m.Vehicle.name == name))
    if row is None:
        row = m.Vehicle(name=name, params={})
        db.add(row)
    row.params = repo.jsonable(payload.params)
    db.commit()
    return {"name": name, "preset": False, "params": row.params, "resolved": repo.jsonable(checked.to_dict())}
