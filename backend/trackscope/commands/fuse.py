"""``trackscope fuse``: fuse many runs of one line into its condition (spec section 4 CSV + summary).

Every log is analysed exactly as ``trackscope analyze --line`` does (same sidecar resolution and
metadata check), then the runs are registered to each other by their profiles, weighted by their
uncertainty, checked against the consensus of the others and fused (:mod:`trackscope.fusion`).

Exit status: 0 when the fused CSV was written (some logs may have been rejected: the summary says
which and why), 1 when the line or every log is rejected, 2 for a usage problem.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from trackscope import ALGORITHM_VERSION
from trackscope.db.repo import jsonable
from trackscope.fusion.changes import detect_changes, find_step_change
from trackscope.fusion.condition import (
    SPEED_NOTE,
    fused_csv,
    repeatability,
    run_from_profile,
    section_condition,
    section_series,
)
from trackscope.fusion.core import FusionOptions, LineGrid, fuse_runs
from trackscope.fusion.trend import fit_trend, forecast_crossing
from trackscope.track.line import load_line
from trackscope.ingest.metadata import check_metadata, read_sidecar
from trackscope.ingest.reader import LogError
from trackscope.pipeline import analyze_run



def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "fuse",
        help="fuse many runs of one line into its condition profile with uncertainty (spec section 4)",
        description="Analyse every log on the line, register the runs to each other by their profiles, weight "
                    "them by their uncertainty, exclude runs that disagree with the others (with the reason) and "
                    "write the fused condition. Exit status 0 written, 1 rejected, 2 usage.",
    )
    p.add_argument("logs", nargs="+", type=Path, metavar="LOG", help="run logs v1; each with its sidecar .json")
    p.add_argument("--line", type=Path, required=True, help="line definition (JSON or CSV)")
    p.add_argument("--out", type=Path, required=True, help="fused condition CSV to write")
    p.add_argument("--summary", type=Path, help="summary JSON: weights, warps, exclusions, sections")
    p.add_argument("--events", type=Path,
                   help="maintenance events JSON: a list of {start_m, end_m, date (ISO) | time_days, kind}")
    p.add_argument("--no-register", action="store_true", help="fuse the runs as placed (no profile registration)")
    p.add_argument("--forgetting-days", type=float, help="exponential forgetting of older runs, days")
    p.add_argument("--no-auto-split", action="store_true",
                   help="report unrecorded step changes but do not split the run series at them")
    p.set_defaults(func=run)


def _days(when: dt.datetime | None) -> float | None:
    return None if when is None else when.timestamp() / 86400.0


def _iso(days: float | None) -> str | None:
    if days is None or not np.isfinite(days):
        return None
    return dt.datetime.fromtimestamp(days * 86400.0, tz=dt.timezone.utc).isoformat(timespec="seconds")


def _events(path: Path | None) -> list[dict[str, Any]]:
    if path is None:
        return []
    data = json.loads(path.read_text(encoding="utf-8"))
    if not isinstance(data, list):
        raise ValueError("events: expected a JSON list of {start_m, end_m, date}")
    out = []
    for i, ev in enumerate(data):
        try:
            a, b = float(ev["start_m"]), float(ev["end_m"])
            if "time_days" in ev:
                t = float(ev["time_days"])
            else:
                when = dt.datetime.fromisoformat(str(ev["date"]))
                if when.tzinfo is None:
                    when = when.replace(tzinfo=dt.timezone.utc)
                t = _days(when)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"events[{i}]: {exc}") from None
        if not b > a:
            raise ValueError(f"events[{i}]: end_m must be after start_m")
        out.append({"start_m": a, "end_m": b, "time_days": t, "kind": str(ev.get("kind", "maintenance"))})
    return out


def fuse_logs(logs: list[Path], line, *, options: FusionOptions | None = None, events=(), auto_split: bool = True,
              progress=None) -> dict[str, Any]:
    """Analyse and fuse logs of one line (the command's work, without files).

    Returns
    -------
    dict
        ``state`` (FusionState), ``runs`` (RunEstimates), ``rejected`` (list of {log, reason}),
        ``analysis`` (per run id: warnings, vehicle, started_at ...), ``events`` (incl. detected
        step changes applied), ``steps`` (per section).
    """
    grid = LineGrid.from_range(line.start_m, line.end_m)
    runs, rejected, analysis = [], [], {}
    used_ids: set[str] = set()
    for k, log in enumerate(logs):
        run_id = log.name.split(".")[0]
        while run_id in used_ids:
            run_id += f"-{k}"
        try:
            metadata = read_sidecar(log)
            meta = check_metadata(metadata, allow_vehicle_files=True)
            result = analyze_run(log, metadata, line=line)
        except (OSError, LogError, ValueError) as exc:
            rejected.append({"log": str(log), "reason": str(exc)})
            continue
        if not result.referenced:
            rejected.append({"log": str(log), "reason": "the run could not be placed on the line's chainage"})
            continue
        place = (result.summary.get("placement") or [{}])[0]
        t = _days(meta.started_at)
        est = run_from_profile(run_id, grid, result.profile, time_days=t if t is not None else 0.0,
                               direction=result.summary.get("direction"), summary=result.summary,
                               info={"log": str(log)})
        used_ids.add(run_id)
        runs.append(est)
        analysis[run_id] = {"log": str(log), "started_at": _iso(t), "direction": result.summary.get("direction"),
                            "vehicle": result.summary.get("vehicle"), "warnings": list(result.warnings),
                            "placement_method": place.get("method"),
                            "chainage_sd_m": est.chainage_sd_m,
                            "has_time": t is not None}
        if progress:
            progress(f"analysed {log.name} ({result.summary.get('direction')}, "
                     f"{np.isfinite(result.profile['vertical_mm'].to_numpy()).sum() * 0.25 / 1000:.1f} km)")
    events = list(events)
    state = fuse_runs(runs, grid, options, events=events) if runs else None
    steps = {}
    if state is not None and len(runs) >= 4:
        applied = False
        for sec in line.sections():
            st = find_step_change(state, runs, sec.start_m, sec.end_m)
            if st is not None:
                steps[sec.code] = st.to_dict() | {"date": _iso(st.time_days)}
                if st.significant and auto_split:
                    events.append({"start_m": sec.start_m, "end_m": sec.end_m, "time_days": st.after_days - 1e-6,
                                   "kind": "detected step change"})
                    applied = True
        if applied:
            state = fuse_runs(runs, grid, options, events=events)
    return {"grid": grid, "state": state, "runs": runs, "rejected": rejected, "analysis": analysis,
            "events": events, "steps": steps}


def summarise(out: dict[str, Any], line) -> dict[str, Any]:
    """The summary JSON: runs (weights, warps, exclusions, changes), sections, events."""
    state, runs = out["state"], out["runs"]
    table = line.tolerance_table()
    in_curve = (lambda c: np.abs(np.asarray(line.curvature_at(c), dtype=float)) > 0.0)
    run_rows = []
    for r in runs:
        rec = state.records[r.run_id]
        changes = [c.to_dict() for c in detect_changes(state, r, rec)] if not rec.excluded else []
        run_rows.append({**out["analysis"][r.run_id], **rec.to_dict(), "changes_vs_others": changes})
    sections = []
    for sec in line.sections():
        cond = section_condition(state, sec.start_m, sec.end_m, table=table, code=sec.code, in_curve=in_curve)
        cond["repeatability"] = repeatability(state, runs, sec.start_m, sec.end_m)
        cond["step_change"] = out["steps"].get(sec.code)
        series = section_series(state, runs, sec.start_m, sec.end_m)
        cond["series"] = series
        cond["forecast"] = _forecast(series, cond)
        sections.append(cond)
    return {
        "format": "trackscope-fused-summary-v1",
        "algorithm_version": ALGORITHM_VERSION,
        "line": line.code,
        "columns_note": SPEED_NOTE,
        "options": state.options.to_dict(),
        "n_runs": len(runs),
        "n_excluded": sum(1 for r in runs if state.records[r.run_id].excluded),
        "runs": run_rows,
        "rejected": out["rejected"],
        "excluded": [{"run_id": r.run_id, "reasons": state.records[r.run_id].reasons}
                     for r in runs if state.records[r.run_id].excluded
                     or not all(state.records[r.run_id].included.values())],
        "events": [dict(e, date=_iso(e["time_days"])) for e in out["events"]],
        "sections": sections,
    }


def _forecast(series: list[dict], cond: dict) -> dict[str, Any]:
    """Trend of the fused 200 m SD per channel and the date it reaches the section's level."""
    out = {}
    for ch in ("vertical", "lateral"):
        pts = [(s["time_days"], s[f"{ch}_sd_mm"], s[f"{ch}_sd_sigma_mm"]) for s in series
               if s.get(f"{ch}_sd_mm") is not None and s.get(f"{ch}_sd_sigma_mm")]
        level = (cond.get(ch) or {}).get("maintenance_level")
        if len({round(p[0], 3) for p in pts}) < 3:
            out[ch] = {"trend": None, "reason": "fewer than 3 distinct days of runs"}
            continue
        t, y, s = (np.array(v, dtype=float) for v in zip(*pts))
        tr = fit_trend(t, y, s)
        item: dict[str, Any] = {"trend": tr.to_dict()}
        if level and level.get("kind") == "sd_200m":
            fc = forecast_crossing(tr, level["limit_mm"])
            item["forecast"] = fc | {k.replace("_days", "_date"): _iso(fc[k]) for k in ("crossing_days", "lower_days",
                                                                                        "upper_days")}
        else:
            item["forecast"] = None
            item["reason"] = "the line's tolerance table has no 200 m SD level for this channel"
        out[ch] = item
    return out


def run(args: argparse.Namespace) -> int:
    try:
        line = load_line(args.line)
        events = _events(args.events)
    except (OSError, ValueError) as exc:
        print(f"rejected: {exc}", file=sys.stderr)
        return 1
    opts = FusionOptions(register=not args.no_register, forgetting_days=args.forgetting_days)
    out = fuse_logs(list(args.logs), line, options=opts, events=events, auto_split=not args.no_auto_split,
                    progress=lambda s: print(s, file=sys.stderr))
    for rj in out["rejected"]:
        print(f"rejected {rj['log']}: {rj['reason']}", file=sys.stderr)
    if out["state"] is None:
        print("rejected: no log could be analysed on the line", file=sys.stderr)
        return 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(fused_csv(out["state"]), encoding="utf-8")
    summary = summarise(out, line)
    if args.summary:
        args.summary.parent.mkdir(parents=True, exist_ok=True)
        # repo.jsonable: numpy values to Python, NaN to null (valid JSON)
        args.summary.write_text(json.dumps(jsonable(summary), indent=1), encoding="utf-8")
    for r in summary["excluded"]:
        print(f"excluded {r['run_id']}: {'; '.join(r['reasons'])}", file=sys.stderr)
    n = out["state"].count["vertical"]
    covered = float((n > 0).sum() * out["grid"].grid_m / 1000.0)
    print(f"wrote {args.out}: {len(out['runs'])} run(s) fused ({summary['n_excluded']} excluded, "
          f"{len(out['rejected'])} rejected), {covered:.1f} km covered, median {int(np.median(n[n > 0])) if covered else 0} "
          f"runs per point; {SPEED_NOTE}")
    return 0

