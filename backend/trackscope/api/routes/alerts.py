"""Alerting: a line's alert configuration (admin) and the alert records (``/api/v1/lines/{code}/alerts/...``,
``/api/v1/alerts``)."""

from __future__ import annotations

import time
from typing import Any

from fastapi import APIRouter, HTTPException, Query, Request, Response
from sqlalchemy import func, select

from trackscope.alerts import AlertConfig, AlertConfigError, AlertEvent, dispatch
from trackscope.api import views
from trackscope.api.deps import AdminKey, DbSession, ViewerKey
from trackscope.api.report_schemas import AlertConfigBody, AlertConfigOut, AlertRecordList, AlertRecordOut
from trackscope.api.schemas import ERRORS, err
from trackscope.config import get_settings
from trackscope.db import models as m
from trackscope.db import reporting
from trackscope.worker.reporting import smtp_settings

router = APIRouter(tags=["alerts"], responses=ERRORS)
R = m.AlertRecordRow


def _config_out(db, line: m.Line) -> dict[str, Any]:
    row = db.scalar(select(m.AlertConfigRow).where(m.AlertConfigRow.line_id == line.id))
    cfg = AlertConfig.from_dict(row.config) if row is not None else AlertConfig(enabled=False)
    return {"line": line.code, "configured": row is not None, "config": cfg.to_dict(),
            "updated_at": views.iso(row.updated_at) if row else None, "updated_by": row.updated_by if row else None,
            "smtp_configured": bool(get_settings().smtp_host)}


@router.get("/lines/{code}/alerts/config", response_model=AlertConfigOut, responses={404: err("unknown line")})
def get_alert_config(code: str, p: AdminKey, db: DbSession):
    """The line's alert configuration (admins: it holds the webhook URLs, which are credentials)."""
    return _config_out(db, views.get_line(db, code))


@router.put("/lines/{code}/alerts/config", response_model=AlertConfigOut, responses={404: err("unknown line")})
def put_alert_config(code: str, body: AlertConfigBody, p: AdminKey, db: DbSession):
    """Set the line's alerting: webhook URLs and/or e-mail recipients, which levels alert, section-condition
    levels, deduplication distance, retries. 422 with the reason for an invalid configuration."""
    line = views.get_line(db, code)
    try:
        cfg = AlertConfig.from_dict(body.model_dump())
    except AlertConfigError as exc:
        raise HTTPException(422, str(exc)) from None
    reporting.set_alert_config(db, line, cfg, p.name)
    db.commit()
    return _config_out(db, line)


@router.delete("/lines/{code}/alerts/config", status_code=204, response_class=Response,
               responses={404: err("unknown line")})
def delete_alert_config(code: str, p: AdminKey, db: DbSession):
    """Remove the line's alert configuration (no alerts for it). The records stay."""
    line = views.get_line(db, code)
    row = db.scalar(select(m.AlertConfigRow).where(m.AlertConfigRow.line_id == line.id))
    if row is not None:
        db.delete(row)
        db.commit()
    return Response(status_code=204)


@router.post("/lines/{code}/alerts/test", response_model=list[AlertRecordOut],
             responses={404: err("unknown line"), 409: err("the line has no alert targets configured")})
def test_alert(code: str, request: Request, p: AdminKey, db: DbSession):
    """Send a test message to every target of the line's configuration (not deduplicated) and record it."""
    line = views.get_line(db, code)
    cfg = reporting.alert_config(db, line)
    if cfg is None or not (cfg.webhook_urls or cfg.email_to):
        raise HTTPException(409, f"line {code!r} has no alert targets configured")
    ev = AlertEvent("test", line.code, "", "test", "test", 0.0,
                    f"TrackScope {line.code}: test alert sent by {p.name}", {"by": p.name})
    store = reporting.DbAlertStore(request.app.state.db_url)
    t0 = time.monotonic()
    records = dispatch([ev], cfg, _NoDedup(store), smtp=smtp_settings(), t_ready=t0)  # sync route: in a thread
    rows = db.scalars(select(R).where(R.line_code == line.code, R.kind == "test").order_by(R.id.desc())
                      .limit(len(records))).all()
    return [reporting.alert_record_dict(r) for r in reversed(rows)]


class _NoDedup:
    """A store that records but never deduplicates (test messages)."""

    def __init__(self, inner):
        self.inner = inner

    def already_alerted(self, event, dedup_m):
        return False

    def add(self, record):
        self.inner.add(record)


@router.get("/alerts", response_model=AlertRecordList)
def list_alerts(p: ViewerKey, db: DbSession, line: str | None = None,
                status: str | None = Query(None, pattern="^(sent|failed)$"),
                limit: int = Query(50, ge=1, le=500), offset: int = Query(0, ge=0)):
    """Alert records, newest first (optionally one line's, or only sent / failed ones)."""
    q = select(R)
    if line is not None:
        q = q.where(R.line_code == line)
    if status is not None:
        q = q.where(R.status == status)
    total = db.scalar(select(func.count()).select_from(q.subquery()))
    rows = db.scalars(q.order_by(R.id.desc()).limit(limit).offset(offset)).all()
    return {"items": [reporting.alert_record_dict(r) for r in rows], "total": total}

