"""``trackscope report run|line|render``: exception reports (PDF + CSV) from a log, a line condition or saved data;
``trackscope report stored|refresh|measures``: the service's stored reports and a line's measure set."""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
from pathlib import Path

import pandas as pd

from trackscope.commands.service_options import add_location_options, open_service
from trackscope.db import models as m
from trackscope.db import repo
from trackscope.db import reporting as db_reporting
from trackscope.db.session import session_scope
from trackscope.track.measures import MEASURE_SETS
from trackscope.worker import jobs, queue, reporting


def add_parser(subparsers) -> None:
    """Register ``report`` with its subcommands."""
    p = subparsers.add_parser("report", help="exception report (PDF + CSV) of a run or of a line's condition",
                              description="Exception reports a track supervisor prints: header, tolerance "
                                          "table, exception list, continuous distance plots.")
    sub = p.add_subparsers(dest="report_command", metavar="REPORT")

    r = sub.add_parser("run", help="analyse a run log on its line and write its report")
    r.add_argument("log", type=Path, help="run log v1 (.csv or .csv.gz)")
    r.add_argument("--line", type=Path, required=True, help="line definition (JSON or CSV)")
    r.add_argument("--meta", type=Path, help="metadata JSON (default: the log's sidecar)")
    r.add_argument("--reference", type=Path, help="recording-car reference of the line")
    _outputs(r)
    r.set_defaults(func=_run)

    ln = sub.add_parser("line", help="report of a line's condition: a fused-condition / profile CSV on chainage")
    ln.add_argument("condition", type=Path, help="CSV with distance_m, vertical_mm, lateral_mm [, speed_kmh] "
                                                 "on the line's chainage (log-format spec sections 3-4)")
    ln.add_argument("--line", type=Path, required=True, help="line definition (JSON or CSV)")
    ln.add_argument("--period", default="", help='printed period, e.g. "2026-09-01 .. 2026-12-01"')
    ln.add_argument("--source-note", default="", help='what the profile is, e.g. "fused condition of 12 runs"')
    _outputs(ln)
    ln.set_defaults(func=_line)

    rd = sub.add_parser("render", help="render saved report data (JSON written by --json)")
    rd.add_argument("data", type=Path)
    _outputs(rd, json_out=False)
    rd.set_defaults(func=_render)

    st = sub.add_parser("stored", help="write the service's report of a run or of a line (built if missing/stale)")
    st.add_argument("what", choices=("run", "line"))
    st.add_argument("id", help="run id, or line code")
    st.add_argument("--from", dest="since", type=_date, help="line report: first day YYYY-MM-DD")
    st.add_argument("--to", dest="until", type=_date, help="line report: last day YYYY-MM-DD (inclusive)")
    st.add_argument("--pdf", type=Path, help="PDF to write")
    st.add_argument("--csv", type=Path, help="exception list CSV to write")
    add_location_options(st)
    st.set_defaults(func=_stored)

    rf = sub.add_parser("refresh", help="build every missing or stale stored report (what the nightly job does)")
    add_location_options(rf)
    rf.set_defaults(func=_refresh)

    ms = sub.add_parser("measures", help="show or choose a line's measure set (jp-versine / en13848 / fra)")
    ms.add_argument("line", help="line code")
    g = ms.add_mutually_exclusive_group()
    g.add_argument("--set", choices=sorted(MEASURE_SETS), help="judge the line by this set")
    g.add_argument("--infer", action="store_true", help="infer the set from the tolerance table again")
    ms.add_argument("--no-reanalyze", action="store_true",
                    help="do not queue the line's runs now (the nightly job re-analyses them)")
    add_location_options(ms)
    ms.set_defaults(func=_measures)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _date(text: str) -> dt.date:
    try:
        return dt.date.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a date YYYY-MM-DD: {text!r}") from None


def service_line(db, code: str, command: str = "report"):
    """The stored line, or None after saying so on stderr (the service commands' look-up)."""
    row = db_reporting.line_row(db, code)
    if row is None:
        print(f"trackscope {command}: line {code!r} not found", file=sys.stderr)
    return row


def _stored(args: argparse.Namespace) -> int:
    if not (args.pdf or args.csv):
        print("error: give --pdf and/or --csv", file=sys.stderr)
        return 2
    if open_service(args) is None:
        return 1
    with session_scope() as db:
        if args.what == "run":
            run = db.get(m.Run, int(args.id)) if args.id.isdigit() else None
            rep = reporting.run_report(db, run, trigger="cli") if run is not None else None
            missing = f"run {args.id} not found or without results"
        else:
            line = service_line(db, args.id)
            if line is None:
                return 1
            rep = reporting.line_report(db, line, args.since, args.until, trigger="cli")
            missing = f"no analysed run covers line {args.id} in the period"
        if rep is None:
            print(f"trackscope report stored: {missing}", file=sys.stderr)
            return 1
        if args.pdf:
            args.pdf.write_bytes(rep.pdf())
            print(f"wrote {args.pdf}")
        if args.csv:
            args.csv.write_bytes(rep.csv())
            print(f"wrote {args.csv}")
        row = rep.row
        print(f"{row.n_exceptions} exceptions ({row.n_urgent} at the most severe level), {row.n_pages} pages, "
              f"{row.pdf_bytes / 1e6:.2f} MB; {'built now' if rep.built else f'stored {row.created_at:%Y-%m-%d %H:%M}'}")
    return 0


