"""``trackscope alert send``: send the alerts of a saved report (``trackscope report ... --json``)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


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
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _send(args: argparse.Namespace) -> int:
    from trackscope.alerts import AlertConfig, JsonFileStore, SmtpSettings, dispatch, events_from_report
    from trackscope.reports import ReportData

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
