"""A run's results: profile ranges, spec CSV, exceedances, PSD, sections (``/api/v1/runs/{run_id}/...``).

Every route answers 404 for an unknown run and 409 while the run has no results.
"""

from __future__ import annotations

import csv
import io

from fastapi import APIRouter, Query, Response
from fastapi.responses import JSONResponse

from trackscope.api import profiles, views
from trackscope.api.deps import DbSession, Metres, RunId, ViewerKey
from trackscope.api.schemas import ERRORS, ChannelChoice, ExceedanceOut, Profile, ProfileKind, PsdChannel, \
    SectionResultOut, err
from trackscope.results import profile_to_csv

router = APIRouter(prefix="/runs/{run_id}", tags=["results"],
                   responses={404: err("unknown run"), 409: err("the run has no results (yet)"), **ERRORS})

#: Columns of ``exceedances.csv`` (the fields of :class:`~trackscope.api.schemas.ExceedanceOut`).
EXCEEDANCE_FIELDS = tuple(ExceedanceOut.model_fields)
CSV = {200: {"content": {"text/csv": {}}, "description": "CSV file"}}


@router.get("/profile", response_model=Profile)
def run_profile(run_id: RunId, p: ViewerKey, db: DbSession, from_m: Metres = None, to_m: Metres = None,
                channel: ChannelChoice = "both", kind: ProfileKind = "profile",
                max_points: int = Query(2000, ge=2, le=200000)):
    """A range of the run's profile from the stored float32 arrays, bucket-downsampled with a min/max envelope."""
    _, an = views.current_analysis(db, run_id)
    # JSONResponse directly: the payload is plain lists already (skips FastAPI's per-element encoder).
    return JSONResponse(profiles.analysis_profile(db, an, from_m, to_m, channel, kind, max_points))


@router.get("/profile.csv", response_class=Response, responses=CSV)
def run_profile_csv(run_id: RunId, p: ViewerKey, db: DbSession, from_m: Metres = None, to_m: Metres = None):
    """The profile in the spec's section-3 CSV format: the whole run, or ``from_m``..``to_m`` (e.g. a section)."""
    profiles.check_range(from_m, to_m)
    run, an = views.current_analysis(db, run_id)
    text = profile_to_csv(profiles.profile_frame(db, an, from_m, to_m))
    base = run.filename.split(".")[0] or f"run{run_id}"
    return Response(text, media_type="text/csv", headers=views.attachment(f"{base}_profile.csv"))


def _exceedances(db, run_id: int) -> list[dict]:
    _, an = views.current_analysis(db, run_id)
    return [views.exceedance_dict(e) for e in sorted(an.exceedances, key=lambda e: e.start_m)]


@router.get("/exceedances", response_model=list[ExceedanceOut])
def run_exceedances(run_id: RunId, p: ViewerKey, db: DbSession):
    """Tolerance exceedances of the run's current analysis, by chainage."""
    return _exceedances(db, run_id)


@router.get("/exceedances.csv", response_class=Response, responses=CSV)
def run_exceedances_csv(run_id: RunId, p: ViewerKey, db: DbSession, section: str | None = None):
    """Exceedances as CSV: all of the run, or those of one ``section`` (e.g. ``S1-S2``)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=EXCEEDANCE_FIELDS, lineterminator="\n")
    w.writeheader()
    for e in _exceedances(db, run_id):
        if section is None or e["section"] == section:
            w.writerow({k: ("" if e[k] is None else e[k]) for k in EXCEEDANCE_FIELDS})
    return Response(buf.getvalue(), media_type="text/csv", headers=views.attachment(f"run{run_id}_exceedances.csv"))


@router.get("/psd", response_model=dict[str, PsdChannel])
def run_psd(run_id: RunId, p: ViewerKey, db: DbSession):
    """Power spectral density per channel with the nearest FRA class and the class curves."""
    _, an = views.current_analysis(db, run_id)
    out = {}
    for ch, d in (an.psd or {}).items():
        item = dict(d)
        item.setdefault("unit", d.get("psd_unit", "mm^2/(cycle/m)"))
        item.setdefault("convention", d.get("fra_convention"))
        item.setdefault("class_curves", {})
        out[ch] = item
    return out


@router.get("/sections", response_model=list[SectionResultOut])
def run_sections(run_id: RunId, p: ViewerKey, db: DbSession):
    """Per-section results of the run's current analysis."""
    _, an = views.current_analysis(db, run_id)
    return [views.section_result_dict(r) for r in an.sections]
