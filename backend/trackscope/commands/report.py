"""``trackscope report run|line|render``: exception reports (PDF + CSV) from a log, a line condition or saved data."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pandas as pd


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
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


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
