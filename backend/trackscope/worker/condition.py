"""Keep every line's fused condition current (issue 9): the worker's incremental update after each
analysis, the batch recompute (algorithm change, maintenance event, re-analysed run), and the reads the
API needs.

The state is :class:`trackscope.fusion.core.FusionState` stored in ``condition_states`` /
``condition_chunks`` (one chunk per section, float64, ``numpy.savez_compressed``), the decisions per run
in ``condition_runs``; see :mod:`trackscope.db.fusion_models`.

* :func:`update_after_analysis` — register the run to the line's state, check it, test it for
  changes against the state *before* it (flags, confirmed by earlier candidates at the same place),
  add it, write the chunks it covers and a snapshot per section it touches.  An optimistic lock
  (``version``) makes two workers updating one line safe: the loser retries on the new state.
* :func:`recompute_line` — batch fusion of every analysed run of the line with its maintenance
  events, then a time-ordered replay for the change flags and the snapshots, and a step-change test
  per section.  Run when the state is missing, built by another :data:`FUSION_VERSION`, or stale
  (a contribution whose analysis was replaced cannot be taken out exactly: its arrays are gone).
"""

from __future__ import annotations

import datetime as dt
import io
import logging
import math
from typing import Any

import numpy as np
import pandas as pd
from sqlalchemy import delete, select, update

from trackscope.db import arrays, repo
from trackscope.db import models as m
from trackscope.db.fusion_models import (
    ChangeFlag,
    ConditionChunk,
    ConditionRun,
    ConditionSnapshot,
    ConditionState,
    MaintenanceEvent,
)
from trackscope.db.session import session_scope
from trackscope.fusion.changes import Change, confirm_changes, detect_changes, find_step_change, km_m
from trackscope.fusion.condition import run_from_profile, run_section_residuals, section_metrics
from trackscope.fusion.core import (
    CHANNELS,
    FusionOptions,
    FusionState,
    LineGrid,
    RunEstimate,
    RunRecord,
    check_run,
    fuse_runs,
)
from trackscope.fusion.registration import Warp
from trackscope.pipeline import PROFILE_COLUMNS

log = logging.getLogger("trackscope.condition")

#: Bump when the fusion's results change: the nightly job then recomputes every line.
FUSION_VERSION = "1"
#: Forgetting time constant of the service's fused state, days: the condition follows degradation.
FORGETTING_DAYS = 180.0
#: Stored accumulators of a chunk (per channel) besides the epoch.
_ARRAYS = ("sw", "swx", "swxx", "sww", "swwv", "sws", "sd", "swc", "swwc")


def service_options() -> FusionOptions:
    """Fusion options of the service."""
    return FusionOptions(forgetting_days=FORGETTING_DAYS)


def days_of(when: dt.datetime | None) -> float | None:
    """Days since the Unix epoch of an aware datetime (naive ones are taken as UTC)."""
    if when is None:
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=dt.timezone.utc)
    return when.timestamp() / 86400.0


def date_of(days: float | None) -> str | None:
    """ISO date-time (UTC) of a day number."""
    if days is None or not math.isfinite(days):
        return None
    return dt.datetime.fromtimestamp(days * 86400.0, tz=dt.timezone.utc).isoformat(timespec="seconds")


# ---------------------------------------------------------------------------------------------- persistence
def warp_to_json(w: Warp) -> dict[str, Any]:
    """The whole warp (knots and shifts at full precision) plus its summary."""
    return w.to_dict() | {"knots_full_m": w.knots_m.tolist(), "shift_full_m": w.shift_m.tolist()}


def warp_from_json(d: dict[str, Any] | None) -> Warp:
    if not d or "knots_full_m" not in d:
        return Warp.identity()
    k = np.asarray(d["knots_full_m"], dtype=float)
    return Warp(k, np.asarray(d["shift_full_m"], dtype=float), np.full(k.size, np.nan), float(d.get("global_lag_m", 0.0)),
                int(d.get("n_windows", 0)), int(d.get("n_used", 0)))


