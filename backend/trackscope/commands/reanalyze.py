"""``trackscope reanalyze``: re-analyse runs whose inputs or algorithm version changed (the nightly job, by hand)."""

from __future__ import annotations

import argparse
import json
import logging

from trackscope.commands.service_options import add_location_options, open_service
from trackscope.worker.nightly import reanalyze, stale_runs


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("reanalyze", help="re-analyse stale runs now (spread over worker processes)",
                              description=__doc__)
    p.add_argument("--all", action="store_true", help="re-analyse every finished run, not only stale ones")
    p.add_argument("--run", type=int, action="append", dest="runs", metavar="ID", help="only this run (repeatable)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes (default TRACKSCOPE_NIGHTLY_PARALLELISM)")
    add_location_options(p)
    p.add_argument("--json", action="store_true", help="print the job record as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING)
    settings = open_service(args)
    if settings is None:
        return 1
    ids = args.runs or stale_runs(include_all=args.all)
    out = reanalyze(ids, parallelism=args.workers or settings.nightly_parallelism, kind="manual")
    if args.json:
        print(json.dumps(out))
    else:
        rpm = out["runs_per_min"]
        print(f"re-analysed {out['n_selected']} run(s) with {out['parallelism']} process(es) in {out['elapsed_s']:.1f} s: "
              f"{out['n_done']} done, {out['n_failed']} failed, {out['n_skipped']} skipped"
              + (f"; {rpm:.1f} runs/min" if rpm else ""))
    return 0 if out["n_failed"] == 0 else 1
