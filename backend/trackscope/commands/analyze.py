"""``trackscope analyze``: analyse one run log and write the profile result CSV (spec section 3).

Exit status (as ``trackscope validate``): 0 when the result was written (warnings may be printed), 1 when
an input is rejected (log, metadata, vehicle, line or reference; the one-line reason is printed), 2 for a
usage problem.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from trackscope.estimation.params import load_vehicle
from trackscope.track.line import load_line
from trackscope.ingest.metadata import check_metadata, read_metadata, read_sidecar
from trackscope.ingest.reader import LogError
from trackscope.ingest.reference import load_reference
from trackscope.pipeline import AnalysisOptions, analyze_run
from trackscope.vehicle_calibration import read_calibration


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "analyze",
        help="analyse a run log into a profile CSV (and a per-section JSON summary)",
        description="Analyse a run log (log v1, .csv or .csv.gz) into vertical and lateral track irregularity. "
                    "Exit status 0 done, 1 an input rejected, 2 usage.",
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
    p.add_argument("--no-calibrate", action="store_true",
                   help="analyse with the named vehicle as it is (default: calibrate the vehicle from the run "
                        "whenever the data contradict it; docs/calibration.md)")
    p.add_argument("--calibration", type=Path,
                   help="calibration file of this vehicle written by 'trackscope calibrate' (used as the prior)")
    p.add_argument("--out", type=Path, required=True, help="profile result CSV to write")
    p.add_argument("--summary", type=Path,
                   help="per-section summary JSON to write (default: OUT with .json when --line is given)")
    p.set_defaults(func=run)


def _inputs(args: argparse.Namespace):
    """Metadata, line, reference and vehicle of the analysis; ValueError (LogError, ParameterError, ...) with
    a one-line message for any that cannot be used."""
    metadata = read_metadata(args.meta) if args.meta else read_sidecar(args.log)
    check_metadata(metadata, allow_vehicle_files=True)
    line = load_line(args.line) if args.line else None
    reference = load_reference(args.reference, line_code=line.code if line else None) if args.reference else None
    vehicle = load_vehicle(args.vehicle) if args.vehicle else None
    return metadata, line, reference, vehicle


def run(args: argparse.Namespace) -> int:
    try:
        metadata, line, reference, vehicle = _inputs(args)
    except (OSError, ValueError) as exc:
        print(f"rejected: {exc}", file=sys.stderr)
        return 1
    try:
        stored = read_calibration(args.calibration) if args.calibration else None
    except (OSError, ValueError) as exc:
        print(f"rejected: {exc}", file=sys.stderr)
        return 1
    options = AnalysisOptions(formulation=args.formulation, model=args.model, vehicle=vehicle, method=args.method,
                              calibrate=not args.no_calibrate, calibration=stored)
    try:
        result = analyze_run(args.log, metadata, line=line, reference=reference, options=options)
    except (LogError, ValueError) as exc:  # the log, or parameters the estimator refuses
        print(f"rejected: {exc}", file=sys.stderr)
        return 1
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
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