def record_from_row(row: ConditionRun, run_id: str) -> RunRecord:
    return RunRecord(run_id, row.time_days, row.i0, row.i1, warp=warp_from_json(row.warp),
                     inflation=dict(row.inflation or {}), included=dict(row.included or {}),
                     reasons=list(row.reasons or []), stats=dict(row.stats or {}),
                     weight_share=dict(row.weight_share or {}), checked=bool(row.checked))


def _fill_row(row: ConditionRun, rec: RunRecord, run: RunEstimate, analysis_id: int | None,
              sections: dict[str, Any] | None = None) -> None:
    row.analysis_id = analysis_id
    row.time_days = float(rec.time_days)
    row.i0, row.i1 = int(rec.i0), int(rec.i1)
    row.excluded = bool(rec.excluded)
    row.checked = bool(rec.checked)
    row.included = dict(rec.included)
    row.inflation = repo.jsonable(rec.inflation)
    row.weight_share = repo.jsonable(rec.weight_share)
    row.reasons = list(rec.reasons)
    stats = repo.jsonable(rec.stats)
    if sections is not None:
        stats["sections"] = repo.jsonable(sections)
    row.stats = stats
    row.warp = repo.jsonable(warp_to_json(rec.warp))
    row.chainage_sd_m = float(run.chainage_sd_m)


def chunk_bounds(line_obj, grid: LineGrid) -> list[tuple[int, int]]:
    """One chunk per section (grid indices), covering the whole grid."""
    cuts = {0, grid.n}
    for sec in line_obj.sections():
        for c in (sec.start_m, sec.end_m):
            i = int(round((c - grid.start_m) / grid.grid_m))
            if 0 < i < grid.n:
                cuts.add(i)
    c = sorted(cuts)
    return list(zip(c[:-1], c[1:]))


def _encode_chunk(state: FusionState, i0: int, i1: int) -> bytes:
    arrs = {f"{ch}_{k}": state.acc[ch][k][i0:i1] for ch in CHANNELS for k in _ARRAYS}
    arrs |= {f"{ch}_count": state.count[ch][i0:i1] for ch in CHANNELS}
    arrs |= {"speed_w": state.speed_w[i0:i1], "speed_wv": state.speed_wv[i0:i1], "epoch_days": state.epoch_days[i0:i1],
             "frame_w": state.frame_w[i0:i1], "frame_n": state.frame_n[i0:i1]}
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrs)
    return buf.getvalue()


def _decode_chunk(state: FusionState, i0: int, i1: int, data: bytes) -> None:
    with np.load(io.BytesIO(data)) as z:
        for ch in CHANNELS:
            for k in _ARRAYS:
                state.acc[ch][k][i0:i1] = z[f"{ch}_{k}"]
            state.count[ch][i0:i1] = z[f"{ch}_count"]
        state.speed_w[i0:i1] = z["speed_w"]
        state.speed_wv[i0:i1] = z["speed_wv"]
        state.epoch_days[i0:i1] = z["epoch_days"]
        state.frame_w[i0:i1] = z["frame_w"]
        state.frame_n[i0:i1] = z["frame_n"]


def load_state(db, row: ConditionState, *, records: bool = True) -> FusionState:
    """The stored state (accumulators, epochs, and the runs' records keyed by the run id as text)."""
    grid = LineGrid(row.grid_start_m, row.n_points, row.grid_m)
    opts = FusionOptions(**{k: (tuple(v) if k == "gain_range" else v) for k, v in (row.options or {}).items()}) \
        if row.options else service_options()
    st = FusionState(grid, opts)
    for ch in db.scalars(select(ConditionChunk).where(ConditionChunk.state_id == row.id)):
        _decode_chunk(st, ch.i0, ch.i1, ch.data)
    st.t_ref_days = row.t_ref_days
    if records:
        for r in db.scalars(select(ConditionRun).where(ConditionRun.state_id == row.id)):
            st.records[str(r.run_id)] = record_from_row(r, str(r.run_id))
    return st


