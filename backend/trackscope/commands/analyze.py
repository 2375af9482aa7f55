"""``trackscope analyze``: analyse one run log and write the profile result CSV (spec section 3)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "analyze",
        help="analyse a run log into a profile CSV (and a per-section JSON summary)",
        description="Analyse a run log (log v1, .csv or .csv.gz) into vertical and lateral track irregularity.",
    )
    p.add_argument("log", type=Path, help="run log v1 (.csv or .csv.gz)")
    p.add_argument("--meta", type=Path, help="metadata JSON (default: the log's sidecar .json when present)")
    p.add_argument("--vehicle", help="vehicle preset name or parameter JSON file (overrides the metadata)")
    p.add_argument("--formulation", choices=("a", "b", "conventional"), default="a")
    p.add_argument("--model", choices=("4dof", "6dof"), default="4dof")
    p.add_argument("--method", choices=("fast", "reference"), default="fast",
                   help="fast steady-state filter/smoother (default) or the filterpy reference")
    p.add_argument("--line", type=Path, help="line definition (JSON or CSV): place the run on its chainage")
    p.add_argument("--reference", type=Path, help="track-recording-car reference CSV of the line (scores)")
    p.add_argument("--out", type=Path, required=True, help="profile result CSV to write")
    p.add_argument("--summary", type=Path,
                   help="per-section summary JSON to write (default: OUT with .json when --line is given)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from trackscope.ingest.reader import LogError
    from trackscope.pipeline import AnalysisOptions, analyze_run, read_sidecar

    metadata = None
    try:
        if args.meta:
            metadata = json.loads(args.meta.read_text(encoding="utf-8"))
        else:
            metadata = read_sidecar(args.log)
    except (OSError, json.JSONDecodeError) as exc:
        print(f"error: cannot read metadata: {exc}", file=sys.stderr)
        return 2
    line = reference = None
    try:
        if args.line:
            from trackscope.track.line import load_line

            line = load_line(args.line)
        if args.reference:
            from trackscope.ingest.reference import load_reference

            reference = load_reference(args.reference, line_code=getattr(line, "code", None))
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    vehicle = None
    if args.vehicle:
        vpath = Path(args.vehicle)
        vehicle = json.loads(vpath.read_text(encoding="utf-8")) if vpath.is_file() else args.vehicle
    options = AnalysisOptions(formulation=args.formulation, model=args.model, vehicle=vehicle, method=args.method)
    try:
        result = analyze_run(args.log, metadata, line=line, reference=reference, options=options)
    except LogError as exc:
        print(f"rejected: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:  # bad parameters, metadata
        print(f"error: {exc}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(result.profile_csv(), encoding="utf-8")
    summary_path = args.summary or (args.out.with_suffix(".json") if line is not None else None)
    if summary_path is not None:
        summary = {
            "summary": result.summary,
            "warnings": result.warnings,
            "sections": [s.to_dict() for s in result.sections],
            "exceedances": [e.to_dict() for e in result.exceedances],
        }
        summary_path.write_text(json.dumps(summary, indent=2, default=_json_default), encoding="utf-8")
    for w in result.warnings:
        print(f"warning: {w}", file=sys.stderr)
    n_valid = int(result.profile["vertical_mm"].notna().sum())
    print(f"wrote {args.out} ({len(result.profile)} rows, {n_valid * 0.25:.0f} m analysed)")
    return 0


def _json_default(obj):
    import numpy as np

    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
