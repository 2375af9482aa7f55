"""``trackscope calibrate``: calibrate one vehicle from its run logs (issue 14).

    trackscope calibrate --line LINE.json [--reference TRV.csv] LOG [LOG ...] [--vehicle PRESET] [--out CAL.json]

Without a reference: output-only calibration of every log, pooled over the logs (precision-weighted;
more logs give tighter intervals), each log tested against the others (a phone moved to another car,
a different load).  With a recording-car reference of the line: the parameters are fitted so that
the reference, run through the vehicle model, gives the measured car-body response (all logs
together).  The output file serves as the prior of later analyses of this vehicle
(``trackscope analyze --calibration CAL.json``).  Sidecar metadata is found as ``analyze`` finds it.

Exit status 0 done, 1 an input rejected (the one-line reason is printed), 2 usage.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from trackscope.db.repo import jsonable
from trackscope.estimation.params import load_vehicle
from trackscope.track.line import load_line
from trackscope.ingest.metadata import check_metadata, read_sidecar
from trackscope.ingest.reader import LogError
from trackscope.ingest.reference import load_reference
from trackscope.fleet_calibration import calibrate_logs


def add_parser(subparsers) -> None:
    """Register the ``calibrate`` subcommand."""
    p = subparsers.add_parser(
        "calibrate",
        help="calibrate a vehicle from its run logs (output-only, or against a recording-car reference)",
        description="Fit the vehicle model's suspension and inertia ratios to the car that ran. Without "
                    "--reference: from the logs' own car-body responses, pooled over the logs. With --reference: "
                    "against the recording-car profile of the line. Exit status 0 done, 1 rejected, 2 usage.",
    )
    p.add_argument("logs", nargs="+", type=Path, metavar="LOG", help="run logs (log v1) of one vehicle")
    p.add_argument("--line", type=Path, help="line definition (JSON or CSV): placement and curving removal "
                                             "(required with --reference)")
    p.add_argument("--reference", type=Path, help="recording-car reference CSV of the line")
    p.add_argument("--vehicle", help="vehicle preset name or parameter JSON file (default: the logs' metadata)")
    p.add_argument("--out", type=Path, help="calibration JSON to write (the prior for later analyses)")
    p.add_argument("--json", action="store_true", help="print the whole record as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.reference and not args.line:
        print("error: --reference needs --line (the runs are placed on the line's chainage)", file=sys.stderr)
        return 2
    try:
        line = load_line(args.line) if args.line else None
        reference = load_reference(args.reference, line_code=line.code if line else None) if args.reference else None
        vehicle = load_vehicle(args.vehicle) if args.vehicle else None
        runs = []
        for log in args.logs:
            meta = read_sidecar(log)
            check_metadata(meta, allow_vehicle_files=True)
            runs.append((log.name, log, meta))
        record = calibrate_logs(runs, line=line, reference=reference, vehicle=vehicle)
    except (OSError, LogError, ValueError) as exc:
        print(f"rejected: {exc}", file=sys.stderr)
        return 1
    record = jsonable(record)  # numpy scalars -> numbers, NaN -> null (strict JSON)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=1), encoding="utf-8")
    if args.json:
        print(json.dumps(record, indent=1))
    else:
        print(format_record(record))
        if args.out:
            print(f"wrote {args.out}")
    return 0


def _fmt(x, spec=".3g"):
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def format_record(record: dict) -> str:
    """Human-readable summary of a calibration record."""
    c = record["calibration"]
    lines = [f"vehicle preset {record['preset']}: {c['source']} calibration, {c.get('n_runs', 1)} run(s); "
             f"used for: {', '.join(c['used_channels']) or 'nothing (the data do not contradict the preset)'}"]
    for ch, d in c["channels"].items():
        lines.append(f"\n{ch}: {d['reason']}")
        lines.append(f"  {'parameter':34} {'preset':>11} {'fitted':>11} {'95 % interval':>25}")
        for p in d["parameters"]:
            iv = p["interval95"]
            ivs = f"[{_fmt(iv[0])} .. {_fmt(iv[1])}]" if iv else "-"
            note = "" if p["identified"] else "  (set mostly by the prior)"
            lines.append(f"  {p['label']:34} {_fmt(p['preset']):>11} {_fmt(p['fitted']):>11} {ivs:>25}{note}")
        for m in d["modes"]:
            fi, di = m.get("frequency_interval95_hz"), m.get("damping_interval95")
            lines.append(f"  mode {m['mode']:7} {m['frequency_hz']:.3f} Hz "
                         f"[{_fmt(fi[0] if fi else None, '.3f')}..{_fmt(fi[1] if fi else None, '.3f')}]"
                         f" (preset {_fmt(m.get('preset_frequency_hz'), '.3f')}), damping ratio {m['damping_ratio']:.3f} "
                         f"[{_fmt(di[0] if di else None, '.3f')}..{_fmt(di[1] if di else None, '.3f')}]"
                         f" (preset {_fmt(m.get('preset_damping_ratio'), '.3f')})")
    for r in record["runs"]:
        flags = []
        for ch, d in r["channels"].items():
            cons = d.get("consistency")
            if cons and cons["contradicts"]:
                flags.append(f"{ch} CONTRADICTS the other runs (p = {cons['p_value']:.1e}, largest: {cons['largest']})")
        state = r.get("skipped") or ("; ".join(flags) if flags else "consistent")
        lrs = ", ".join(f"{ch} LR {d['lr_statistic']:.0f}" for ch, d in r["channels"].items())
        lines.append(f"run {r['run_id']}: {lrs} -- {state}")
    return "\n".join(lines)

