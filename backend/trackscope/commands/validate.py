"""``trackscope validate LOG``: check a run log and its metadata and print the verdict.

The metadata is checked by the same validator as the service's uploads
(:func:`trackscope.ingest.metadata.check_metadata`), and with ``--line`` against the line it names
(line code, stations, direction), as the service checks it against its stored lines.

Exit status 0 when the log can be analysed (warnings may be printed), 1 when it is
rejected (the one-line reason is printed), 2 for a usage problem.
"""

from __future__ import annotations

import json
import sys

from trackscope.track.line import load_line
from trackscope.ingest.metadata import MetadataError, check_metadata, check_on_line, read_metadata, sidecar_path
from trackscope.ingest.prepare import prepare_run
from trackscope.ingest.reader import LogError
from trackscope.ingest.validation import load_and_validate


def add_parser(subparsers) -> None:
    """Register the ``validate`` subcommand."""
    p = subparsers.add_parser(
        "validate",
        help="check a run log (log v1) and print the verdict",
        description="Read and validate a run log (log format v1, plain or gzip). Prints OK with the "
        "warnings, or REJECTED with the reason. The metadata is taken from --metadata or from the "
        "JSON sidecar with the same base name (run.csv.gz -> run.json) when it exists.",
    )
    p.add_argument("log", help="log file (.csv or .csv.gz); '-' reads standard input")
    p.add_argument("--metadata", "-m", help="metadata JSON file (default: the sidecar, if any)")
    p.add_argument("--line", help="line definition (JSON or CSV): check the metadata's line, stations and "
                                  "direction against it")
    p.add_argument("--full", action="store_true",
                   help="also estimate the orientation and fuse speed/distance (reports tilt and "
                   "distance uncertainty)")
    p.add_argument("--json", action="store_true", help="print a JSON object instead of text")
    p.set_defaults(func=run)


def _verdict(args) -> tuple[int, dict]:
    out: dict = {"log": args.log, "ok": False, "errors": [], "warnings": [], "facts": {}}
    try:
        metadata = None
        meta_path = args.metadata
        if meta_path is None and args.log != "-" and sidecar_path(args.log).is_file():
            meta_path = str(sidecar_path(args.log))
        if meta_path is not None:
            metadata = read_metadata(meta_path)
            out["metadata"] = meta_path
        meta = check_metadata(metadata, allow_vehicle_files=True)
        if args.line:
            _check_line(meta, args.line)
        source = sys.stdin.buffer if args.log == "-" else args.log
        name = "stdin" if args.log == "-" else None
        if args.full:
            prepared = prepare_run(source, metadata, name=name)
            report = prepared.report
            out["warnings"] = prepared.warnings
            out["summary"] = prepared.summary
        else:
            _, report = load_and_validate(source, metadata, name=name)
            out["warnings"] = report.warnings
        out["facts"] = report.facts
        out["ok"] = True
        return 0, out
    except LogError as exc:
        out["errors"] = [str(exc)]
        return 1, out


def _check_line(meta, line_source: str) -> None:
    """The line part of the metadata check against a line file (the service does it against its database)."""
    try:
        line = load_line(line_source)
    except (OSError, ValueError) as exc:
        raise MetadataError(f"line {line_source}: {exc}") from None
    if meta.line is not None and meta.line != line.code:
        raise MetadataError(f"metadata line {meta.line!r} is not the line of {line_source} ({line.code!r})")
    check_on_line(meta, line.code, {s.code: s.chainage_m for s in line.stations})


def run(args) -> int:
    """Validate ``args.log``; print the verdict; return the exit status."""
    code, out = _verdict(args)
    if args.json:
        print(json.dumps(out, indent=2, default=str))
        return code
    if not out["ok"]:
        print(f"REJECTED {args.log}: {out['errors'][0]}")
        return code
    f = out["facts"]
    dur = f.get("duration_s") or 0.0
    line = (f"OK {args.log}: {f.get('n_rows')} rows, {f.get('fs_hz'):.4g} Hz, {dur / 60:.1f} min, "
            f"{f.get('n_pieces')} piece(s), {f.get('n_fix')} GNSS fixes (speed from {f.get('speed_source')}), "
            f"acc convention {f.get('acc_convention')}"
            f"{' (inferred)' if f.get('acc_convention_inferred') else ''}")
    print(line)
    s = out.get("summary")
    if s:
        o = s["orientation"]
        print(f"  tilt: roll {o['tilt_roll_deg']:+.2f}°, pitch {o['tilt_pitch_deg']:+.2f}° "
              f"(from {o['method']} samples), gravity {o['gravity_g']:.4f} g")
        print(f"  distance {s['distance_total_m'] / 1000:.3f} km ± {s['distance_sigma_end_m']:.1f} m (1σ at the end), "
              f"max speed {s['max_speed_mps'] * 3.6:.1f} km/h, {len(s['stops'])} stop(s), "
              f"GNSS speed lag {s.get('gnss_lag_s', 0.0):.2f} s")
    for w in out["warnings"]:
        print(f"  warning: {w}")
    return code