def _write_chunks(db, row: ConditionState, state: FusionState, bounds, lo: int = 0, hi: int | None = None) -> None:
    hi = state.grid.n if hi is None else hi
    existing = {c.i0: c for c in db.scalars(select(ConditionChunk).where(ConditionChunk.state_id == row.id))}
    for i0, i1 in bounds:
        if i1 <= lo or i0 >= hi:
            continue
        data = _encode_chunk(state, i0, i1)
        if i0 in existing:
            existing[i0].data = data
            existing[i0].i1 = i1
        else:
            db.add(ConditionChunk(state_id=row.id, i0=i0, i1=i1, data=data))


# ---------------------------------------------------------------------------------------------- runs
def line_grid(line_obj) -> LineGrid:
    return LineGrid.from_range(line_obj.start_m, line_obj.end_m)


def run_time_days(run: m.Run) -> float:
    return days_of(run.started_at) or days_of(run.uploaded_at) or 0.0


def profile_frame(db, an: m.Analysis) -> pd.DataFrame:
    """An analysis' stored profile as a frame of the spec section-3 columns (float32 blobs -> float64)."""
    rows = dict(db.execute(select(m.ProfileArray.name, m.ProfileArray.data).where(
        m.ProfileArray.analysis_id == an.id, m.ProfileArray.name.in_(PROFILE_COLUMNS))).all())
    if "distance_m" in rows:
        dist = arrays.decode(rows["distance_m"], "<f8")
    else:
        dist = (an.grid_start_m or 0.0) + (an.grid_m or 0.25) * np.arange(an.n_points, dtype=float)
    data = {"distance_m": dist}
    for c in PROFILE_COLUMNS[1:]:
        data[c] = arrays.decode(rows[c]).astype(float) if c in rows else np.full(dist.size, np.nan)
    return pd.DataFrame(data)


def run_estimate(db, run: m.Run, an: m.Analysis, grid: LineGrid) -> RunEstimate | None:
    """A run's current analysis as a :class:`RunEstimate` on the line grid (None when not on the line)."""
    if not an.referenced:
        return None
    frame = profile_frame(db, an)
    if not len(frame) or not np.isfinite(frame["vertical_mm"].to_numpy()).any():
        return None
    try:
        return run_from_profile(str(run.id), grid, frame, time_days=run_time_days(run), direction=an.direction,
                                summary=an.summary, info={"analysis_id": an.id})
    except ValueError:  # nothing on the line's grid
        return None


def line_runs(db, line: m.Line) -> list[tuple[m.Run, m.Analysis]]:
    """Analysed runs of a line whose current analysis is on its chainage, oldest first."""
    q = (select(m.Run, m.Analysis).join(m.Analysis, m.Analysis.id == m.Run.current_analysis_id)
         .where(m.Run.line_code == line.code, m.Run.status == m.DONE, m.Analysis.referenced.is_(True)))
    rows = list(db.execute(q).all())
    rows.sort(key=lambda ra: (run_time_days(ra[0]), ra[0].id))
    return rows


def line_events(db, line_id: int) -> list[dict[str, Any]]:
    return [{"start_m": e.start_m, "end_m": e.end_m, "time_days": days_of(e.performed_at), "id": e.id}
            for e in db.scalars(select(MaintenanceEvent).where(MaintenanceEvent.line_id == line_id))]


def _section_list(line_obj) -> list[tuple[str, float, float]]:
    return [(s.code, s.start_m, s.end_m) for s in line_obj.sections()]


def _section_of(line_obj, c: float) -> str | None:
    for code, a, b in _section_list(line_obj):
        if a <= c < b:
            return code
    secs = _section_list(line_obj)
    return secs[-1][0] if secs and c == secs[-1][2] else None


