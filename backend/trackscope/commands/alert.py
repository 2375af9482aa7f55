"""``trackscope alert send|config|records``: send the alerts of a saved report (``trackscope report ... --json``);
show or set a line's alert configuration and list the alert records of the service's database."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sqlalchemy import select

from trackscope.alerts import AlertConfig, JsonFileStore, SmtpSettings, dispatch, events_from_report
from trackscope.commands.report import service_line
from trackscope.commands.service_options import add_location_options, open_service
from trackscope.db import models as m
from trackscope.db import reporting
from trackscope.db.session import session_scope
from trackscope.reports import ReportData


def add_parser(subparsers) -> None:
    """Register ``alert``."""
    p = subparsers.add_parser("alert", help="send alerts (webhook / e-mail) for a report's urgent exceptions")
    sub = p.add_subparsers(dest="alert_command", metavar="ALERT")
    s = sub.add_parser("send", help="send new urgent exceptions of a saved report")
    s.add_argument("report", type=Path, help="report data JSON (trackscope report ... --json)")
    s.add_argument("--config", type=Path, required=True, help="alert configuration JSON (docs/reports.md)")
    s.add_argument("--store", type=Path, default=Path("alerts-sent.json"),
                   help="JSON file remembering what was sent (deduplication), default alerts-sent.json")
    s.add_argument("--smtp-host")
    s.add_argument("--smtp-port", type=int, default=25)
    s.add_argument("--smtp-from", default="trackscope@localhost")
    s.add_argument("--smtp-starttls", action="store_true")
    s.set_defaults(func=_send)

    c = sub.add_parser("config", help="show or set a line's alert configuration (service database)")
    c.add_argument("line", help="line code")
    g = c.add_mutually_exclusive_group()
    g.add_argument("--set", type=Path, metavar="FILE", help="alert configuration JSON to store (docs/reports.md)")
    g.add_argument("--remove", action="store_true", help="remove the line's configuration (no alerts)")
    add_location_options(c)
    c.set_defaults(func=_config)

    r = sub.add_parser("records", help="list the alert records (service database), newest first")
    r.add_argument("--line", help="only this line")
    r.add_argument("--limit", type=int, default=20)
    r.add_argument("--json", action="store_true", help="one JSON object per line")
    add_location_options(r)
    r.set_defaults(func=_records)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _config(args: argparse.Namespace) -> int:
    if open_service(args) is None:
        return 1
    with session_scope() as db:
        line = service_line(db, args.line, "alert")
        if line is None:
            return 1
        if args.set:
            try:
                cfg = AlertConfig.from_dict(json.loads(args.set.read_text(encoding="utf-8")))
            except (OSError, ValueError) as exc:
                print(f"trackscope alert config: {exc}", file=sys.stderr)
                return 2
            reporting.set_alert_config(db, line, cfg, "cli")
        elif args.remove:
            row = db.scalar(select(m.AlertConfigRow).where(m.AlertConfigRow.line_id == line.id))
            if row is not None:
                db.delete(row)
            print(f"alerts of line {args.line} removed")
            return 0
        cfg = reporting.alert_config(db, line)
        print(json.dumps(cfg.to_dict() if cfg else None, indent=1))
    return 0


def _records(args: argparse.Namespace) -> int:
    if open_service(args) is None:
        return 1
    R = m.AlertRecordRow
    with session_scope() as db:
        q = select(R).order_by(R.id.desc()).limit(max(1, args.limit))
        if args.line:
            q = q.where(R.line_code == args.line)
        for r in db.scalars(q):
            d = reporting.alert_record_dict(r)
            if args.json:
                print(json.dumps(d, default=str))
            else:
                lat = "" if d["latency_s"] is None else f" {d['latency_s']:.2f} s"
                print(f"{d['created_at']} {d['status']:6} {d['target']} x{d['attempts']}{lat}: {d['text']}")
    return 0


def _send(args: argparse.Namespace) -> int:
    try:
        data = ReportData.from_dict(json.loads(args.report.read_text(encoding="utf-8")))
        cfg = AlertConfig.from_dict(json.loads(args.config.read_text(encoding="utf-8")))
        store = JsonFileStore(args.store)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    smtp = SmtpSettings(args.smtp_host, args.smtp_port, args.smtp_from, args.smtp_starttls) if args.smtp_host else None
    records = dispatch(events_from_report(data, cfg), cfg, store, smtp=smtp)
    for r in records:
        print(f"{r.status:6} {r.target} after {r.attempts} attempt(s): {r.event['text']}" + (f" ({r.error})" if r.error else ""))
    print(f"{len(records)} alert(s) sent or attempted; {sum(r.status == 'failed' for r in records)} failed")
    return 1 if any(r.status == "failed" for r in records) else 0