def _refresh(args: argparse.Namespace) -> int:
    settings = open_service(args)
    if settings is None:
        return 1
    counts = reporting.refresh_reports(settings.db_url)
    print(f"reports built: {counts['runs']} run(s), {counts['lines']} line(s); {counts['failed']} failed")
    return 1 if counts["failed"] else 0


def _measures(args: argparse.Namespace) -> int:
    if open_service(args) is None:
        return 1
    with session_scope() as db:
        line = service_line(db, args.line)
        if line is None:
            return 1
        if args.set or args.infer:
            spec = {k: v for k, v in (line.definition.get("measures") or {}).items() if k != "set"}
            if args.set:
                spec["set"] = args.set
            try:
                line, changed = db_reporting.set_line_measures(db, line, spec)
            except ValueError as exc:
                print(f"trackscope report measures: {exc}", file=sys.stderr)
                return 2
            requeued = ([rid for rid in db_reporting.done_runs_of_line(db, line.code) if jobs.request_reanalysis(db, rid)]
                        if changed and not args.no_reanalyze else [])
            db.commit()
            for rid in requeued:
                queue.enqueue(rid, "manual")
            if requeued:
                print(f"{len(requeued)} run(s) queued for re-analysis")
        obj = repo.line_object(line)
        print(f"line {line.code}: measure set {obj.measure_set()}"
              + ("" if "set" in (obj.measures or {}) else " (inferred from the tolerance table)"))
    return 0


def _outputs(p, json_out: bool = True) -> None:
    p.add_argument("--pdf", type=Path, help="PDF to write")
    p.add_argument("--csv", type=Path, help="exception list CSV to write")
    if json_out:
        p.add_argument("--json", type=Path, help="also save the report data (re-render with 'report render')")
    p.add_argument("--km-per-page", type=float, default=2.0, help="chainage per plot page, km (default 2)")


def _write(data, args) -> int:
    from trackscope.reports import render_csv, render_pdf

    if not (args.pdf or args.csv or getattr(args, "json", None)):
        print("error: give --pdf, --csv and/or --json", file=sys.stderr)
        return 2
    if args.pdf:
        args.pdf.write_bytes(render_pdf(data, km_per_page=args.km_per_page))
        print(f"wrote {args.pdf}")
    if args.csv:
        args.csv.write_text(render_csv(data), encoding="utf-8")
        print(f"wrote {args.csv}")
    if getattr(args, "json", None):
        args.json.write_text(json.dumps(data.to_dict()), encoding="utf-8")
        print(f"wrote {args.json}")
    urgent = sum(e.urgent for e in data.exceptions)
    print(f"{len(data.exceptions)} exceptions ({urgent} at the most severe level); measure set {data.measure_set}"
          + ("; ILLUSTRATIVE / UNCONFIRMED limits" if data.illustrative else ""))
    return 0


def _load_line(path: Path):
    from trackscope.track.line import load_line

    return load_line(path)


def _run(args: argparse.Namespace) -> int:
    from trackscope.ingest.metadata import read_sidecar
    from trackscope.ingest.reader import LogError
    from trackscope.pipeline import analyze_run
    from trackscope.reports import report_from_analysis

    try:
        metadata = json.loads(args.meta.read_text(encoding="utf-8")) if args.meta else read_sidecar(args.log)
        line = _load_line(args.line)
        reference = None
        if args.reference:
            from trackscope.ingest.reference import load_reference

            reference = load_reference(args.reference, line_code=line.code)
        result = analyze_run(args.log, metadata, line=line, reference=reference)
    except LogError as exc:
        print(f"rejected: {exc}", file=sys.stderr)
        return 1
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    data = report_from_analysis(result, line=line, metadata=metadata, run_id=args.log.name)
    return _write(data, args)


def _line(args: argparse.Namespace) -> int:
    from trackscope.reports import report_from_profile

    try:
        line = _load_line(args.line)
        profile = pd.read_csv(args.condition, comment="#")
        missing = {"distance_m", "vertical_mm", "lateral_mm"} - set(profile.columns)
        if missing:
            raise ValueError(f"{args.condition}: missing columns {sorted(missing)}")
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    data = report_from_profile(profile, line=line, period=args.period, source_note=args.source_note)
    return _write(data, args)


def _render(args: argparse.Namespace) -> int:
    from trackscope.reports import ReportData

    try:
        data = ReportData.from_dict(json.loads(args.data.read_text(encoding="utf-8")))
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return _write(data, args)