def _flag_rows(line_id: int, line_obj, run_id: int, changes: list[Change]) -> list[ChangeFlag]:
    return [ChangeFlag(line_id=line_id, run_id=run_id, kind="departure", section_code=_section_of(line_obj, c.peak_m),
                       channel=c.channel, start_m=c.start_m, end_m=c.end_m, peak_m=c.peak_m, location=c.location,
                       size_mm=c.size_mm, versine_size_mm=_finite(c.versine_size_mm), z=_finite(c.z),
                       p_value=float(c.p_value), significant=bool(c.significant),
                       confirmed_by=[int(x) for x in c.confirmed_by], data=repo.jsonable(c.to_dict()))
            for c in changes]


def _finite(x) -> float | None:
    return float(x) if x is not None and math.isfinite(float(x)) else None


def _earlier_changes(db, line_id: int, run_id: int, changes: list[Change], within_m: float = 5.0) -> list[Change]:
    if not changes:
        return []
    lo = min(c.peak_m for c in changes) - within_m
    hi = max(c.peak_m for c in changes) + within_m
    rows = db.scalars(select(ChangeFlag).where(ChangeFlag.line_id == line_id, ChangeFlag.kind == "departure",
                                               ChangeFlag.run_id != run_id, ChangeFlag.peak_m >= lo,
                                               ChangeFlag.peak_m <= hi))
    return [Change(r.channel, r.start_m, r.end_m, r.peak_m, r.location, r.size_mm, r.versine_size_mm or float("nan"),
                   r.z or 0.0, r.p_value, r.significant, str(r.run_id)) for r in rows]


def _snapshot_rows(line_id: int, state: FusionState, sections, time_days: float, run_id: int | None,
                   lo: int = 0, hi: int | None = None) -> list[ConditionSnapshot]:
    g = state.grid
    hi = g.n if hi is None else hi
    out = []
    for code, a, b in sections:
        ia, ib = (a - g.start_m) / g.grid_m, (b - g.start_m) / g.grid_m
        if ib <= lo or ia >= hi:
            continue
        met = section_metrics(state, a, b)
        if met["vertical_sd_mm"] is None and met["lateral_sd_mm"] is None:
            continue
        out.append(ConditionSnapshot(line_id=line_id, section_code=code, time_days=float(time_days), run_id=run_id,
                                     **{k: met[k] for k in ("n_runs", "vertical_sd_mm", "lateral_sd_mm",
                                                            "vertical_sd_sigma_mm", "lateral_sd_sigma_mm",
                                                            "vertical_peak_versine_mm", "lateral_peak_versine_mm")}))
    return out


# ---------------------------------------------------------------------------------------------- operations
def update_after_analysis(run_id: int, url: str | None = None, *, recompute: bool = True,
                          retries: int = 3) -> dict[str, Any]:
    """The worker's hook: fold one newly analysed run into its line's condition.

    When the line has no state yet, a state of another fusion version, a stale one, or already holds
    this run (a re-analysis: its old arrays are gone, its contribution cannot be taken out exactly),
    the line is recomputed (``recompute``) or marked stale for the nightly job.

    Returns a small report (``action``: ``added``, ``recomputed``, ``stale``, ``skipped``; the run's
    decision and its flags).
    """
    for _attempt in range(retries):
        with session_scope(url) as db:
            run = db.get(m.Run, run_id)
            if run is None or run.current_analysis_id is None or run.line_code is None:
                return {"action": "skipped", "reason": "no analysed run on a line"}
            an = db.get(m.Analysis, run.current_analysis_id)
            line = db.scalar(select(m.Line).where(m.Line.code == run.line_code))
            if line is None or an is None or not an.referenced:
                return {"action": "skipped", "reason": "not placed on a known line"}
            row = db.scalar(select(ConditionState).where(ConditionState.line_id == line.id))
            existing = None
            if row is not None:
                existing = db.scalar(select(ConditionRun).where(ConditionRun.state_id == row.id,
                                                                ConditionRun.run_id == run_id))
            if row is None or row.fusion_version != FUSION_VERSION or row.stale or existing is not None:
                if existing is not None and existing.analysis_id == an.id:
                    return {"action": "skipped", "reason": "already fused"}
                line_code = line.code
                if not recompute and row is not None:
                    row.stale = True
                    db.commit()
                    return {"action": "stale"}
                db.rollback()
                return {"action": "recomputed", **recompute_line(line_code, url)}
            n_rows = len(list(db.scalars(select(ConditionRun.id).where(ConditionRun.state_id == row.id))))
            if n_rows != row.n_runs:  # a fused run was deleted: its contribution is still in the sums
                line_code = line.code
                db.rollback()
                return {"action": "recomputed", **recompute_line(line_code, url)}
            line_obj = repo.line_object(line)
            state = load_state(db, row)
            est = run_estimate(db, run, an, state.grid)
            if est is None:
                return {"action": "skipped", "reason": "nothing on the line's grid"}
            rec = check_run(state, est)
            changes = detect_changes(state, est, rec) if not rec.excluded and state.records else []
            changes = confirm_changes(changes, _earlier_changes(db, line.id, run_id, changes))
            sections = _section_list(line_obj)
            per_sec = run_section_residuals(state, est, rec, sections) if state.records else {}
            state.add(est, rec)
            v = row.version
            res = db.execute(update(ConditionState).where(ConditionState.id == row.id, ConditionState.version == v)
                             .values(version=v + 1, t_ref_days=state.t_ref_days, n_runs=row.n_runs + 1,
                                     updated_at=m.utcnow()).execution_options(synchronize_session=False))
            if res.rowcount != 1:
                db.rollback()
                continue  # another worker updated the line meanwhile: start again from its state
            bounds = chunk_bounds(line_obj, state.grid)
            _write_chunks(db, row, state, bounds, est.i0, est.i0 + est.m)
            crow = ConditionRun(state_id=row.id, run_id=run_id)
            _fill_row(crow, rec, est, an.id, per_sec)
            db.add(crow)
            db.add_all(_flag_rows(line.id, line_obj, run_id, changes))
            db.add_all(_snapshot_rows(line.id, state, sections, est.time_days, run_id, est.i0, est.i0 + est.m))
            db.commit()
            return {"action": "added", "excluded": rec.excluded, "reasons": rec.reasons,
                    "flags": [c.to_dict() for c in changes]}
    log.warning("condition of run %s not updated: the line changed %s times meanwhile", run_id, retries)
    with session_scope(url) as db:
        run = db.get(m.Run, run_id)
        line = db.scalar(select(m.Line).where(m.Line.code == run.line_code)) if run else None
        if line is not None:
            db.execute(update(ConditionState).where(ConditionState.line_id == line.id).values(stale=True))
    return {"action": "skipped", "reason": "concurrent updates; state marked stale"}


def recompute_line(line_code: str, url: str | None = None) -> dict[str, Any]:
    """Rebuild a line's condition from all its analysed runs (batch), replaying flags and snapshots."""
    with session_scope(url) as db:
        line = db.scalar(select(m.Line).where(m.Line.code == line_code))
        if line is None:
            raise ValueError(f"unknown line {line_code!r}")
        line_obj = repo.line_object(line)
        grid = line_grid(line_obj)
        opts = service_options()
        runs = []
        analysis_of = {}
        for run, an in line_runs(db, line):
            est = run_estimate(db, run, an, grid)
            if est is not None:
                runs.append(est)
                analysis_of[est.run_id] = an.id
        events = line_events(db, line.id)
        state = fuse_runs(runs, grid, opts, events=events)
        sections = _section_list(line_obj)
        # replay in time order with the batch's decisions: each run's flags against the runs before it
        replay = FusionState(grid, opts)
        replay.epoch_days = state.epoch_days.copy()
        flags: list[ChangeFlag] = []
        snaps: dict[tuple[str, int], ConditionSnapshot] = {}  # the last snapshot of each section and day
        earlier: list[Change] = []
        for r in sorted(runs, key=lambda r: r.time_days):
            rec = state.records[r.run_id]
            ch = detect_changes(replay, r, rec) if replay.records and not rec.excluded else []
            ch = confirm_changes(ch, earlier)
            earlier.extend(ch)
            flags.extend(_flag_rows(line.id, line_obj, int(r.run_id), ch))
            replay.add(r, rec)
            lo, hi = r.i0, r.i0 + r.m
            for snap in _snapshot_rows(line.id, replay, sections, r.time_days, int(r.run_id), lo, hi):
                snaps[(snap.section_code, int(math.floor(r.time_days)))] = snap
        steps = []
        for code, a, b in sections:
            st = find_step_change(state, runs, a, b)
            if st is not None and st.significant:
                steps.append(ChangeFlag(line_id=line.id, run_id=None,
                                        kind="step_change", section_code=code, channel=st.channel, start_m=a, end_m=b,
                                        peak_m=0.5 * (a + b), location=f"{km_m(a)}-{km_m(b)}", size_mm=st.size,
                                        versine_size_mm=None, z=None, p_value=st.p_value, significant=True,
                                        confirmed_by=[], data=repo.jsonable(st.to_dict() | {
                                            "date": date_of(st.time_days), "before": date_of(st.before_days),
                                            "after": date_of(st.after_days)})))
        # write everything in one transaction
        row = db.scalar(select(ConditionState).where(ConditionState.line_id == line.id))
        if row is None:
            row = ConditionState(line_id=line.id, fusion_version=FUSION_VERSION, grid_start_m=grid.start_m,
                                 grid_m=grid.grid_m, n_points=grid.n, version=0)
            db.add(row)
            db.flush()
        row.fusion_version = FUSION_VERSION
        row.options = repo.jsonable(opts.to_dict())
        row.grid_start_m, row.grid_m, row.n_points = grid.start_m, grid.grid_m, grid.n
        row.t_ref_days = state.t_ref_days
        row.version = (row.version or 0) + 1
        row.stale = False
        row.n_runs = len(runs)
        row.updated_at = m.utcnow()
        db.execute(delete(ConditionChunk).where(ConditionChunk.state_id == row.id))
        db.execute(delete(ConditionRun).where(ConditionRun.state_id == row.id))
        db.execute(delete(ChangeFlag).where(ChangeFlag.line_id == line.id))
        db.execute(delete(ConditionSnapshot).where(ConditionSnapshot.line_id == line.id))
        db.flush()
        _write_chunks(db, row, state, chunk_bounds(line_obj, grid))
        for r in runs:
            rec = state.records[r.run_id]
            crow = ConditionRun(state_id=row.id, run_id=int(r.run_id))
            _fill_row(crow, rec, r, analysis_of.get(r.run_id), run_section_residuals(state, r, rec, sections))
            db.add(crow)
        db.add_all(flags + steps)
        db.add_all(list(snaps.values()))
        db.commit()
        return {"line": line.code, "n_runs": len(runs), "n_excluded": sum(state.records[r.run_id].excluded for r in runs),
                "n_flags": len(flags), "n_step_changes": len(steps)}


def mark_stale(db, line_code: str | None) -> None:
    """A contribution of the line is out of date (run deleted or re-analysed)."""
    if not line_code:
        return
    line = db.scalar(select(m.Line).where(m.Line.code == line_code))
    if line is not None:
        db.execute(update(ConditionState).where(ConditionState.line_id == line.id).values(stale=True))


def recompute_stale(url: str | None = None) -> list[dict[str, Any]]:
    """Recompute every line whose state is stale, missing while runs exist, or of another fusion version."""
    with session_scope(url) as db:
        codes = []
        for line in db.scalars(select(m.Line).order_by(m.Line.code)):
            row = db.scalar(select(ConditionState).where(ConditionState.line_id == line.id))
            if row is None:
                if line_runs(db, line):
                    codes.append(line.code)
            elif row.stale or row.fusion_version != FUSION_VERSION:
                codes.append(line.code)
    out = []
    for code in codes:
        try:
            out.append(recompute_line(code, url))
        except Exception:  # one line's failure must not stop the others; the log has the details
            log.exception("recompute of the condition of line %s failed", code)
    return out
